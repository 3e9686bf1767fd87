"""``ankle export``: the regulator (14) as a document a robot's controller loads.

Usage::

    ankle export RUN_DIR [--gamma G] [--schedule] [--hysteresis H] [--dwell T]
                 [--format {yaml,json}] [--out FILE]
    ankle export --gains K1 D1 K2 D2 [--gamma G] [--qdot0 V ...] [--hysteresis H] [--dwell T]
                 [--format {yaml,json}] [--out FILE]

The document holds the gains with their units, the switching rule (hysteresis, dwell), the
torque saturation (the foot, eq. 11, unless ``--no-saturation``), the γ, δ and impacts the gains
were designed for, the plant parameters, and the verdicts of the stability certificates;
:meth:`fitting.Regulator.load` reads it back.

From a run directory the gains are the fit of the run's Table II fit group at ``--gamma`` (read
from ``fits.json``) and the verdicts those of ``certificates.json`` (computed here if the run
has none for these gains); ``--schedule`` adds the gain schedule over the impacts of the run's
single-impact fit groups at that γ, PCHIP-interpolated, and certifies it. With ``--gains`` the
plant is Table I and the certificates are computed here.

The verdicts are those of ``ankle certify`` plus ``dwell_time`` (the Geromel–Colaneri bound,
its ``value`` in s) and ``switching_rule``: whether the exported rule is covered (a common
quadratic Lyapunov function, or a dwell at least the certified one); with a schedule,
``schedule_members`` (the largest dwell over 11 scheduled sets) and ``schedule_box`` (one
quadratic Lyapunov function for every gain set in the schedule's bounding box).

Without ``--out`` the document is printed. Bad input prints one line and exits with code 2.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path
from typing import Any

__all__ = ["build_regulator", "register", "run"]


def register(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Add the ``export`` parser to the ``ankle`` dispatcher."""
    p = subparsers.add_parser(
        "export",
        help="write the regulator (14) with its rule, model and verdicts for a robot",
        description=__doc__.splitlines()[0],
    )
    p.add_argument("run_dir", nargs="?", metavar="RUN_DIR", help="a run directory of ankle run")
    p.add_argument(
        "--gains",
        nargs=4,
        type=float,
        metavar=("K1", "D1", "K2", "D2"),
        help="gains of (14) [N·m/rad, N·m·s/rad]",
    )
    p.add_argument(
        "--gamma",
        type=float,
        default=None,
        help="γ of J2 the gains are for (picks the fit of a run)",
    )
    p.add_argument("--delta", type=float, default=None, help="δ of J2 (with --gains; default 0)")
    p.add_argument(
        "--qdot0",
        type=float,
        nargs="+",
        default=None,
        metavar="V",
        help="impacts the gains were designed for [rad/s] (with --gains)",
    )
    p.add_argument(
        "--schedule",
        action="store_true",
        help="add the gain schedule over the run's single-impact fits (RUN_DIR)",
    )
    p.add_argument(
        "--hysteresis",
        type=float,
        default=0.0,
        metavar="H",
        help="switch when qdot crosses -H / +H [rad/s] (default 0)",
    )
    p.add_argument(
        "--dwell",
        type=float,
        default=0.0,
        metavar="T",
        help="minimum time between switches [s] (default 0)",
    )
    p.add_argument(
        "--no-saturation",
        action="store_true",
        help="no torque clipping (default: the foot, [-m g d2, m g d1])",
    )
    p.add_argument(
        "--format",
        choices=("yaml", "json"),
        default=None,
        help="default: from the suffix of --out, else yaml",
    )
    p.add_argument("--out", metavar="FILE", help="write here instead of printing")
    p.set_defaults(func=run)
    return p


def _verdicts(checks: dict, cqlf: bool | None, cqlf_margin: float) -> list:
    """Certificate verdicts from the typed check records of one gain set."""
    from fitting import CertificateVerdict

    out = []
    for name, c in checks.items():
        certified = c.certified
        if certified is None and c.verdict is not None:
            certified = {"stable": True, "unstable": False}.get(c.verdict)
        out.append(
            CertificateVerdict(
                name=name, certified=certified, status=c.status, margin=c.margin, detail=c.reason
            )
        )
    if cqlf is not None:
        out.append(
            CertificateVerdict(
                name="cqlf_exact",
                certified=cqlf,
                status="certified" if cqlf else "not certified",
                margin=cqlf_margin,
                detail="Shorten–Narendra: a common quadratic Lyapunov function "
                + ("exists" if cqlf else "does not exist"),
            )
        )
    return out


