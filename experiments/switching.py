"""Switching under velocity noise: the closed loop of a run with hysteresis and dwell.

:func:`switching_study` simulates the run's closed-loop study (the fitted gains at the
largest γ, the closed-loop impact) with a noisy velocity measurement, under the paper's sign
rule, two hysteresis bands and the certified dwell time; :func:`write_switching_study` writes it
as ``switching.json``. The analysis runs it as :func:`run_switching_study` of
:func:`switching_inputs` (plain data, so that a helper process can run it) and writes it with
:func:`write_study`. :func:`switching_section` turns it into the report's section without
simulating anything.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from experiments.store import RunStore

__all__ = [
    "SwitchingInputs",
    "SwitchingRow",
    "SwitchingStudy",
    "read_switching",
    "run_switching_study",
    "switching_inputs",
    "switching_section",
    "switching_study",
    "write_study",
    "write_switching_study",
]

#: standard deviation of the velocity-measurement noise [rad/s] (a differentiated encoder of
#: the ankle, filtered: about 0.5 deg/s)
NOISE = 0.01
#: rate of the noise samples [Hz]
NOISE_RATE = 200.0
#: hysteresis bands studied, in multiples of NOISE
BANDS = (0.0, 1.0, 3.0)
#: simulated time [s] (at most the closed-loop horizon): the chattering is near rest and its
#: count grows with the time spent there
HORIZON = 5.0
SEED = 0


@dataclass(frozen=True)
class SwitchingRow:
    """One noisy closed-loop run under one switching rule."""

    hysteresis: float
    dwell: float
    n_switches: int
    cost: float
    peak_torque: float
    status: str

    def to_json(self) -> dict[str, Any]:
        return {k: getattr(self, k) for k in self.__dataclass_fields__}

    @classmethod
    def from_json(cls, d: Mapping[str, Any]) -> SwitchingRow:
        return cls(
            hysteresis=float(d["hysteresis"]),
            dwell=float(d["dwell"]),
            n_switches=int(d["n_switches"]),
            cost=float(d["cost"]),
            peak_torque=float(d["peak_torque"]),
            status=str(d["status"]),
        )


@dataclass(frozen=True)
class SwitchingStudy:
    """``switching.json``: the runs of :func:`switching_study` and what they share."""

    gamma: float
    gains: tuple[float, float, float, float]
    qdot0: float
    horizon: float
    noise: float
    noise_rate: float
    seed: int
    certified_dwell: float
    rows: tuple[SwitchingRow, ...]

    def to_json(self) -> dict[str, Any]:
        out = {k: getattr(self, k) for k in self.__dataclass_fields__ if k != "rows"}
        out.update(gains=list(self.gains), rows=[r.to_json() for r in self.rows])
        return out

    @classmethod
    def from_json(cls, d: Mapping[str, Any]) -> SwitchingStudy:
        return cls(
            gamma=float(d["gamma"]),
            gains=tuple(float(v) for v in d["gains"]),
            qdot0=float(d["qdot0"]),
            horizon=float(d["horizon"]),
            noise=float(d["noise"]),
            noise_rate=float(d["noise_rate"]),
            seed=int(d["seed"]),
            certified_dwell=float(d["certified_dwell"]),
            rows=tuple(SwitchingRow.from_json(r) for r in d["rows"]),
        )


def _study_run(store: RunStore):
    """The stored closed-loop record the study starts from and its plant (or ``None``)."""
    from experiments.records import StudySelection, read_closed_loop

    got = read_closed_loop(store)
    if store.config.closed_loop is None or got is None or not got[1]:
        return None
    # the largest γ: the least damped phase 2, where noise switches most
    return max(got[1], key=lambda r: r.gamma), StudySelection.of(store.config).plant()


@dataclass(frozen=True)
class CertifiedDwell:
    """What the study takes from the dwell-time certificate (plain data: it crosses from a
    helper process without importing the LMI stack)."""

    certified: bool
    #: the certified dwell time [s] (inf if none up to the search limit)
    dwell: float


def dwell_inputs(store: RunStore) -> tuple[tuple[float, ...], Any] | None:
    """``(gains, model)`` of the dwell-time certificate the study uses (``None`` without one):
    the arguments of :func:`dwell_certificate`, to compute it elsewhere beforehand."""
    got = _study_run(store)
    if got is None:
        return None
    rec, model = got
    return tuple(rec.gains.as_list()), model


def dwell_certificate(gains: tuple[float, ...], model: Any) -> CertifiedDwell:
    """:func:`stability.dwell_time_certificate` of ``(K1, D1, K2, D2)`` on ``model``."""
    from fitting import SwitchedGains
    from stability import dwell_time_certificate

    cert = dwell_time_certificate(SwitchedGains(*gains), model=model)
    return CertifiedDwell(certified=bool(cert.certified), dwell=float(cert.dwell))


@dataclass(frozen=True)
class SwitchingInputs:
    """What :func:`run_switching_study` reads of a run (plain data: it crosses to a helper
    process, which then needs no run directory)."""

    #: the stored closed-loop simulation the study starts from (the largest γ)
    record: Any
    #: the plant of the study (:meth:`StudySelection.plant`)
    model: Any
    #: simulated time [s]: :data:`HORIZON`, at most the closed-loop horizon
    horizon: float
    #: δ of J2 (eq. 8), of the run's studies
    delta: float


def switching_inputs(store: RunStore) -> SwitchingInputs | None:
    """The inputs of the run's switching study (``None`` without a closed-loop study)."""
    from experiments.records import StudySelection

    cl = store.config.closed_loop
    got = _study_run(store)
    if cl is None or got is None:
        return None
    rec, model = got
    return SwitchingInputs(
        record=rec,
        model=model,
        horizon=min(HORIZON, cl.horizon),
        delta=StudySelection.of(store.config).delta,
    )


