"""The result store: one run directory that loses nothing.

Layout of a run directory::

    config.yaml         the resolved config (``extends`` applied, defaults filled in)
    provenance.json     package and solver versions, git commit, config hash, times
    cases/<id>.npz      one optimal-control case: arrays and, under ``meta``, its row (JSON)
    results.csv         one row per case (rebuilt from cases/)
    fits.json           fitted gains per fit group and gamma
    certificates.json   stability certificates and expectation outcomes
    closed_loop.npz     simulations under the fitted regulator (Figs. 10, 11) and metrics
    recovery.json       largest recoverable impact per controller
    figures/            PNG and PDF of every figure
    report.md           the report

Every case is committed atomically: its file is written under a temporary name, flushed to disk
and renamed (``os.replace`` is atomic on POSIX), so a run killed at any moment, SIGKILL included,
leaves only complete cases; ``--resume`` computes the missing ones. A case that failed is a
committed answer too (its row holds the status and the message) and is not retried by
``--resume``; delete its ``cases/<id>.npz`` to have it computed again.
"""

from __future__ import annotations

import csv
import io
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterable
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from experiments.config import ExperimentConfig, parse_config
from ocp import from_jsonable, to_jsonable

__all__ = ["COLUMNS", "RunExistsError", "RunStore", "provenance"]

#: columns of results.csv, in order (model parameters that are swept are appended)
COLUMNS = (
    "case_id", "gamma", "qdot0", "delta", "status", "message", "cost", "cost_cop", "cost_com",
    "cost_power", "peak_torque", "peak_power", "t_switch", "iterations", "solve_time_s",
    "refinements", "fit_group", "K1", "D1", "K2", "D2",
)


_UMASK = os.umask(0)
os.umask(_UMASK)


class RunExistsError(ValueError):
    """The run directory exists already and ``resume`` was not asked for."""


def _atomic_write_bytes(path: Path, data: bytes) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.chmod(tmp, 0o666 & ~_UMASK)  # mkstemp makes 0600; a run directory is for sharing
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def _dumps(obj: Any) -> str:
    # strict JSON: NaN/inf as the strings "nan", "inf", "-inf" (ocp.to_jsonable); _loads
    # turns them back into floats
    return json.dumps(to_jsonable(obj), indent=2, sort_keys=True, allow_nan=False)


def _loads(text: str) -> Any:
    return from_jsonable(json.loads(text))


