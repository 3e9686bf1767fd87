"""``ankle certify``: stability certificates of the switched compliance regulator (eq. 15).

Usage::

    ankle certify --gains K1 D1 K2 D2 [--rate NU] [--json]
    ankle certify CONFIG [--rate NU] [--json] [--quiet]

With ``--gains`` every certificate of :mod:`stability` is computed for one gain set of eq. (14).
``--json`` prints one object with the keys ``quadratic`` (``certified``, ``tmin``), ``cqlf_exact``
(bool), ``parameter_dependent`` (``certified``, ``rate_bound``, ``covers_switching``),
``piecewise_quadratic`` (``certified``), ``state_dependent_exact`` (``verdict``) and
``arbitrary_switching_exact`` (``verdict``, ``growth`` per rotation of the worst-case
trajectory), each with ``status``, ``margin`` and ``reason``. Non-finite numbers are written as
the strings ``"nan"`` and ``"inf"``. The exit code is 0: "not certified" is an answer, not an error.

``CONFIG`` is an experiment config (``experiments/paper.yaml``, or a packaged one by name:
``paper``; see :mod:`experiments.config`) with a ``certificates`` section. Two families of gain
sets are certified, each against its expectations: the gains fitted by the section's fit group (its
cases are solved and fitted here, at the model point and δ of the run's studies) and the printed
``paper_gains`` (a label such as ``"paper 700"`` gives γ = 700, its last word). ``--json`` prints
what a run writes to ``certificates.json``, with ``fit_failures`` (the fits that failed) added.

The LMIs are compiled once; the exit code is 1 if any expectation fails or a fit failed. On a
terminal the solves and the gain sets certified are counted by bars; stderr gets one line per
phase with its elapsed time. ``--quiet`` prints neither, and of the text only the last line (the
verdict): ``all expectations hold`` or ``SOME EXPECTATIONS FAILED``.
``--rate`` overrides ``certificates.rate_bound``. Invalid values (non-finite gains, a negative
rate, an invalid config) raise ``ValueError``, which the dispatcher reports on one line with
exit code 2.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from typing import TYPE_CHECKING, Any

from experiments.commands._args import add_quiet, console

if TYPE_CHECKING:
    from stability.certificate import CertificationReport, SweepReport

__all__ = ["register", "run"]

EXIT_OK = 0
EXIT_EXPECTATION_FAILED = 1


def register(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Add the ``certify`` parser to the ``ankle`` dispatcher."""
    p = subparsers.add_parser(
        "certify",
        help="stability certificates of the switched regulator (eq. 15)",
        description=__doc__.splitlines()[0],
    )
    p.add_argument(
        "config",
        nargs="?",
        metavar="CONFIG",
        help="experiment config with a certificates section: a YAML file, or "
        "the name of a packaged one ('ankle configs')",
    )
    p.add_argument(
        "--gains",
        nargs=4,
        type=float,
        metavar=("K1", "D1", "K2", "D2"),
        help="gains of the two modes [N·m/rad, N·m·s/rad]",
    )
    p.add_argument(
        "--rate",
        type=float,
        default=None,
        metavar="NU",
        help="bound on |dp/dt| for the parameter-dependent certificate [1/s] "
        "(default 0: frozen parameter; 'inf': quadratic stability)",
    )
    p.add_argument("--json", action="store_true", help="print JSON instead of text")
    add_quiet(p, "the verdict of CONFIG's expectations (or the JSON)")
    p.set_defaults(func=run)
    return p


def _fmt(x: Any) -> str:
    if isinstance(x, float):
        return f"{x:.6g}"
    return str(x)


def _print_report(report: CertificationReport, indent: str = "") -> None:
    s = report.summary()
    q, p = s["quadratic"], s["parameter_dependent"]
    lines = [
        ("quadratic", f"{q['status']:<20} tmin = {_fmt(q['tmin'])}, margin = {_fmt(q['margin'])}"),
        (
            "cqlf_exact",
            f"{'exists' if s['cqlf_exact'] else 'does not exist':<20} "
            f"(Shorten–Narendra margin {_fmt(s['cqlf_exact_margin'])})",
        ),
        (
            "parameter_dependent",
            f"{p['status']:<20} nu = {_fmt(p['rate_bound'])}, covers switching: "
            f"{p['covers_switching']}, margin = {_fmt(p['margin'])}",
        ),
        (
            "piecewise_quadratic",
            f"{s['piecewise_quadratic']['status']:<20} "
            f"margin = {_fmt(s['piecewise_quadratic']['margin'])}",
        ),
        (
            "state_dependent_exact",
            f"{s['state_dependent_exact']['verdict']:<20} growth per cycle "
            f"= {_fmt(s['state_dependent_exact']['growth'])}",
        ),
        (
            "arbitrary_switching_exact",
            f"{s['arbitrary_switching_exact']['verdict']:<20} growth per rotation = "
            f"{_fmt(s['arbitrary_switching_exact']['growth'])} "
            f"({s['arbitrary_switching_exact']['direction']})",
        ),
    ]
    from stability.certificate import CERTIFICATE_NAMES

    assert [n for n, _ in lines] == list(CERTIFICATE_NAMES)
    for name, text in lines:
        print(f"{indent}{name:<26} {text}")
    for f in report.findings:
        print(f"{indent}- {f}")


