"""Certify your own gains of the switched regulator (14): is the loop stable, and why?

Usage: python examples/certify_your_gains.py [K1 D1 K2 D2] [--rate NU]
(default: the paper's Table II gains at γ = 700).

Every certificate reports a status and a margin; "not certified" is an answer, not an error.
"""

from __future__ import annotations

import argparse
import sys

from fitting import PAPER_TABLE_II
from stability import certify


def _num(x: object) -> str:
    # a margin may be missing when a solver did not answer (reported as a string)
    return f"{x:.3g}" if isinstance(x, float) else str(x)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument(
        "gains", nargs="*", type=float, metavar="GAIN", help="K1 D1 K2 D2 [N·m/rad, N·m·s/rad]"
    )
    ap.add_argument(
        "--rate",
        type=float,
        default=0.0,
        help="bound on |dp/dt| for the parameter-dependent certificate [1/s]",
    )
    args = ap.parse_args(argv)
    if args.gains and len(args.gains) != 4:
        ap.error(f"give four gains K1 D1 K2 D2, got {len(args.gains)}")
    gains = tuple(args.gains) if args.gains else PAPER_TABLE_II[700].as_tuple()

    report = certify(*gains, rate_bound=args.rate)
    s = report.summary()
    print("gains K1={:g} D1={:g} K2={:g} D2={:g}".format(*gains))
    print(
        f"  quadratic (common Lyapunov function): {s['quadratic']['status']}, "
        f"margin {_num(s['quadratic']['margin'])}"
    )
    print(f"  common quadratic Lyapunov function exists: {s['cqlf_exact']}")
    print(f"  piecewise quadratic (state-dependent law): {s['piecewise_quadratic']['status']}")
    print(f"  exact, switching by the sign rule of (14): {s['state_dependent_exact']['verdict']}")
    print(f"  exact, arbitrary switching: {s['arbitrary_switching_exact']['verdict']}")
    for finding in report.findings:
        print(f"  - {finding}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
