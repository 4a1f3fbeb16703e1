"""The MuJoCo plant at the engine level: cables, energy, agreement with the rigid plant, sensors, state.

The agreement test derives its tolerance; see :func:`test_ideal_plant_agrees_with_the_rigid_rk4_plant`.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import fields

import numpy as np
import pytest

import tractionlab as tl
from tractionlab.control.convergence import lifted_maps
from tractionlab.model.mujoco import (
    CableParameters,
    DelayParameters,
    EncoderParameters,
    LegParameters,
    LoadCellParameters,
    MujocoPlant,
    MujocoRobotPlant,
    PlantParameters,
    RateParameters,
    SpineParameters,
    WinchParameters,
)
from tractionlab.model.systems import linearize, robot_system
from tractionlab.sim.fast import run_trials_fast

mujoco = pytest.importorskip("mujoco")

ALPHA = math.radians(30.0)
with warnings.catch_warnings():
    warnings.simplefilter("ignore", tl.AnthropometryWarning)
    ROBOT = tl.Robot.paper()

#: Every loss off: no cable, drum, spine or joint damping, no friction, an instant current loop.
LOSSLESS = PlantParameters(
    cable=CableParameters(damping_time=0.0),
    winch=WinchParameters(viscous_friction=0.0, coulomb_friction=0.0, current_time_constant=0.0),
    spine=SpineParameters(damping=0.0),
    leg=LegParameters(knee_damping=0.0, ankle_damping=0.0),
)


def _cilc() -> tl.CILC:
    from tractionlab.paper.scenario import Scenario
    from tractionlab.paper.studies import variants

    return variants(Scenario.paper())["cilc"]


def _run(plant: MujocoPlant, state, commands):
    """Step through a list of tension pairs; returns the readings and the states (the initial one first)."""
    readings, states = [state.reading], [state]
    for t in commands:
        r, state = plant.step(state, t)
        readings.append(r)
        states.append(state)
    return readings, states


# ---------------------------------------------------------------------------------------- geometry
def test_tendons_and_gravity_are_the_robots() -> None:
    plant = MujocoPlant(ROBOT, ALPHA, PlantParameters.ideal())
    m = plant.model
    d = mujoco.MjData(m)
    hip = plant.joint_names.index("hip")
    for g in np.linspace(-0.26, 0.26, 7):
        d.qpos[:] = 0.0
        d.qvel[:] = 0.0
        d.qpos[hip] = g
        mujoco.mj_forward(m, d)
        np.testing.assert_allclose(d.ten_length, ROBOT.cable_lengths(g), atol=1e-12)
        np.testing.assert_allclose(d.ten_J[:, hip], ROBOT.jacobian(g), atol=1e-12)  # dL_i/dgamma, eq. (10)
        # MuJoCo's bias force at rest is the gravity term of I gamma_ddot + G = u (eq. 14)
        assert d.qfrc_bias[hip] == pytest.approx(float(ROBOT.gravity_torque(g, ALPHA)), abs=1e-10)
    d.qpos[:] = 0.0
    mujoco.mj_forward(m, d)
    M = np.zeros((m.nv, m.nv))
    mujoco.mj_fullM(m, M, d.qM)
    assert M[hip, hip] == pytest.approx(ROBOT.inertia, rel=1e-12)


def test_init_state_is_an_equilibrium_and_homes_the_encoders() -> None:
    plant = MujocoPlant(ROBOT, 0.0, PlantParameters(delay=DelayParameters(0, 0)))  # alpha = 0: gravity off the plane
    state = plant.init_state(0.0, 0.0)
    true = plant.true_pose(state)
    assert state.reading.lengths == true.lengths  # homed: the first reading is exact
    assert true.tensions == pytest.approx(state.current, abs=1e-9)  # the drums hold the commanded tensions
    _, later = plant.step(state, state.current)
    np.testing.assert_allclose(later.qpos, state.qpos, atol=1e-9)  # nothing moves


# ---------------------------------------------------------------------------------------- cables
def test_a_slack_cable_transmits_no_force_and_never_pushes() -> None:
    """At random states, MuJoCo's own forces on the drum slider: the spring and the damper only pull."""
    plant = MujocoPlant(ROBOT, ALPHA, PlantParameters(winch=WinchParameters(coulomb_friction=0.0)))
    m = plant.model
    d = mujoco.MjData(m)
    drum = plant.joint_names.index("drum_1")
    act = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_ACTUATOR, "cable_1")
    rest = plant.mjcf.rest_lengths[0]
    rng = np.random.default_rng(0)
    k = m.tendon_stiffness[0]
    seen = {"slack": 0, "taut": 0}
    for _ in range(400):
        d.qpos[:] = rng.uniform(-0.01, 0.01, m.nq)
        d.qpos[plant.joint_names.index("hip")] = rng.uniform(-0.25, 0.25)
        d.qvel[:] = rng.uniform(-0.5, 0.5, m.nv)
        mujoco.mj_fwdPosition(m, d)
        d.qpos[drum] += rest - d.ten_length[0] + rng.uniform(-2e-3, 2e-3)  # around the rest length
        gate = float(rng.integers(0, 2))
        d.ctrl[:] = 0.0
        d.ctrl[act] = gate
        mujoco.mj_forward(m, d)
        stretch = d.ten_length[0] - rest
        # the tendon's pull on the slider (the tendon moves it with dL/dq = 1): spring plus damper
        tension = -(d.qfrc_spring[drum] + d.actuator_force[act])
        assert tension >= 0.0  # never pushes, slack or taut, lengthening or shortening, gate on or off
        assert d.actuator_force[act] <= 0.0
        if stretch <= 0.0:
            seen["slack"] += 1
            assert d.qfrc_spring[drum] == 0.0  # the dead band: no elastic force below the rest length
        else:
            seen["taut"] += 1
            assert -d.qfrc_spring[drum] == pytest.approx(k * stretch, rel=1e-9)
        if d.ten_velocity[0] <= 0.0 or gate == 0.0:
            assert d.actuator_force[act] == 0.0  # the damper pulls only while the cable lengthens
    assert min(seen.values()) > 100


