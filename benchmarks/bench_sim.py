"""Speed of one MuJoCo impact run (sim.validate), with the bare physics as baseline in-process.

Run: ``python benchmarks/bench_sim.py [--repeat N]`` (from the repository root; needs the
``sim`` extra).

Prints, for the rigid and the elastic ankle under the LQR and the switched regulator (14):
- the median wall time of ``sim.validate`` for a 5 s run at 1 kHz control (target < 0.3 s),
  signals recorded;
- the same number of bare ``mj_step`` calls without a controller (what MuJoCo alone costs), so
  the difference is the per-period Python: sensors, delay buffer, controller, torque loop,
  contact CoP, recording;
- the one-off cost of compiling the model and settling it on the floor (cached per process).
"""

from __future__ import annotations

import argparse
import statistics
import time

import mujoco

import sim
from fitting import PAPER_TABLE_II

DURATION = 5.0


def _bare(spec: sim.RobotSpec, elastic: bool, n: int) -> float:
    from sim._mjcf import _compiled

    comp = _compiled(spec, elastic)
    mm = comp.model
    d = mujoco.MjData(mm)
    d.qpos[:] = comp.qpos0  # standing on the floor, as validate starts
    t0 = time.perf_counter()
    mujoco.mj_step(mm, d, n)
    return time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=5, help="repetitions of each timing")
    args = ap.parse_args()
    spec = sim.RobotSpec.from_model()
    n_steps = round(DURATION * spec.control_rate) * spec.substeps
    print(f"5 s impact (4 N·s), control {spec.control_rate:g} Hz, MuJoCo step "
          f"{spec.timestep * 1e3:g} ms ({spec.substeps} per period); median of {args.repeat}")
    for elastic in (False, True):
        t0 = time.perf_counter()
        sim.compile_model(spec, elastic)
        setup = time.perf_counter() - t0
        bare = statistics.median(_bare(spec, elastic, n_steps) for _ in range(args.repeat))
        for name in ("lqr", "regulator"):
            kw = {"gains": PAPER_TABLE_II[700]} if name == "regulator" else {}
            times = []
            for _ in range(args.repeat):
                t0 = time.perf_counter()
                res = sim.validate(name, impulse=4.0, elastic=elastic, duration=DURATION, **kw)
                times.append(time.perf_counter() - t0)
            med = statistics.median(times)
            print(f"  {'elastic' if elastic else 'rigid  '} {name:<9}  validate {med:6.3f} s "
                  f"({'OK' if med < 0.3 else 'over'} the 0.3 s target)   bare mj_step "
                  f"{bare:6.3f} s   compile+settle {setup:6.3f} s   [{res.reason}]")


if __name__ == "__main__":
    main()
