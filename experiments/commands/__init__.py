"""Sub-commands of ``ankle``: each module has ``register(subparsers)`` and ``run(args) -> int``."""

COMMANDS = ("solve", "fit", "simulate", "certify", "run", "report", "validate")
