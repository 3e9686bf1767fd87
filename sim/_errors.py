"""The optional MuJoCo dependency."""

from __future__ import annotations

from types import ModuleType

__all__ = ["MISSING_MESSAGE", "MissingExtra", "require_mujoco"]

MISSING_MESSAGE = 'MuJoCo is not installed: pip install -e ".[sim]"'


class MissingExtra(ImportError):
    """The ``sim`` extra (MuJoCo) is not installed; the message is one line saying how to get it."""


def require_mujoco() -> ModuleType:
    """Return the ``mujoco`` module or raise :class:`MissingExtra`."""
    try:
        import mujoco
    except ImportError:
        raise MissingExtra(MISSING_MESSAGE) from None
    return mujoco
