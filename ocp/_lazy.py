"""Lazy package attributes: a package's public names imported from their submodule on first
use, so that importing the package (e.g. for ``--help``) loads no solver stack."""

from __future__ import annotations

import importlib
import sys
from collections.abc import Callable, Mapping, Sequence
from typing import Any


def lazy_attributes(
    package: str, submodule_of: Mapping[str, str], names: Sequence[str]
) -> tuple[Callable[[str], Any], Callable[[], list[str]]]:
    """``(__getattr__, __dir__)`` for the package ``package`` (PEP 562).

    Parameters
    ----------
    package : str
        The package's ``__name__``.
    submodule_of : mapping
        Public name -> the submodule of ``package`` that defines it.
    names : sequence of str
        The package's ``__all__`` (what ``dir()`` lists).
    """

    def __getattr__(name: str) -> Any:
        sub = submodule_of.get(name)
        if sub is None:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        value = getattr(importlib.import_module(f"{package}.{sub}"), name)
        vars(sys.modules[package])[name] = value  # later look-ups skip this function
        return value

    def __dir__() -> list[str]:
        return sorted(names)

    return __getattr__, __dir__
