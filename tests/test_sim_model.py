"""The generated MuJoCo model against the PendulumModel it is built from, and the spec's checks."""

from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest

import sim
from ocp.model import PendulumModel

mujoco = pytest.importorskip("mujoco")

#: compiled parameters are copied from the MJCF text, written with repr(): rounding only
EXACT = 1e-12


@pytest.fixture(scope="module")
def spec() -> sim.RobotSpec:
    return sim.RobotSpec.from_model()


@pytest.mark.parametrize("elastic", [False, True])
def test_link_mass_com_and_inertia_are_the_pendulum_s(spec, elastic):
    m = spec.model
    mm = sim.compile_model(spec, elastic)
    link = mujoco.mj_name2id(mm, mujoco.mjtObj.mjOBJ_BODY, "link")
    assert mm.body_mass[link] == pytest.approx(m.m, rel=EXACT)
    np.testing.assert_allclose(mm.body_ipos[link], [0.0, 0.0, m.l], rtol=0, atol=EXACT)
    I_about_ankle = mm.body_inertia[link][1] + mm.body_mass[link] * mm.body_ipos[link][2] ** 2
    assert I_about_ankle == pytest.approx(m.I, rel=EXACT)


@pytest.mark.parametrize("elastic", [False, True])
def test_mass_matrix_of_the_ankle_is_I(spec, elastic):
    """mj_fullM: the hinge that turns the link alone has inertia I (+ the rotor's armature)."""
    mm = sim.compile_model(spec, elastic)
    d = mujoco.MjData(mm)
    mujoco.mj_forward(mm, d)
    M = np.zeros((mm.nv, mm.nv))
    try:
        mujoco.mj_fullM(mm, d, M)  # MuJoCo >= 3.3.x signature
    except TypeError:
        mujoco.mj_fullM(mm, M, d.qM)
    name = "spring" if elastic else "ankle"  # the spring hinge moves the link only
    j = mm.jnt_dofadr[mujoco.mj_name2id(mm, mujoco.mjtObj.mjOBJ_JOINT, name)]
    armature = 0.0 if elastic else spec.rotor_inertia
    assert M[j, j] - armature == pytest.approx(spec.model.I, rel=EXACT)
    # the total mass the floor carries: body, foot and (elastic) the 1 g rotor body
    from sim._spec import _ROTOR_MASS

    total = spec.model.m + spec.foot_mass + (_ROTOR_MASS if elastic else 0.0)
    assert mm.body_subtreemass[1] == pytest.approx(total, rel=EXACT)


def test_sole_spans_heel_to_toe(spec):
    mm = sim.compile_model(spec, False)
    g = mujoco.mj_name2id(mm, mujoco.mjtObj.mjOBJ_GEOM, "sole")
    x, z = mm.geom_pos[g][0], mm.geom_pos[g][2]
    hx, hz = mm.geom_size[g][0], mm.geom_size[g][2]
    assert x + hx == pytest.approx(spec.model.d1, abs=EXACT)
    assert x - hx == pytest.approx(-spec.model.d2, abs=EXACT)
    # the sole's bottom is ankle_height below the ankle axis
    assert z - hz == pytest.approx(-spec.ankle_height, abs=EXACT)


@pytest.mark.parametrize("elastic", [False, True])
def test_series_spring_is_the_only_path_to_the_link(spec, elastic):
    """Elastic: a motor torque with the spring undeflected does not accelerate the link at once."""
    mm = sim.compile_model(spec, elastic)
    d = mujoco.MjData(mm)
    d.ctrl[0] = 5.0
    mujoco.mj_forward(mm, d)
    if elastic:
        jm = mm.jnt_dofadr[mujoco.mj_name2id(mm, mujoco.mjtObj.mjOBJ_JOINT, "motor")]
        js = mm.jnt_dofadr[mujoco.mj_name2id(mm, mujoco.mjtObj.mjOBJ_JOINT, "spring")]
        jf = mm.jnt_dofadr[mujoco.mj_name2id(mm, mujoco.mjtObj.mjOBJ_JOINT, "foot_pitch")]
        # the link's pitch in the world (foot + motor + spring) does not accelerate at zero
        # deflection: the motor turns the rotor (and rocks the foot), not the link. The
        # remainder is the rotor body's 1e-6 kg·m² on the link's side of the spring.
        assert abs(d.qacc[jf] + d.qacc[jm] + d.qacc[js]) < 1e-4 * abs(d.qacc[jm])
    else:
        ja = mm.jnt_dofadr[mujoco.mj_name2id(mm, mujoco.mjtObj.mjOBJ_JOINT, "ankle")]
        # a positive MuJoCo torque (paper u = -5 N·m) leans the body forward
        assert d.qacc[ja] > 0


