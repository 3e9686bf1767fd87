"""``ankle configs``: the experiment configs installed with the package.

Each is listed by the name that ``ankle run NAME`` (and ``ankle certify NAME``) accepts, with
one line about it. ``--path`` adds the file of each, to copy one and edit it.
"""

from __future__ import annotations

import argparse

__all__ = ["register", "run"]


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``configs`` parser to the ``ankle`` dispatcher."""
    p = sub.add_parser(
        "configs",
        help="list the packaged experiment configs ('ankle run NAME')",
        description=__doc__.splitlines()[0],
    )
    p.add_argument("--path", action="store_true", help="also print the file of each config")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Execute ``ankle configs``; returns 0."""
    from experiments.config import describe_config, packaged_configs

    configs = packaged_configs()
    width = max((len(n) for n in configs), default=0)
    for name, path in configs.items():
        print(f"{name:<{width}}  {describe_config(path)}")
        if args.path:
            print(f"{'':<{width}}  {path}")
    return 0