def test_mujocos_own_tendon_damping_would_push_a_slack_cable() -> None:
    """Why the damper is not MuJoCo's tendon damping: that one acts on a slack, shortening cable too."""
    plant = MujocoPlant(ROBOT, ALPHA, PlantParameters(winch=WinchParameters(coulomb_friction=0.0)))
    m = plant.model
    d = mujoco.MjData(m)
    drum = plant.joint_names.index("drum_1")
    m.tendon_damping[0] = 40.0
    mujoco.mj_fwdPosition(m, d)
    d.qpos[drum] += plant.mjcf.rest_lengths[0] - d.ten_length[0] - 0.01  # 1 cm slack
    d.qvel[drum] = -0.2  # shortening
    mujoco.mj_forward(m, d)
    assert d.ten_length[0] < plant.mjcf.rest_lengths[0] and d.ten_velocity[0] < 0.0
    assert d.qfrc_damper[drum] > 0.0  # it pushes the drum away: a slack cable pushing


def test_slack_cable_in_a_run() -> None:
    """One winch pays out (a reversed pull, then none): its cable goes slack and carries nothing while slack."""
    plant = MujocoPlant(ROBOT, ALPHA, PlantParameters(delay=DelayParameters(0, 0)))
    state = plant.init_state(0.0, 0.0)
    _, states = _run(plant, state, [(80.0, -60.0)] * 10 + [(80.0, 0.0)] * 50)
    poses = [plant.true_pose(s) for s in states]
    slack = [p for p in poses if p.stretch[1] < 0.0]
    assert len(slack) > 10
    assert all(p.tensions[1] == 0.0 for p in slack)
    assert all(min(p.tensions) >= 0.0 for p in poses)