def test_signs_match_the_pendulum_model(spec):
    """A positive paper torque u pushes the body back and moves the contact CoP to the toe."""
    m = spec.model
    mm = sim.compile_model(spec, False)
    d = mujoco.MjData(mm)
    from sim._mjcf import _compiled

    comp = _compiled(spec, False)
    d.qpos[:] = comp.qpos0
    u = 5.0
    d.ctrl[0] = -u
    mujoco.mj_forward(mm, d)
    ja = mm.jnt_dofadr[mujoco.mj_name2id(mm, mujoco.mjtObj.mjOBJ_JOINT, "ankle")]
    assert d.qacc[ja] < 0  # eq. (1): I qddot = mgl q - u with q = 0
    # the pendulum's own sign of the same torque
    assert m.dynamics(np.array([0.0, 0.0]), u)[1] < 0
    fz = mz = 0.0
    buf = np.zeros(6)
    for i in range(d.ncon):
        mujoco.mj_contactForce(mm, d, i, buf)
        fz += buf[0]
        mz += buf[0] * d.contact[i].pos[0]
    assert mz / fz - d.qpos[0] > 0.5 * u / m.mg  # forward of the ankle, order u/(m g)


def test_build_mjcf_needs_no_mujoco_and_names_the_joints(spec):
    rigid, elastic = sim.build_mjcf(spec, False), sim.build_mjcf(spec, True)
    for name in ("foot_x", "foot_z", "foot_pitch", "ankle"):
        assert f'name="{name}"' in rigid
    for name in ("motor", "spring"):
        assert f'name="{name}"' in elastic and f'name="{name}"' not in rigid
    assert f'stiffness="{spec.K_p!r}"' in elastic


def test_from_model_takes_the_model_s_spring():
    spec = sim.RobotSpec.from_model(PendulumModel(K_p=300.0, D_p=1.0), foot_mass=0.5)
    assert (spec.K_p, spec.D_p, spec.foot_mass) == (300.0, 1.0, 0.5)
    assert sim.RobotSpec.from_model(K_p=1e5).K_p == 1e5


@pytest.mark.parametrize(
    ("kw", "match"),
    [
        ({"foot_mass": -1.0}, "foot_mass must be > 0"),
        ({"friction": math.nan}, "friction must be finite"),
        ({"rotor_inertia": -0.1}, "rotor_inertia must be >= 0"),
        ({"ankle_height": 0.01, "sole_thickness": 0.02}, "ankle_height must be >= sole_thickness"),
        ({"timestep": 0.0003}, "control_rate"),
        ({"pulse_duration": 0.0105}, "pulse_duration"),
        ({"contact_timeconst": 0.0005}, "contact_timeconst must be >= 2 \\* timestep"),
        ({"wheels": 4}, "unknown RobotSpec field"),
        ({"integrator": "rk4"}, "integrator must be one of \\['RK4', "),
    ],
)
def test_bad_spec_is_rejected_naming_the_field(kw, match):
    with pytest.raises(ValueError, match=match):
        sim.RobotSpec.from_model(**kw)


def test_elastic_timestep_must_resolve_the_spring():
    stiff = sim.RobotSpec.from_model(K_p=1e5)
    with pytest.raises(ValueError, match=r"timestep = 0\.001 s is too long for the elastic ankle"):
        sim.validate("lqr", impulse=1.0, elastic=True, spec=stiff)
    # the rigid ankle has no spring
    assert sim.validate("lqr", impulse=1.0, elastic=False, spec=stiff, duration=0.1).survived


def test_elastic_ankle_needs_a_rotor():
    with pytest.raises(ValueError, match="rotor_inertia must be > 0 for the elastic ankle"):
        sim.torque_loop_gains(sim.RobotSpec.from_model(rotor_inertia=0.0))


