"""Sub-commands of ``ankle``: each module has ``register(subparsers)`` and ``run(args) -> int``.

``SUMMARIES`` holds the one-line help of each command, so that ``ankle --help`` can list them
without importing the command modules (which pull in CasADi, SciPy and cvxpy). A command without
an entry here is still listed, at the price of importing its module.
"""

COMMANDS = (
    "solve",
    "fit",
    "simulate",
    "certify",
    "run",
    "report",
    "validate",
    "export",
    "design",
    "configs",
)

SUMMARIES = {
    "solve": "solve J2 (eq. 8) for one impact",
    "fit": "fit K1, D1, K2, D2 of (14) to the optimal control of J2",
    "simulate": "simulate the closed loop of (14) and report torque, power, settling, tipping",
    "certify": "stability certificates of the switched regulator (eq. 15)",
    "run": "run an experiment config (sweep, fits, certificates, figures, report)",
    "report": "rebuild the figures and report of a stored run",
    "validate": "push the MuJoCo robot (foot contact, rigid or elastic ankle) under a controller",
    "export": "write the regulator (14) with its rule, model and verdicts for a robot",
    "design": "closed-loop-optimal K1, D1, K2, D2 of (14) (minimise the J2 of the law itself)",
    "configs": "list the packaged experiment configs ('ankle run NAME')",
}
