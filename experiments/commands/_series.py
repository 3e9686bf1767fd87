"""Time series of one solve or simulation out of the command line: ``.npz``, ``.csv``, a plot,
or JSON lists. Every file is written to a temporary name and renamed, so an error or Ctrl-C
leaves nothing half-written.
"""

from __future__ import annotations

import csv
import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from experiments.commands._args import write_atomically

SERIES_SUFFIXES = (".npz", ".csv")
PLOT_SUFFIXES = (".png", ".pdf", ".svg")

#: unit of each column (SI), written into the CSV header and the npz metadata
UNITS = {
    "t": "s",
    "q": "rad",
    "qdot": "rad/s",
    "u": "N·m",
    "x_cop": "m",
    "power": "W",
    "lambda_q": "-",
    "lambda_qdot": "-",
    "phase": "-",
    "qdot_measured": "rad/s",
}


def jsonable(obj: Any) -> Any:
    """``obj`` as strict JSON data in the project's one encoding (:func:`ocp.to_jsonable`):
    arrays as lists, NaN and ±inf as the strings ``"nan"``, ``"inf"``, ``"-inf"``."""
    from ocp._json import to_jsonable  # imported late: the parser path stays import-light

    return to_jsonable(obj)


def series_json(series: Mapping[str, Any]) -> dict[str, Any]:
    """The columns as JSON lists, with their units under ``"units"``."""
    out = {k: jsonable(v) for k, v in series.items()}
    out["units"] = {k: UNITS.get(k, "") for k in series}
    return out


def write_series(path: Path, series: Mapping[str, Any], meta: Mapping[str, Any]) -> None:
    """Write the columns of ``series`` to ``path`` (``.npz`` or ``.csv`` by its suffix).

    The ``.npz`` holds one array per column and ``meta``, a JSON string of ``meta`` plus the
    units; the ``.csv`` has a header ``name [unit]`` and the metadata as ``#`` comment lines.
    """
    import numpy as np

    cols = {k: np.asarray(v, dtype=float) for k, v in series.items()}
    info = {**jsonable(dict(meta)), "units": {k: UNITS.get(k, "") for k in cols}}
    if path.suffix.lower() == ".npz":
        write_atomically(path, lambda f: np.savez(f, **cols, meta=json.dumps(info)))
        return

    def write_csv(f) -> None:
        for key, value in info.items():
            if key != "units":
                f.write(f"# {key}: {json.dumps(value, ensure_ascii=False)}\n")
        w = csv.writer(f, lineterminator="\n")
        w.writerow([f"{k} [{UNITS.get(k, '')}]" for k in cols])
        for row in zip(*cols.values(), strict=True):
            w.writerow([repr(float(v)) for v in row])

    write_atomically(path, write_csv, binary=False)


def plot_series(
    path: Path, series: Mapping[str, Any], *, title: str, foot: tuple[float, float] | None = None
) -> None:
    """Angle, velocity, torque and x_cop against time, four panels, to ``path``."""
    import matplotlib

    matplotlib.use("Agg")  # a file, never a window
    import matplotlib.pyplot as plt

    t = series["t"]
    panels = [("q", "q [rad]"), ("qdot", "qdot [rad/s]"), ("u", "u [N·m]"), ("x_cop", "x_cop [m]")]
    fig, axes = plt.subplots(len(panels), 1, sharex=True, figsize=(6.4, 7.2))
    try:
        for ax, (key, label) in zip(axes, panels, strict=True):
            ax.plot(t, series[key], lw=1.2)
            ax.set_ylabel(label)
            ax.grid(alpha=0.3)
        if foot is not None:
            for edge in foot:
                axes[-1].axhline(edge, color="0.4", ls="--", lw=0.8)
        axes[-1].set_xlabel("t [s]")
        axes[0].set_title(title)
        fig.tight_layout()
        fmt = path.suffix.lower().lstrip(".")
        write_atomically(path, lambda f: fig.savefig(f, format=fmt))
    finally:
        plt.close(fig)