def _computed_verdicts(gains, model) -> list:
    """Every certificate of :mod:`stability` on one gain set, plus the dwell-time bound."""
    from experiments.records import GainSetRecord
    from stability import Certifier

    rec = GainSetRecord.from_json("export", Certifier(model=model).certify(gains).summary())
    return [
        *_verdicts(rec.checks(), rec.cqlf_exact, rec.cqlf_exact_margin),
        *_dwell_verdicts(gains, model),
    ]


def _dwell_verdicts(gains, model) -> list:
    from fitting import CertificateVerdict
    from stability import dwell_time_certificate

    c = dwell_time_certificate(gains, model=model)
    return [
        CertificateVerdict(
            name="dwell_time",
            certified=c.certified,
            status=c.status.value,
            margin=c.margin,
            detail=c.reason,
            value=c.dwell,
        )
    ]


def _rule_verdict(rule, verdicts: list):
    """Whether the exported switching rule is covered by a certificate of arbitrary switching
    (quadratic) or by the dwell-time certificate (its dwell is at least the certified one)."""
    from fitting import CertificateVerdict

    by = {v.name: v for v in verdicts}
    quad, dwell = by.get("quadratic"), by.get("dwell_time")
    if quad is not None and quad.certified:
        return CertificateVerdict(
            name="switching_rule",
            certified=True,
            status="certified",
            margin=quad.margin,
            detail="a common quadratic Lyapunov function covers any switching, so this rule "
            f"({rule.describe()}) too",
        )
    t_cert = math.inf if dwell is None or not dwell.certified else dwell.value
    ok = rule.dwell >= t_cert
    return CertificateVerdict(
        name="switching_rule",
        certified=ok,
        status="certified" if ok else "not certified",
        margin=rule.dwell - t_cert if math.isfinite(t_cert) else -math.inf,
        detail=f"the rule's dwell {rule.dwell:g} s {'>=' if ok else '<'} the certified dwell "
        f"{t_cert:g} s (linear loop, no saturation; margin in s)",
    )


def _schedule(fits: list, *, symmetric: bool, gamma: float):
    from fitting import GainSchedule

    knots = sorted({abs(f.qdot0[0]) if symmetric else f.qdot0[0] for f in fits})
    if len(knots) < 2:
        raise ValueError(
            f"--schedule needs single-impact fits at >= 2 impacts at gamma "
            f"{gamma:g}, the run has {knots}"
        )
    return GainSchedule.from_fits(fits, symmetric=symmetric)


def _family_verdicts(schedule, model) -> list:
    """The scheduled family: every gain set on a grid of the range, and the box of all."""
    from fitting import CertificateVerdict
    from stability import certify_gain_family

    fam = certify_gain_family(schedule.sample(11), box=schedule.bounding_box(), model=model)
    lo, hi = schedule.range
    n_quad = sum(fam.quadratic)
    return [
        CertificateVerdict(
            name="schedule_members",
            certified=math.isfinite(fam.max_dwell),
            status="certified" if math.isfinite(fam.max_dwell) else "not certified",
            margin=math.nan,
            value=fam.max_dwell,
            detail=f"{len(fam.gain_sets)} scheduled gain sets on [{lo:g}, {hi:g}] rad/s: "
            f"{n_quad} with a common quadratic Lyapunov function, each with a certified "
            f"dwell, the largest {fam.max_dwell:.4g} s (value)",
        ),
        CertificateVerdict(
            name="schedule_box",
            certified=fam.box_certified,
            status="certified" if fam.box_certified else "not certified",
            margin=fam.box_margin,
            detail=fam.box_reason,
        ),
    ]