# ---------------------------------------------------------------------------------------- energy
def _energy_drift(params: PlantParameters, samples: int) -> tuple[float, list[float], float]:
    """``E - W_motor - E_0`` per sample (the cable-stiffness updates accounted for), and the initial kinetic energy."""
    plant = MujocoPlant(ROBOT, ALPHA, params)
    state = plant.init_state(0.0, 0.1)
    pull = state.current
    drums = [plant.joint_names.index(f"drum_{i}") for i in (1, 2)]

    def total(s) -> float:
        return plant.energy(s) - sum(pull[i] * s.qpos[drums[i]] for i in (0, 1))

    e0, updates, drift, slack = total(state), 0.0, [], False
    kinetic0 = 0.5 * ROBOT.inertia * 0.1**2
    for _ in range(samples):
        _, new = plant.step(state, pull)
        stretch = plant.true_pose(new).stretch
        slack = slack or min(stretch) <= 0.0
        updates += sum(0.5 * (new.stiffness[i] - state.stiffness[i]) * max(stretch[i], 0.0) ** 2 for i in (0, 1))
        state = new
        drift.append(total(state) - updates - e0)
    assert not slack  # a cable going slack is a kink in the force law, where RK4 is not fourth order
    return max(abs(x) for x in drift), drift, kinetic0


def test_energy_is_conserved_with_every_loss_off() -> None:
    """RK4 is fourth order: the drift falls by about 2^4 when the step halves, and is small at 0.25 ms."""
    coarse, _, _ = _energy_drift(LOSSLESS.replace(timestep=0.0005), 200)
    fine, _, kinetic0 = _energy_drift(LOSSLESS.replace(timestep=0.00025), 200)
    assert fine < 1e-3 * kinetic0
    assert coarse / fine > 12.0


def test_energy_decreases_with_damping_on() -> None:
    params = PlantParameters(winch=WinchParameters(current_time_constant=0.0))  # every realistic loss on
    _, drift, kinetic0 = _energy_drift(params, 200)
    steps = np.diff([0.0, *drift])
    assert np.all(steps <= 1e-6 * kinetic0)  # no sample gains energy
    assert drift[-1] < -0.5 * kinetic0  # and most of the motion's energy is gone after 1 s


# ---------------------------------------------------------------------------------------- the rigid plant
def test_ideal_plant_agrees_with_the_rigid_rk4_plant() -> None:
    """A 30 s trial of the paper's reference under the paper's CILC, against RobotPlant(LegPlant, "rk4").

    Where the difference comes from, and the tolerance it gives:

    * Integrators: both are RK4 (MuJoCo at h = 1 ms, RobotPlant at 4 x 1.25 ms); the global error of
      each is ``16/15`` times the change when its step halves (fourth order), measured here.
    * Inextensible cables: the ideal plant's cables are tension sources, not stiff tendons, so the
      stiff-tendon approximation adds nothing (its error would be the stretch ``tau / k``).
    * Actuation: the device holds the *tensions* over a sample, the rigid plant the *torque*; the
      torque ``-J(gamma(t))^T tau`` then drifts within the sample by about ``J' tau gamma_dot dt / 2``.
      That input difference ``du`` reaches the output through the closed loop's response ``R_e``
      (the lifted map of the linearised loop, :func:`lifted_maps`), so ``|dgamma| <= ||R_e||_inf
      max |du|``, with a factor 1.5 for the linearisation (Euler model, the reference's path).

    The measured difference must also be *explained*: over the first 6 s, ``-R_e du`` predicts it.
    """
    from tractionlab.paper.scenario import Scenario

    sc = Scenario.paper()
    ref = tl.sine_reference(sc.amplitude, sc.period, sc.dt, sc.n_steps)
    ctl = _cilc()
    x0 = np.array([0.0, ref.y_d[0, 1]])
    rigid = [run_trials_fast(tl.RobotPlant(tl.LegPlant(ROBOT, ALPHA), method="rk4", substeps=n), ctl, ref, 1, x0=x0)
             for n in (4, 8)]  # fmt: skip
    mj = []
    for h in (0.001, 0.0005):
        plant = MujocoRobotPlant(MujocoPlant(ROBOT, ALPHA, PlantParameters.ideal().replace(timestep=h)))
        mj.append(tl.run_trials(plant, ctl, ref, 1, x0=plant.initial_state(*x0)).x[0, :, :2])
    x_rk, u = rigid[0].x[0], rigid[0].u[0, :, 0]
    integrators = 16 / 15 * (np.abs(mj[0] - mj[1]).max(axis=0) + np.abs(rigid[1].x[0] - x_rk).max(axis=0))
    # the torque the held tensions give, averaged over each sample along the rigid plant's path
    tau = ROBOT.tensions(u, 100.0, x_rk[:-1, 0]).tensions
    s = np.linspace(0.0, 1.0, 9)[:, None]
    path = x_rk[:-1, 0] + s * (x_rk[1:, 0] - x_rk[:-1, 0])
    torque = -np.sum(ROBOT.jacobian(path) * tau, axis=-1)
    w = np.array([1, 4, 2, 4, 2, 4, 2, 4, 1]) / 24.0  # Simpson's rule
    du = w @ torque - u
    lin = linearize(robot_system(ROBOT, ALPHA, sc.dt), ref)
    maps = lifted_maps(lin, ctl, 1200, responses=True)
    gain = np.abs(maps.R_e).reshape(1200, 2, 1200).sum(axis=-1).max(axis=0)  # (2,): rows of gamma, gamma_dot
    tolerance = 1.5 * gain * np.abs(du).max() + integrators
    error = np.abs(mj[0] - x_rk).max(axis=0)
    assert np.all(error <= tolerance), (error, tolerance)
    predicted = -(maps.R_e @ du[:1200]).reshape(1200, 2)
    measured = (mj[0] - x_rk)[1:1201]
    assert np.abs(predicted - measured).max(axis=0) == pytest.approx(0.0, abs=0.1 * np.abs(measured).max())
    assert error[0] < 5e-4  # about 0.01 deg over the trial (2e-4 rad measured)