def switching_study(
    store: RunStore, *, certificate: CertifiedDwell | None = None
) -> SwitchingStudy | None:
    """Simulate the run's closed-loop study with noise under each rule (``None`` without one).

    The gains are those of the stored closed-loop simulation at the largest γ (the least
    damped phase 2, where noise switches most); the rules are the sign of q̇, hysteresis bands
    of :data:`BANDS` × :data:`NOISE`, the dwell of the dwell-time certificate, and the widest
    band with that dwell (the rule a robot can run with a stability certificate).
    ``certificate`` is that certificate if computed beforehand (:func:`dwell_inputs`).
    """
    inputs = switching_inputs(store)
    return None if inputs is None else run_switching_study(inputs, certificate=certificate)


def run_switching_study(
    inputs: SwitchingInputs, *, certificate: CertifiedDwell | None = None
) -> SwitchingStudy:
    """:func:`switching_study` of :func:`switching_inputs` (the dwell-time certificate is
    computed here unless given)."""
    from fitting import SwitchedGains, simulate

    rec, model, horizon = inputs.record, inputs.model, inputs.horizon
    gains = SwitchedGains(*rec.gains.as_list())
    cert = dwell_certificate(gains.as_tuple(), model) if certificate is None else certificate
    rules = [(b * NOISE, 0.0) for b in BANDS]
    if cert.certified:
        rules += [(0.0, cert.dwell), (BANDS[-1] * NOISE, cert.dwell)]
    rows = []
    for H, dwell in rules:
        sim = simulate(
            model,
            gains,
            qdot0=rec.qdot0,
            nonlinear=rec.nonlinear,
            saturate=rec.saturated,
            horizon=horizon,
            gamma=rec.gamma,
            delta=inputs.delta,
            noise=NOISE,
            noise_rate=NOISE_RATE,
            seed=SEED,
            hysteresis=H,
            dwell=dwell,
            # one segment per noise sample: the closed form of the linearised loop is cheaper
            method="DOP853" if rec.nonlinear else "exact",
        )
        rows.append(
            SwitchingRow(
                hysteresis=H,
                dwell=dwell,
                n_switches=sim.metrics.n_switches,
                cost=sim.metrics.cost,
                peak_torque=sim.metrics.peak_torque,
                status=sim.status.value,
            )
        )
    return SwitchingStudy(
        gamma=rec.gamma,
        gains=tuple(gains.as_tuple()),
        qdot0=rec.qdot0,
        horizon=horizon,
        noise=NOISE,
        noise_rate=NOISE_RATE,
        seed=SEED,
        certified_dwell=cert.dwell,
        rows=tuple(rows),
    )


def write_switching_study(
    store: RunStore, *, certificate: CertifiedDwell | None = None
) -> SwitchingStudy | None:
    """:func:`switching_study`, written to ``switching.json`` (nothing if there is none)."""
    study = switching_study(store, certificate=certificate)
    write_study(store, study)
    return study


def write_study(store: RunStore, study: SwitchingStudy | None) -> None:
    """Write ``switching.json`` (nothing if ``study`` is ``None``)."""
    if study is not None:
        store.write_json("switching.json", study.to_json())  # the store encodes NaN/inf


def read_switching(store: RunStore) -> SwitchingStudy | None:
    """The record of ``switching.json``; ``None`` if the analysis did not write it."""
    from experiments.records import _parsed

    data = store.read_json("switching.json")
    if not data:
        return None
    return _parsed("switching.json", lambda: SwitchingStudy.from_json(data))


def switching_section(store: RunStore) -> list[str]:
    """The report's section on switching under noise (markdown lines)."""
    out = ["## Switching under velocity noise: hysteresis and dwell", ""]
    if store.config.closed_loop is None:
        return [*out, "*The config requests no closed-loop study.*", ""]
    s = read_switching(store)
    if s is None:
        return [*out, "*switching.json is missing: the analysis did not run.*", ""]
    base = next((r for r in s.rows if r.hysteresis == 0 and r.dwell == 0), None)
    dwell = (
        f"{s.certified_dwell:.4g} s"
        if math.isfinite(s.certified_dwell)
        else "none up to the search limit"
    )
    out += [
        f"The closed loop at γ = {s.gamma:g} (gains {', '.join(f'{g:.4g}' for g in s.gains)}"
        f"), q̇0 = {s.qdot0:g} rad/s, for {s.horizon:g} s, with the measured velocity "
        f"perturbed by zero-order-hold Gaussian noise of σ = {s.noise:g} rad/s at "
        f"{s.noise_rate:g} Hz (seed {s.seed}). Hysteresis H: phase 1 ends when s q̇ ≤ −H, "
        f"phase 2 when s q̇ > H. Dwell: no switch sooner than that after the previous one; "
        f"the dwell-time certificate (Geromel–Colaneri) gives {dwell}. Cost: J2 in closed "
        "loop; its change is relative to the sign rule.",
        "",
    ]
    rows = []
    for r in s.rows:
        rel = (r.cost / base.cost - 1.0) if base and base.cost and math.isfinite(r.cost) else None
        rows.append(
            f"| {r.hysteresis:g} | {r.dwell:.4g} | {r.n_switches} | {r.cost:.6g} | "
            + (f"{100 * rel:+.3f} %" if rel is not None else "—")
            + f" | {r.peak_torque:.3f} | {r.status} |"
        )
    out += [
        "| H [rad/s] | dwell [s] | switches | cost | cost change | peak torque [N·m] | status |",
        "|---:|---:|---:|---:|---:|---:|:---|",
        *rows,
        "",
    ]
    return out