def _from_run(args: argparse.Namespace) -> dict[str, Any]:
    """Gains, model, design point, verdicts and schedule of a run directory."""
    from experiments.records import StudySelection, read_certificates, read_fits
    from experiments.store import RunStore
    from fitting import DesignPoint, SwitchedGains

    store = RunStore.open(args.run_dir)
    study = StudySelection.of(store.config)
    fits = read_fits(store)
    if fits is None:
        raise ValueError(f"{args.run_dir}: no fits.json (the analysis did not run)")
    group = study.fit_group
    mine = [f for f in fits if f.group == group and study.selects(f) and f.ok]
    gammas = sorted({f.gamma for f in mine})
    if not gammas:
        raise ValueError(f"{args.run_dir}: fit group {group!r} has no successful fit")
    if args.gamma is None:
        if len(gammas) > 1:
            raise ValueError(f"--gamma is needed: the run has fits at gamma {gammas}")
        gamma = gammas[0]
    else:
        gamma = args.gamma
    fit = next((f for f in mine if f.gamma == gamma), None)
    if fit is None:
        raise ValueError(
            f"--gamma must be one of the fitted {gammas} of group {group!r}, got {gamma:g}"
        )
    gains = SwitchedGains(*fit.gains.as_list())
    model = study.plant()
    verdicts = None
    certs = read_certificates(store)
    if certs is not None and certs.fitted is not None:
        for g in certs.fitted.gain_sets:
            if (
                g.gamma == gamma
                and g.gains is not None
                and all(
                    math.isclose(a, b, rel_tol=1e-12)
                    for a, b in zip(g.gains.as_list(), gains.as_tuple(), strict=True)
                )
            ):
                verdicts = [
                    *_verdicts(g.checks(), g.cqlf_exact, g.cqlf_exact_margin),
                    *_dwell_verdicts(gains, model),
                ]
    if verdicts is None:
        verdicts = _computed_verdicts(gains, model)
    schedule = None
    if args.schedule:
        schedule = _schedule(
            [
                f
                for f in fits
                if study.selects(f) and f.ok and len(f.qdot0) == 1 and f.gamma == gamma
            ],
            symmetric=not store.config.ocp.box,
            gamma=gamma,
        )
        verdicts += _family_verdicts(schedule, model)
    design = DesignPoint(
        gamma=gamma,
        delta=fit.delta,
        qdot0=fit.qdot0,
        source=f"run {Path(args.run_dir).resolve()}, fit group {group!r}",
    )
    return {
        "gains": gains,
        "model": model,
        "design": design,
        "certificates": verdicts,
        "schedule": schedule,
    }


def _from_gains(args: argparse.Namespace) -> dict[str, Any]:
    from fitting import DesignPoint, SwitchedGains
    from ocp.model import PendulumModel, check_delta, check_finite

    if args.schedule:
        raise ValueError("--schedule needs a RUN_DIR (the per-impact fits it interpolates)")
    model = PendulumModel()
    gains = SwitchedGains(*args.gains)
    gains.check_stabilising(model)
    gamma = math.nan if args.gamma is None else check_finite("gamma", args.gamma)
    if gamma < 0:
        raise ValueError(f"--gamma must be >= 0, got {gamma:g}")
    qdot0 = tuple(check_finite("qdot0", v) for v in args.qdot0 or ())
    design = DesignPoint(
        gamma=gamma, delta=check_delta(args.delta or 0.0), qdot0=qdot0, source="command line"
    )
    return {
        "gains": gains,
        "model": model,
        "design": design,
        "certificates": _computed_verdicts(gains, model),
        "schedule": None,
    }


def build_regulator(args: argparse.Namespace):
    """The :class:`fitting.Regulator` that ``ankle export`` writes."""
    from fitting import Regulator, SwitchingRule

    if (args.run_dir is None) == (args.gains is None):
        raise ValueError("give either a RUN_DIR or --gains K1 D1 K2 D2 (exactly one)")
    if args.run_dir is not None and (args.qdot0 is not None or args.delta is not None):
        raise ValueError("--qdot0 and --delta go with --gains; a run states its own")
    rule = SwitchingRule(hysteresis=args.hysteresis, dwell=args.dwell)
    parts = _from_run(args) if args.run_dir is not None else _from_gains(args)
    gains, model = parts.pop("gains"), parts.pop("model")
    parts["certificates"].append(_rule_verdict(rule, parts["certificates"]))
    return Regulator.from_model(gains, model, saturate=not args.no_saturation, rule=rule, **parts)


def run(args: argparse.Namespace) -> int:
    """Execute ``ankle export``; returns the exit code."""
    fmt = args.format
    if fmt is None:
        fmt = "json" if args.out and Path(args.out).suffix.lower() == ".json" else "yaml"
    out = None if args.out is None else Path(args.out)
    if out is not None and not out.parent.is_dir():
        raise ValueError(f"--out: directory {out.parent} does not exist")
    reg = build_regulator(args)
    text = reg.dumps(fmt)
    if out is None:
        sys.stdout.write(text)
        return 0
    out.write_text(text, encoding="utf-8")
    print(
        f"wrote {out} ({fmt}): gains {', '.join(f'{v:.6g}' for v in reg.gains.as_tuple())}, "
        f"switching {reg.rule.describe()}"
    )
    return 0