def run(args: argparse.Namespace) -> int:
    """Execute ``ankle certify``; returns the exit code (0 ok, 1 an expectation failed)."""
    if (args.config is None) == (args.gains is None):
        raise ValueError("give either a CONFIG file or --gains K1 D1 K2 D2 (exactly one)")
    if args.rate is not None and (math.isnan(args.rate) or args.rate < 0):
        raise ValueError(f"--rate must be >= 0 (inf allowed), got {args.rate!r}")
    if args.gains is None:
        return _run_config(args)
    # imported here, so that 'ankle certify --help' does not wait for cvxpy and SciPy
    from stability.certificate import Certifier

    report = Certifier().certify(tuple(args.gains), 0.0 if args.rate is None else args.rate)
    if args.json:
        print(json.dumps(report.summary(), allow_nan=False, indent=2, ensure_ascii=False))
    else:
        K1, D1, K2, D2 = args.gains
        print(f"gains K1={K1:g} D1={D1:g} K2={K2:g} D2={D2:g}")
        _print_report(report, indent="  ")
    return EXIT_OK


def _print_sweep(sweep: SweepReport, title: str) -> None:
    """Every gain set's certificates, then the outcome of each expectation."""
    for label, report in sweep.reports.items():
        print(
            title.format(label)
            + ": "
            + " ".join(
                f"{n}={_fmt(g)}"
                for n, g in zip(("K1", "D1", "K2", "D2"), report.loop.gains, strict=True)
            )
        )
        _print_report(report, indent="  ")
    for o in sweep.outcomes:
        print(o.message)
        for f in o.failures:
            print(f"  {f}")


def _run_config(args: argparse.Namespace) -> int:
    """Certify every gain set of an experiment config: the gains fitted by the config's
    certificate fit group (solved here) and the paper's printed gains, each against its
    expectations.
    """
    from experiments.config import ConfigError, load_config
    from experiments.pipeline import certify_config, fitted_gains
    from experiments.records import json_text

    try:
        cfg = load_config(args.config)
    except ConfigError as exc:
        # a YAML parser error spans lines; the dispatcher prints one
        raise ValueError(" ".join(str(exc).split())) from None
    if cfg.certificates is None:
        raise ValueError(f"{args.config}: the config has no 'certificates' section")
    if args.rate is not None:
        cfg = cfg.model_copy(
            update={"certificates": cfg.certificates.model_copy(update={"rate_bound": args.rate})}
        )
    with console(args) as con:
        t0 = time.perf_counter()
        fits = fitted_gains(cfg, cfg.certificates.fit, on_progress=con)
        gains = {f.gamma: f.gains for f in fits if f.ok and f.gains is not None}
        failed_fits = [f for f in fits if not f.ok]
        con.log(
            f"solves and fits: {len(gains)}/{len(fits)} gain sets fitted "
            f"({time.perf_counter() - t0:.1f} s)"
        )
        t0 = time.perf_counter()
        record, reports = certify_config(cfg, gains, on_progress=con)
        n = sum(len(r.reports) for r in reports.values())
        con.log(f"certificates: {n} gain sets ({time.perf_counter() - t0:.1f} s)")
    passed = record.passed and not failed_fits
    if args.json:
        out = {
            **record.to_json(),
            "fit_failures": [f.to_json() for f in failed_fits],
            "passed": passed,
        }
        print(json_text(out))
        return EXIT_OK if passed else EXIT_EXPECTATION_FAILED
    verdict = "all expectations hold" if passed else "SOME EXPECTATIONS FAILED"
    if args.quiet:
        print(verdict)
        return EXIT_OK if passed else EXIT_EXPECTATION_FAILED
    for title, key in (
        (f"fitted gains (fit group {cfg.certificates.fit!r})", "fitted"),
        ("paper's gains", "paper"),
    ):
        sweep = reports.get(key)
        if sweep is None:
            continue
        print(f"== {title}")
        _print_sweep(sweep, "gamma {:g}")
    for f in failed_fits:
        print(f"fit failed at gamma {f.gamma:g}: {f.message}")
    if record.message:
        print(record.message)
    print(verdict)
    return EXIT_OK if passed else EXIT_EXPECTATION_FAILED