# ---------------------------------------------------------------------------------------- sensors
def _sensor_run(params: PlantParameters, n: int = 120):
    plant = MujocoPlant(ROBOT, ALPHA, params)
    state = plant.init_state(0.05, 0.2)
    base = plant.hold_tensions(0.05)
    commands = [(base[0] + 30.0 * math.sin(0.2 * k), base[1] + 20.0 * math.cos(0.13 * k)) for k in range(n)]
    readings, states = _run(plant, state, commands)
    return plant, readings, states, commands


def test_encoder_quantisation_is_exact() -> None:
    params = PlantParameters(
        encoder=EncoderParameters(counts_per_rev=2048, stretch_compensation=False),
        delay=DelayParameters(0, 0),
    )
    plant, readings, states, _ = _sensor_run(params)
    w = params.winch
    count = 2 * math.pi / (2048 * w.gear_ratio)  # one count of drum angle
    drums = [plant.joint_names.index(f"drum_{i}") for i in (1, 2)]
    home = states[0].home
    for r, s in zip(readings, states, strict=True):
        for i in (0, 1):
            angle = s.qpos[drums[i]] / w.drum_radius - home.drum_angles[i]
            expected = home.lengths[i] - w.drum_radius * count * math.floor(angle / count)
            assert r.lengths[i] == expected
    steps = np.diff([r.lengths[0] for r in readings]) / (w.drum_radius * count)
    np.testing.assert_allclose(steps, np.round(steps), atol=1e-6)  # readings move by whole counts
    assert np.count_nonzero(np.round(steps)) > 10


def test_measurement_delay_is_exact() -> None:
    _, now, _, _ = _sensor_run(PlantParameters(delay=DelayParameters(command=1, measurement=0)))
    _, late, _, _ = _sensor_run(PlantParameters(delay=DelayParameters(command=1, measurement=3)))
    assert late[3:] == now[:-3]  # the same readings, three samples later (bit for bit)
    assert all(r.as_tuple()[1:] == now[0].as_tuple()[1:] for r in late[:4])  # before that: the homing reading
    assert [r.time for r in late[:4]] == [-0.015, -0.01, -0.005, 0.0]


def test_command_delay_is_exact() -> None:
    params = PlantParameters(winch=WinchParameters(current_time_constant=0.0), delay=DelayParameters(command=2))
    _, _, states, commands = _sensor_run(params)
    # with an instant current loop the drive's output is the set point it acted on: two samples old
    for k in range(2, len(commands)):
        assert states[k + 1].current == commands[k - 2]
    assert states[1].current == states[2].current == states[0].current  # the queue held the initial tensions