def provenance(config: ExperimentConfig) -> dict:
    """Versions of everything that shapes the numbers, and where the code came from."""
    pkgs = {}
    for name in ("ankle-compliance", "casadi", "numpy", "scipy", "cvxpy", "clarabel",
                 "matplotlib", "pydantic", "pyyaml", "dask", "distributed"):
        try:
            pkgs[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            continue
    commit = None
    try:
        root = Path(__file__).resolve().parents[1]
        out = subprocess.run(["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True,
                             text=True, timeout=5, check=False)
        if out.returncode == 0:
            commit = out.stdout.strip()
            dirty = subprocess.run(["git", "-C", str(root), "status", "--porcelain"],
                                   capture_output=True, text=True, timeout=5, check=False)
            if dirty.stdout.strip():
                commit += "+dirty"
    except (OSError, subprocess.SubprocessError):
        pass
    return {
        "config_hash": config.digest(),
        "packages": pkgs,
        "solvers": {"nlp": f"IPOPT via CasADi {pkgs.get('casadi', '?')}",
                    "lmi": f"Clarabel {pkgs.get('clarabel', '?')} via cvxpy "
                           f"{pkgs.get('cvxpy', '?')}", "bvp": "scipy.integrate.solve_bvp"},
        "git_commit": commit,
        "python": sys.version.split()[0],
        "platform": platform.platform(),
        "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
    }


class RunStore:
    """A run directory (see the module docstring for its layout).

    Use :meth:`create` to start or resume a run and :meth:`open` to read one.
    """

    def __init__(self, root: str | Path, config: ExperimentConfig):
        self.root = Path(root)
        self.config = config
        self.cases_dir = self.root / "cases"

    # -- opening -------------------------------------------------------------------------
    @classmethod
    def create(cls, root: str | Path, config: ExperimentConfig, *,
               resume: bool = False) -> RunStore:
        """Start a run in ``root``, or continue one with ``resume=True``.

        Raises
        ------
        RunExistsError
            If ``root`` holds a run and ``resume`` is false (nothing is overwritten silently),
            or if ``resume`` is asked for a run of a different config.
        """
        root = Path(root)
        cfg_file = root / "config.yaml"
        if cfg_file.exists():
            if not resume:
                raise RunExistsError(
                    f"run directory {root} exists already; use --resume to continue it or "
                    "choose another --out")
            stored = cls.open(root)
            if stored.config.digest() != config.digest():
                raise RunExistsError(
                    f"cannot resume {root}: it holds a run of another config (hash "
                    f"{stored.config.digest()} != {config.digest()})")
            stored.cases_dir.mkdir(parents=True, exist_ok=True)
            if not (root / "provenance.json").is_file():
                stored.write_text("provenance.json", _dumps(provenance(config)))
            return stored
        if root.exists() and any(root.iterdir()):
            raise RunExistsError(f"{root} exists and is not an empty run directory")
        store = cls(root, config)
        store.cases_dir.mkdir(parents=True, exist_ok=True)
        # config.yaml marks a run directory: written first, so that a run killed right after
        # it can still be resumed (provenance is rewritten on resume if it is missing)
        store.write_text("config.yaml", yaml.safe_dump(config.model_dump(mode="json"),
                                                       sort_keys=False))
        store.write_text("provenance.json", _dumps(provenance(config)))
        return store

    @classmethod
    def open(cls, root: str | Path) -> RunStore:
        """Open an existing run for reading (the stored, resolved config is used)."""
        root = Path(root)
        cfg_file = root / "config.yaml"
        if not cfg_file.is_file():
            raise ValueError(f"{root} is not a run directory (no config.yaml)")
        config = parse_config(yaml.safe_load(cfg_file.read_text()), source=str(cfg_file))
        return cls(root, config)

    # -- generic files -------------------------------------------------------------------
    def write_text(self, name: str, text: str) -> Path:
        path = self.root / name
        _atomic_write_bytes(path, text.encode())
        return path

    def write_json(self, name: str, obj: Any) -> Path:
        return self.write_text(name, _dumps(obj))

    def read_json(self, name: str) -> Any:
        path = self.root / name
        return _loads(path.read_text()) if path.is_file() else None

    def write_arrays(self, name: str, arrays: dict[str, np.ndarray], meta: Any = None) -> Path:
        buf = io.BytesIO()
        payload = dict(arrays)
        payload["meta"] = np.array(_dumps(meta if meta is not None else {}))
        np.savez_compressed(buf, **payload)
        path = self.root / name
        _atomic_write_bytes(path, buf.getvalue())
        return path

    def read_arrays(self, name: str) -> tuple[dict[str, np.ndarray], Any] | None:
        path = self.root / name
        if not path.is_file():
            return None
        with np.load(path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files if k != "meta"}
            meta = _loads(str(z["meta"])) if "meta" in z.files else None
        return arrays, meta

    # -- cases ---------------------------------------------------------------------------
    def commit_case(self, case_id: str, row: dict, arrays: dict[str, np.ndarray]) -> None:
        """Write one case atomically (arrays and row together in one file)."""
        self.write_arrays(f"cases/{case_id}.npz", arrays, meta=row)

    def completed(self) -> set[str]:
        """Ids of the committed cases."""
        if not self.cases_dir.is_dir():
            return set()
        return {p.stem for p in self.cases_dir.glob("*.npz")}

    def load_case(self, case_id: str) -> tuple[dict, dict[str, np.ndarray]]:
        got = self.read_arrays(f"cases/{case_id}.npz")
        if got is None:
            raise KeyError(case_id)
        arrays, row = got
        return row, arrays

    def rows(self) -> list[dict]:
        """Rows of every committed case, sorted by (model, delta, qdot0, gamma)."""
        rows = []
        for cid in self.completed():
            got = self.read_arrays(f"cases/{cid}.npz")
            if got is not None:
                rows.append(got[1])
        rows.sort(key=lambda r: (json.dumps(r.get("model", {}), sort_keys=True), r["delta"],
                                 -r["qdot0"], r["gamma"]))
        return rows

    def write_table(self, rows: Iterable[dict], extra_columns: Iterable[str] = ()) -> Path:
        """``results.csv``: one row per case."""
        cols = list(COLUMNS) + list(extra_columns)
        buf = io.StringIO()
        w = csv.DictWriter(buf, fieldnames=cols, extrasaction="ignore", lineterminator="\n")
        w.writeheader()
        for r in rows:
            flat = dict(r)
            for k, v in (r.get("model") or {}).items():
                flat[f"model.{k}"] = v
            w.writerow({k: ("" if flat.get(k) is None else flat.get(k)) for k in cols})
        return self.write_text("results.csv", buf.getvalue())
