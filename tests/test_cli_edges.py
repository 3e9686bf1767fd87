"""Packaged configs by name, provenance of the package's own checkout, certify's strict YAML."""

from __future__ import annotations

import shutil
import subprocess

import pytest

import experiments.config as config_mod
from experiments.cli import main
from experiments.config import ConfigError, load_config, packaged_configs, resolve_config

PACKAGED = ("design", "mujoco", "paper")


def _call(capsys, argv):
    try:
        code = main(argv)
    except SystemExit as exc:
        code = exc.code
    out, err = capsys.readouterr()
    return code, out, err


def test_packaged_configs_are_the_yaml_files_of_the_package():
    from importlib.resources import files

    assert set(packaged_configs()) == {
        p.name[:-5] for p in files("experiments").iterdir() if p.name.endswith(".yaml")
    }
    assert set(PACKAGED) <= set(packaged_configs())


@pytest.mark.parametrize("name", PACKAGED)
def test_bare_name_resolves_to_the_packaged_config(name, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # nothing of the checkout is reachable from here
    assert load_config(name).name == name


def test_an_existing_file_wins_over_a_packaged_name(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "paper").write_text(f"extends: {packaged_configs()['paper']}\nname: local\n")
    assert resolve_config("paper").resolve() == tmp_path.joinpath("paper").resolve()
    assert load_config("paper").name == "local"


@pytest.mark.parametrize("word", ["paper.yaml", "./paper", "sub/paper"])
def test_only_a_bare_name_is_looked_up(word, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(ConfigError, match="cannot read config"):
        load_config(word)


def test_extends_inside_packaged_configs(tmp_path, monkeypatch):
    pkg = tmp_path / "site" / "experiments"
    pkg.mkdir(parents=True)
    shutil.copy(packaged_configs()["paper"], pkg / "paper.yaml")
    (pkg / "small.yaml").write_text("extends: paper.yaml\nname: small\n")
    monkeypatch.setattr(config_mod, "_packaged_dir", lambda: pkg)
    work = tmp_path / "work"
    work.mkdir()
    monkeypatch.chdir(work)
    cfg = load_config("small")
    assert cfg.name == "small"
    assert cfg.sweep == load_config("paper").sweep


def test_unknown_name_lists_the_packaged_ones(capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    code, out, err = _call(capsys, ["run", "nosuchconfig"])
    assert code == 2 and out == ""
    assert len(err.strip().splitlines()) == 1, err
    assert "nosuchconfig" in err and all(n in err for n in PACKAGED), err


def test_configs_command_lists_names_and_descriptions(capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    code, out, _ = _call(capsys, ["configs", "--path"])
    assert code == 0
    lines = out.splitlines()
    for name, path in packaged_configs().items():
        row = next(line for line in lines if line.split()[0] == name)
        assert len(row.split(maxsplit=1)[1]) > 10, row  # a real description, not blank
        assert str(path) in out
    # paper.yaml has a description key: its first sentence is shown, "eq. 8" does not end it
    assert (
        next(line for line in lines if line.startswith("paper "))
        .split(maxsplit=1)[1]
        .startswith("J2 (eq. 8) for gamma")
    )


def test_description_falls_back_to_the_first_comment(tmp_path):
    p = tmp_path / "c.yaml"
    p.write_text("#\n# a study of something\n# more\nname: c\n")
    assert config_mod.describe_config(p) == "a study of something"
    p.write_text("name: only\n")
    assert config_mod.describe_config(p) == "only"


# -- provenance ---------------------------------------------------------------------------------
def _git(cwd, *args):
    return subprocess.run(
        ["git", "-C", str(cwd), *args], capture_output=True, text=True, check=True
    ).stdout.strip()


def test_provenance_ignores_the_repository_of_the_working_directory(tmp_path, monkeypatch):
    from importlib.metadata import version

    import experiments.cli as cli
    from experiments.store import provenance

    other = tmp_path / "other"
    other.mkdir()
    _git(other, "init", "-q")
    (other / "f").write_text("x")
    _git(other, "add", "f")
    _git(other, "-c", "user.name=t", "-c", "user.email=t@t", "commit", "-qm", "x")
    foreign = _git(other, "rev-parse", "HEAD")
    monkeypatch.chdir(other)
    cfg = load_config("paper")
    prov = provenance(cfg)
    assert prov["version"] == version("ankle-compliance")
    assert prov["git_commit"] is None or not prov["git_commit"].startswith(foreign)
    state = cli.package_commit()
    if state is not None:  # running from a checkout: its commit, full hash
        assert prov["git_commit"].split("+")[0] == state[0] and len(state[0]) == 40
    # an installed copy (a package directory that is not the top of a work tree) inside
    # that other repository reports no commit
    monkeypatch.setattr(cli, "__file__", str(other / "site" / "experiments" / "cli.py"))
    assert provenance(cfg)["git_commit"] is None


# -- certify reads its config through the strict loader ------------------------------------------
def test_certify_refuses_an_alias_bomb_at_once(capsys, tmp_path):
    # each level refers to the previous one nine times: expanded, 9**9 strings
    lines = ['a0: &a0 "x"']
    lines += [f"a{i}: &a{i} [{', '.join([f'*a{i - 1}'] * 9)}]" for i in range(1, 10)]
    bomb = tmp_path / "bomb.yaml"
    bomb.write_text("\n".join(lines) + "\n")
    assert bomb.stat().st_size < 1100
    code, out, err = _call(capsys, ["certify", str(bomb)])
    assert code == 2 and out == "" and len(err.strip().splitlines()) == 1, err
    assert "anchor" in err or "alias" in err, err


def test_certify_refuses_duplicate_keys(capsys, tmp_path):
    p = tmp_path / "dup.yaml"
    p.write_text("name: a\nname: b\n")
    code, _, err = _call(capsys, ["certify", str(p)])
    assert code == 2 and len(err.strip().splitlines()) == 1, err
    assert "name" in err and "line 2" in err, err