def test_load_cell_noise_and_filter_are_as_parameterised() -> None:
    noisy = PlantParameters(load_cell=LoadCellParameters(noise=5.0, cutoff=0.0), delay=DelayParameters(0, 0))
    plant, readings, states, _ = _sensor_run(noisy, 300)
    err = np.array(
        [np.subtract(r.tensions, plant.true_pose(s).tensions) for r, s in zip(readings, states, strict=True)]
    )
    assert np.all(np.abs(err) <= 5.0) and np.abs(err).max() > 4.5
    assert abs(err.mean()) < 0.5  # uniform, centred
    filtered = PlantParameters(load_cell=LoadCellParameters(noise=0.0, cutoff=30.0), delay=DelayParameters(0, 0))
    plant, readings, states, _ = _sensor_run(filtered)
    a = math.exp(-2 * math.pi * 30.0 * plant.dt)
    for k in range(1, len(states)):
        true = plant.true_pose(states[k]).tensions
        for i in (0, 1):
            assert readings[k].tensions[i] == pytest.approx(
                a * readings[k - 1].tensions[i] + (1 - a) * true[i], abs=1e-12
            )


def test_rate_estimate_is_the_filtered_difference() -> None:
    params = PlantParameters(rate=RateParameters(cutoff=15.0), delay=DelayParameters(0, 0))
    plant, readings, _, _ = _sensor_run(params)
    a = math.exp(-2 * math.pi * 15.0 * plant.dt)
    for k in range(1, len(readings)):
        diff = (readings[k].gamma - readings[k - 1].gamma) / plant.dt
        assert readings[k].gamma_dot == pytest.approx(a * readings[k - 1].gamma_dot + (1 - a) * diff, abs=1e-12)


# ---------------------------------------------------------------------------------------- explicit state
def test_a_trial_restarts_from_a_saved_state_bit_for_bit() -> None:
    plant, readings, states, commands = _sensor_run(PlantParameters(), 80)
    other = MujocoPlant(ROBOT, ALPHA, PlantParameters())
    _, foreign = _run(other, other.init_state(-0.1, 0.0), [(90.0, 70.0)] * 5)
    state = states[40]
    for k in range(40, 80):
        # interleave an unrelated state on the same plant object, and another plant: neither matters
        plant.step(states[10], (60.0, 60.0))
        other.step(foreign[-1], (50.0, 50.0))
        r, state = plant.step(state, commands[k])
        assert r == readings[k + 1]
        np.testing.assert_array_equal(state.qpos, states[k + 1].qpos)
        np.testing.assert_array_equal(state.qvel, states[k + 1].qvel)


def test_state_vector_round_trip() -> None:
    vec = MujocoRobotPlant(MujocoPlant(ROBOT, ALPHA, PlantParameters(delay=DelayParameters(2, 3))))
    _, _, states, _ = _sensor_run(vec.plant.parameters, 20)
    for s in states[5:8]:
        back = vec.unpack(vec.pack(s))
        for f in fields(s):
            a, b = getattr(s, f.name), getattr(back, f.name)
            if isinstance(a, np.ndarray):
                np.testing.assert_array_equal(a, b)
            else:
                assert a == b, f.name
    assert vec.C @ vec.pack(states[6]) == pytest.approx([states[6].reading.gamma, states[6].reading.gamma_dot])


def test_run_trials_on_the_mujoco_plant_batched_equals_single() -> None:
    ref = tl.sine_reference(n_steps=120)
    plant = MujocoRobotPlant(MujocoPlant(ROBOT, ALPHA, PlantParameters()))
    starts = np.stack([plant.initial_state(0.0, ref.y_d[0, 1]), plant.initial_state(0.01, 0.0)])
    bound = plant.x0_bound(0.005, 0.01)
    batch = tl.run_trials(plant, _cilc(), ref, 2, x0=starts, x0_bound=bound, seed=4)
    for b in range(2):
        single = tl.run_trials(plant, _cilc(), ref, 2, x0=starts[b], x0_bound=bound, seed=4)
        # to rounding: the controller's batched products (X @ C.T over p = 61 terms) round differently
        np.testing.assert_allclose(batch.x[b], single.x, rtol=1e-8, atol=1e-8)
    assert np.all(np.abs(batch.x[0, :, 0, 0] - starts[0, 0]) <= 0.005)  # each trial starts near its pose
    assert batch.x[0, 0, 0, 0] != batch.x[0, 1, 0, 0]  # with a fresh error per trial