def test_torque_loop_gains_place_the_deflection_loop(spec):
    g = sim.torque_loop_gains(spec)
    # J omega² = K_p + kp and 2 zeta omega J = D_p + kd (critically damped at 40 Hz)
    assert spec.rotor_inertia * g.omega**2 == pytest.approx(spec.K_p + g.kp, rel=EXACT)
    assert g.omega == pytest.approx(2 * math.pi * spec.torque_bandwidth, rel=EXACT)
    assert g.zeta == pytest.approx(1.0, rel=EXACT)


# -- the missing extra -------------------------------------------------------------------------
def test_missing_mujoco_raises_the_one_line_message(monkeypatch):
    monkeypatch.setitem(sys.modules, "mujoco", None)  # makes `import mujoco` raise ImportError
    with pytest.raises(sim.MissingExtra) as info:
        sim.validate("lqr", impulse=1.0)
    assert str(info.value) == 'MuJoCo is not installed: pip install -e ".[sim]"'
    assert isinstance(info.value, ImportError)


@pytest.mark.slow
def test_missing_mujoco_cli_exits_2_with_one_line(tmp_path):
    # a fresh interpreter in which `import mujoco` fails
    code = (
        "import sys; sys.modules['mujoco'] = None\n"
        "from experiments.cli import main\n"
        "sys.exit(main(['validate', '--controller', 'lqr', '--impulse', '1']))\n"
    )
    p = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, cwd=tmp_path, check=False
    )
    assert p.returncode == 2
    assert p.stdout == ""
    assert p.stderr.strip().splitlines() == [
        'ankle validate: error: MuJoCo is not installed: pip install -e ".[sim]"'
    ]


@pytest.mark.parametrize("elastic", [False, True])
def test_fast_cop_equals_the_mj_contactforce_sum(spec, elastic):
    """The CoP validate records (constraint forces on the foot's joints) against the sum of
    mj_contactForce over the contacts, over a push that rocks the foot onto its toe."""
    from sim._mjcf import _compiled
    from sim._validate import _cop, contact_cop

    comp = _compiled(spec, elastic)
    mm = comp.model
    d = mujoco.MjData(mm)
    d.qpos[:] = comp.qpos0
    seen = []
    for k in range(400):
        d.ctrl[0] = -min(4.0 * k, 25.0)  # paper u ramps past m g d1 = 18.6 N·m: the toe
        mujoco.mj_forward(mm, d)
        fast = _cop(d.qpos[1], d.qfrc_constraint, spec.ankle_height)
        ref = contact_cop(spec, mm, d)
        if abs(d.qpos[2]) >= spec.foot_fall_angle:
            break  # fallen: validate stops recording here
        if math.isnan(ref):
            assert math.isnan(fast)
        else:
            # contacts sit at mid-penetration, not on the floor: that depth (up to ~3e-4 m
            # with the whole weight on the toe) times the friction ratio |F_x|/F_z (< 0.3)
            # is the only difference
            assert fast == pytest.approx(ref, abs=1e-4)
            seen.append(ref)
        mujoco.mj_step(mm, d)
    assert max(seen) > 0.9 * spec.model.d1  # the push reached the toe


@pytest.mark.parametrize("integrator", sim.INTEGRATORS)
def test_integrator_reaches_the_model(spec, integrator):
    mm = sim.compile_model(spec.with_(integrator=integrator), True)
    assert mm.opt.integrator == getattr(mujoco.mjtIntegrator, f"mjINT_{integrator.upper()}")


@pytest.mark.parametrize("integrator", ["Euler", "implicitfast", "implicit"])
def test_one_stage_step_keeps_the_contact_forces_of_its_forward_pass(spec, integrator):
    """validate reads the CoP after mj_step for these integrators: the constraint forces left
    in mjData must be those of the forward pass at the start of the step (bit for bit), not
    of the state after it."""
    from sim._mjcf import _compiled

    comp = _compiled(spec.with_(integrator=integrator), True)
    mm = comp.model
    d = mujoco.MjData(mm)
    d.qpos[:] = comp.qpos0
    d.qvel[2] = 0.5  # the foot rocking: the contact forces change within the step
    d.ctrl[0] = -15.0
    mujoco.mj_forward(mm, d)
    before = d.qfrc_constraint.copy()
    q0 = d.qpos.copy()
    mujoco.mj_step(mm, d)
    np.testing.assert_array_equal(d.qfrc_constraint, before)
    assert np.any(d.qpos != q0)
    mujoco.mj_forward(mm, d)  # and at the new state they differ: the check can fail
    assert np.any(d.qfrc_constraint != before)
