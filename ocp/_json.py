"""The project's one JSON encoding of numbers: NaN and ±inf as the strings ``"nan"``, ``"inf"``
and ``"-inf"``.

Standard JSON has no NaN or infinity (Python's ``json`` writes the non-standard tokens ``NaN``
and ``Infinity``, which other readers reject), and ``null`` cannot tell NaN from inf. The three
strings are valid JSON, read well in a table or a report, and decode back to the same float, so
a value survives ``from_jsonable(json.loads(json.dumps(to_jsonable(v))))`` unchanged.

The price: a *string* whose whole value is ``"nan"``, ``"inf"`` or ``"-inf"`` decodes as a float
(free text, messages and names, is never exactly one of those words), and the sign bit of a NaN
is not kept.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from pathlib import PurePath
from typing import Any

import numpy as np

__all__ = ["from_jsonable", "to_jsonable"]

_ENCODE = {"nan": math.nan, "inf": math.inf, "-inf": -math.inf}


def _float(v: float) -> float | str:
    if math.isfinite(v):
        return v
    if math.isnan(v):
        return "nan"
    return "inf" if v > 0 else "-inf"


def to_jsonable(obj: Any) -> Any:
    """A copy of ``obj`` that ``json.dumps(..., allow_nan=False)`` accepts.

    Parameters
    ----------
    obj : Any
        Nested dicts, lists and tuples of numbers, strings, booleans, ``None``, numpy scalars
        and arrays, and paths.

    Returns
    -------
    Any
        Non-finite floats become ``"nan"``, ``"inf"``, ``"-inf"``; numpy scalars become Python
        numbers, arrays nested lists, tuples lists, paths strings; mapping keys become strings.

    Raises
    ------
    TypeError
        For any other type (named in the message).

    Examples
    --------
    >>> to_jsonable({"cost": float("nan"), "peaks": np.array([1.0, np.inf]), "n": np.int64(3)})
    {'cost': 'nan', 'peaks': [1.0, 'inf'], 'n': 3}
    """
    if obj is None or isinstance(obj, bool | str):
        return obj
    if isinstance(obj, np.bool_):
        return bool(obj)
    if isinstance(obj, int | np.integer):
        return int(obj)
    if isinstance(obj, float | np.floating):
        return _float(float(obj))
    if isinstance(obj, np.ndarray):
        return to_jsonable(obj.tolist())
    if isinstance(obj, Mapping):
        return {str(k): to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [to_jsonable(v) for v in obj]
    if isinstance(obj, PurePath):
        return str(obj)
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")


def from_jsonable(obj: Any) -> Any:
    """Inverse of :func:`to_jsonable` for numbers: ``"nan"``, ``"inf"``, ``"-inf"`` become floats.

    Raw ``NaN``/``Infinity`` tokens that ``json.loads`` has already turned into floats are
    kept, so files written before this encoding read the same.

    Examples
    --------
    >>> from_jsonable({"cost": "nan", "peaks": [1.0, "-inf"], "message": "nan is not a number"})
    {'cost': nan, 'peaks': [1.0, -inf], 'message': 'nan is not a number'}
    """
    if isinstance(obj, str):
        return _ENCODE.get(obj, obj)
    if isinstance(obj, Mapping):
        return {k: from_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [from_jsonable(v) for v in obj]
    return obj