def test_a_stiff_chain_moves_like_the_patients_rigid_leg() -> None:
    """The de Leva chain with (nearly) rigid knee and ankle is the patient's one-body leg of Patient.leg."""
    patient = tl.Patient(body_mass=78.0, height=1.76, sex="male")
    robot = patient.robot()
    stiff = LegParameters(knee_stiffness=3e4, knee_damping=30.0, ankle_stiffness=3e4, ankle_damping=30.0)
    base = PlantParameters.ideal().replace(timestep=0.00025)
    chain = MujocoPlant(robot, ALPHA, base.replace(leg=stiff), patient=patient)
    rigid = MujocoPlant(robot, ALPHA, base)
    commands = [rigid.hold_tensions(0.0, 150.0)] * 100  # the tensions that hold gamma = 0, from gamma = 0.02
    a = [chain.true_pose(s).gamma for s in _run(chain, chain.init_state(0.02, 0.0), commands)[1]]
    b = [rigid.true_pose(s).gamma for s in _run(rigid, rigid.init_state(0.02, 0.0), commands)[1]]
    assert abs(b[-1] - b[0]) > 0.01  # it moved
    np.testing.assert_allclose(a, b, rtol=0, atol=3e-3 * abs(b[-1] - b[0]))  # to the joints' compliance


def test_the_documentation_example_runs() -> None:
    """docs/guide/mujoco.md's Python blocks, in order, in one namespace (as a reader runs them)."""
    from pathlib import Path

    text = (Path(__file__).resolve().parents[1] / "docs" / "guide" / "mujoco.md").read_text()
    blocks = [part.split("```", 1)[0] for part in text.split("```python\n")[1:]]
    assert len(blocks) >= 2
    namespace: dict = {}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", tl.AnthropometryWarning)
        for block in blocks:
            exec(compile(block, "docs/guide/mujoco.md", "exec"), namespace)
    assert namespace["res"].tracking_mse.shape == (2, 2)


def test_an_external_hip_torque_turns_the_leg() -> None:
    plant = MujocoPlant(ROBOT, 0.0, PlantParameters.ideal())  # alpha = 0: no gravity torque
    state = plant.init_state(0.0, 0.0)
    t = plant.hold_tensions(0.0)
    _, still = plant.step(state, t)
    _, pushed = plant.step(state, t, hip_torque=10.0)
    hip = plant.joint_names.index("hip")
    assert still.qvel[hip] == pytest.approx(0.0, abs=1e-12)
    assert pushed.qvel[hip] == pytest.approx(10.0 / ROBOT.inertia * plant.dt, rel=1e-3)  # I gamma_ddot = torque


def test_the_ideal_rate_is_the_braces_rate() -> None:
    """With a compliant knee the brace turns at its own rate; the ideal rate sensor measures that one."""
    params = PlantParameters.ideal().replace(leg=LegParameters(), encoder=EncoderParameters(counts_per_rev=0))
    plant = MujocoPlant(ROBOT, ALPHA, params)
    state = plant.init_state(0.05, 0.3)
    t = plant.hold_tensions(0.05)
    readings, states = _run(plant, state, [(t[0] + 40.0, t[1])] * 40)
    brace = np.array([plant.true_pose(s).brace_gamma for s in states])
    rate = np.gradient(brace, plant.dt)  # central differences of the true brace angle
    measured = np.array([r.gamma_dot for r in readings])
    np.testing.assert_allclose(measured[2:-2], rate[2:-2], atol=0.02 * np.abs(rate).max())
    # exact lengths give the brace's angle, up to the planar fit of a brace the knee's sag lifts off the plane
    np.testing.assert_allclose([r.gamma for r in readings], brace, atol=1e-4)


def test_a_step_where_mujoco_diverges_is_refused() -> None:
    """MuJoCo resets a diverged simulation silently (here: a tension set point of 1e15 N, a huge command);
    the plant refuses to return that state."""
    plant = MujocoPlant(ROBOT, ALPHA, PlantParameters.ideal())
    state = plant.init_state(0.0, 0.0)
    with pytest.raises(FloatingPointError, match="diverged"):
        plant.step(state, (1e15, 0.0))
    reading, _ = plant.step(state, plant.hold_tensions(0.0))  # the same state steps normally afterwards
    assert reading.gamma == pytest.approx(0.0, abs=1e-9)
