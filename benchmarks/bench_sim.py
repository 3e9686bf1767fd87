"""Speed of one MuJoCo impact run (sim.validate), with the bare physics as baseline in-process.

Run: ``python benchmarks/bench_sim.py [--repeat N] [--integrator NAME] [--timestep H]``
(from the repository root; needs the ``sim`` extra). The defaults time the default
``RobotSpec`` (RK4 at 1 ms, which ``tests/test_sim_convergence.py`` shows converged); the
options time another MuJoCo configuration with the same harness.

Prints, for the rigid and the elastic ankle under the LQR and the switched regulator (14):
- the median CPU time (``time.process_time``) of ``sim.validate`` for a 5 s run at 1 kHz
  control, signals recorded, against the 0.3 s target;
- the median CPU time of the same number of bare ``mj_step`` calls on the same compiled model
  (same integrator and options), without a controller: what MuJoCo alone costs. The two are
  timed alternately in this process, and ``ratio`` (validate / bare) is the overhead of the
  per-period Python (sensors, delay buffer, controller, torque loop, contact CoP, recording);
- the median wall time of ``sim.validate`` too, which on a shared machine is inflated by the
  other processes: compare CPU times and ratios, not wall times across runs or machines;
- the one-off cost of compiling the model and settling it on the floor (cached per process).
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

import mujoco

import sim
from fitting import PAPER_TABLE_II

DURATION = 5.0
TARGET = 0.3  # s for one 5 s impact


def _bare(spec: sim.RobotSpec, elastic: bool, n: int) -> float:
    """CPU time of ``n`` mj_step calls from the standing state, after the same push."""
    from sim._mjcf import _compiled

    comp = _compiled(spec, elastic)
    mm = comp.model
    d = mujoco.MjData(mm)
    d.qpos[:] = comp.qpos0  # standing on the floor, as validate starts
    d.qacc_warmstart[:] = comp.warm0
    d.xfrc_applied[comp.link_id, 0] = 4.0 / spec.pulse_duration  # the 4 N·s pulse
    mujoco.mj_step(mm, d, spec.pulse_steps * spec.substeps)
    d.xfrc_applied[comp.link_id, 0] = 0.0
    t0 = time.process_time()
    mujoco.mj_step(mm, d, n)
    return time.process_time() - t0


def _validate(spec: sim.RobotSpec, name: str, elastic: bool) -> tuple[float, float, str]:
    kw = {"gains": PAPER_TABLE_II[700]} if name == "regulator" else {}
    c0, w0 = time.process_time(), time.perf_counter()
    res = sim.validate(name, impulse=4.0, elastic=elastic, duration=DURATION, spec=spec, **kw)
    return time.process_time() - c0, time.perf_counter() - w0, res.reason


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=7, help="repetitions of each timing")
    ap.add_argument(
        "--integrator",
        choices=sim.INTEGRATORS,
        default=None,
        help="MuJoCo integrator (default: RobotSpec's)",
    )
    ap.add_argument(
        "--timestep", type=float, default=None, help="MuJoCo step [s] (default: RobotSpec's)"
    )
    args = ap.parse_args()
    over = {
        k: v
        for k, v in (("integrator", args.integrator), ("timestep", args.timestep))
        if v is not None
    }
    spec = sim.RobotSpec.from_model(**over)
    n_steps = round(DURATION * spec.control_rate) * spec.substeps
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(
        f"5 s impact (4 N·s), control {spec.control_rate:g} Hz, MuJoCo {spec.integrator} "
        f"step {spec.timestep * 1e3:g} ms ({spec.substeps} per period); median of "
        f"{args.repeat}; CPU time (process_time); load average {load:.1f} on "
        f"{os.cpu_count()} CPUs"
    )
    for elastic in (False, True):
        t0 = time.process_time()
        sim.compile_model(spec, elastic)
        setup = time.process_time() - t0
        for name in ("lqr", "regulator"):
            _validate(spec, name, elastic)  # warm: the controller's gains, the model's caches
            cpu, wall, bare, ratio = [], [], [], []
            for _ in range(args.repeat):  # alternate, so that both see the same load
                c, w, reason = _validate(spec, name, elastic)
                b = _bare(spec, elastic, n_steps)
                cpu.append(c)
                wall.append(w)
                bare.append(b)
                ratio.append(c / b)
            med = statistics.median(cpu)
            print(
                f"  {'elastic' if elastic else 'rigid  '} {name:<9}  validate CPU {med:6.3f} s "
                f"({'OK' if med < TARGET else 'over'} the {TARGET:g} s target)   bare mj_step "
                f"CPU {statistics.median(bare):6.3f} s   ratio {statistics.median(ratio):5.2f}"
                f"   validate wall {statistics.median(wall):6.3f} s   compile+settle CPU "
                f"{setup:6.3f} s   [{reason}]"
            )


if __name__ == "__main__":
    main()
