"""The fielded classical controllers (PID-DZ, CT-FF, LQR): their nominal-model terms, the LQR
design, the tuned defaults, and what they hold on the paper scenarios."""

import dataclasses
import json
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import nsmooth_envs
from nsmooth import controllers
from nsmooth.controllers.classical import BANDWIDTH_PER_SAMPLE
from nsmooth.controllers.nominal import NominalModel
from nsmooth_envs.evaluation import rollout
from nsmooth_envs.nonsmooth import deadzone, lugre_steady_state
from nsmooth_envs.plants import get_plant
from nsmooth_envs.scenarios import get_suite

control = pytest.importorskip("control")

ROOT = Path(__file__).parents[1]
FIELDED = ("PID-DZ", "CT-FF", "LQR")
PLANT_IDS = {"pendulum": "BLFPendulum-v0", "scorbot": "BLFScorbot-v0"}


def nominal(env_id: str, **env_kwargs) -> controllers.NominalPlant:
    return controllers.NominalPlant.from_env(gym.make(env_id, **env_kwargs))


def paper_rollout(name: str, plant: str, **env_kwargs):
    """The benchmark's paper scenario (nominal plant, paper q0 and reference) through make_vec."""
    scenario = next(s for s in get_suite("full") if s.name == "paper")
    venv = gym.make_vec(
        PLANT_IDS[plant], 1, vectorization_mode="vector_entry_point", **{**scenario.env_kwargs, **env_kwargs}
    )
    try:
        return rollout(controllers.make(name, venv), venv, seed=0, options=scenario.options(plant)).metrics
    finally:
        venv.close()


@pytest.fixture(scope="module")
def paper_metrics():
    """Every fielded controller and the naive PID on both plants' paper scenario, once."""
    return {(name, plant): paper_rollout(name, plant) for plant in PLANT_IDS for name in (*FIELDED, "PID")}


# ---- the nominal-model terms ---------------------------------------------------------------------


@pytest.mark.parametrize("env_id", PLANT_IDS.values())
def test_deadzone_inverse_makes_the_applied_torque_the_desired_one(env_id):
    """Through the nominal deadzone the commanded torque comes out as the desired one (outside
    the smoothing band, ``|ud| ≥ 20 ε``, to 1e-9 N·m; inside it within the inverse's residual,
    below 1 N·m at ε = 0.5), and the env's own deadzone applies exactly that torque
    (``info["applied_torque"]``)."""
    env = gym.make(env_id)
    model = NominalModel(controllers.NominalPlant.from_env(env))
    desired = np.array([[-30.0, 12.0], [15.0, -10.5], [10.0, 25.0]])
    command = model.through_deadzone(desired)
    dz = env.unwrapped.nominal_params.deadzone
    applied = deadzone(command, np.array(dz.dr), np.array(dz.dl), np.array(dz.mr), np.array(dz.ml))
    np.testing.assert_allclose(applied, desired, atol=1e-9)
    assert np.all(np.abs(command) > np.abs(desired) + 1.9)  # the inverse adds the break points
    small = np.linspace(-5.0, 5.0, 1001)[:, None] * np.ones(2)
    residual = deadzone(model.through_deadzone(small), np.array(dz.dr), np.array(dz.dl), 1.0, 1.0) - small
    assert 0.4 < np.abs(residual).max() < 1.0
    env.reset(seed=0)
    _, _, _, _, info = env.step(command[0])
    np.testing.assert_allclose(info["applied_torque"], desired[0], atol=1e-9)


@pytest.mark.parametrize("env_id, pose", [("BLFPendulum-v0", (-0.8, -1.2)), ("BLFScorbot-v0", (1.3, -0.3))])
def test_holding_torques_through_the_deadzone_hold_the_nominal_plant_still(env_id, pose):
    """The compiled holding term equals the plant's ``holding_torques``; commanded through the
    deadzone inverse at rest it leaves the nominal plant's acceleration at (nearly) zero, where
    commanded as it is the deadzone swallows it and the plant accelerates."""
    plant = nominal(env_id)
    model, spec = NominalModel(plant), get_plant(plant.name)
    q = np.array([[0.3, -0.2], [-0.5, 0.4], [0.0, 0.0]])
    np.testing.assert_allclose(model.holding(q), spec.holding_torques(q, plant.params), rtol=1e-12)
    pose = np.array([pose])
    x = np.concatenate([pose, np.zeros((1, 4))], axis=1)
    held = spec.derivatives(x, model.through_deadzone(model.holding(pose)), plant.params)
    naive = spec.derivatives(x, model.holding(pose), plant.params)
    assert np.abs(held[:, 2:4]).max() < 1e-3 and np.abs(naive[:, 2:4]).max() > 5.0


def test_friction_feedforward_is_the_nominal_lugre_steady_state():
    plant = nominal("BLFPendulum-v0")
    model, fr = NominalModel(plant), plant.params.friction
    v = np.array([[-3.0, -0.2], [-0.08, 0.08], [0.2, 3.0]])  # |v| >> εv = 0.01 rad/s
    expected = lugre_steady_state(v, np.array(fr.Tv), np.array(fr.vs), np.array(fr.Ts), np.array(fr.Tc))
    np.testing.assert_allclose(model.friction(v), expected, rtol=1e-6)
    assert model.friction(np.zeros((1, 2))).tolist() == [[0.0, 0.0]]  # smoothed sign: no jump at rest


# ---- the LQR design -----------------------------------------------------------------------------


@pytest.mark.parametrize("env_id", PLANT_IDS.values())
def test_lqr_gain_is_control_lqr_on_the_zoh_linearisation(env_id):
    """K equals python-control's dlqr on the ZOH discretisation of ``control.linearize`` of the
    plant (deadzone removed, holding torques added), whose A matches a central difference of the
    plant's own derivatives; as dt → 0 it tends to the continuous ``control.lqr`` gain."""
    plant = nominal(env_id)
    ctrl = controllers.make("LQR", plant)
    design = ctrl.design
    system = controllers.lqr.rigid_system(plant.name, plant.params)
    linear = control.linearize(system, np.zeros(4), np.zeros(2))
    discrete = control.c2d(control.ss(linear.A, linear.B, np.eye(4), np.zeros((4, 2))), plant.dt, "zoh")
    gain, _, _ = control.dlqr(discrete.A, discrete.B, design.Q, design.R)
    np.testing.assert_allclose(design.K, gain, rtol=1e-8)
    spec, step = get_plant(plant.name), 1e-6
    no_deadzone = dataclasses.replace(
        plant.params, deadzone=nsmooth_envs.nonsmooth.DeadzoneParams(dr=(0.0, 0.0), dl=(0.0, 0.0))
    )
    jacobian = np.zeros((4, 4))
    for j in range(4):
        dx = np.zeros(6)
        dx[j] = step
        ahead, behind = (
            spec.derivatives(x, spec.holding_torques(x[:2], plant.params), no_deadzone) for x in (dx, -dx)
        )
        jacobian[:, j] = (ahead - behind)[:4]
    np.testing.assert_allclose(design.A, jacobian / (2 * step), atol=1e-3)
    fine = controllers.lqr.lqr_design(
        dataclasses.replace(plant, dt=1e-6), ctrl.angle_tol, ctrl.rate_tol, ctrl.torque_tol
    )
    continuous, _, _ = control.lqr(design.A, design.B, design.Q, design.R)  # dt -> 0: the tuned loop is fast
    np.testing.assert_allclose(fine.K, continuous, rtol=0.02, atol=0.002 * np.abs(continuous).max())


@pytest.mark.parametrize("env_id", PLANT_IDS.values())
@pytest.mark.parametrize("dt, delay", [(1e-3, 0), (2e-3, 0), (1e-2, 0), (1e-3, 1), (1e-3, 3)])
def test_lqr_closed_loop_is_stable_at_any_period_and_delay(env_id, dt, delay):
    plant = dataclasses.replace(nominal(env_id), dt=dt, action_delay=delay)
    design = controllers.make("LQR", plant).design
    assert design.K.shape == (2, 4 + 2 * delay)
    poles = np.linalg.eigvals(design.Ad - design.Bd @ design.K)
    assert np.abs(poles).max() < 1.0
    np.testing.assert_allclose(np.sort_complex(poles), np.sort_complex(design.poles), atol=1e-9)


def test_lqr_design_is_cached(monkeypatch):
    """A second controller with the same plant, period and weights does not redesign."""
    calls = []
    real = control.lqr
    monkeypatch.setattr(control, "lqr", lambda *a, **k: calls.append(1) or real(*a, **k))
    plant = nominal("BLFScorbot-v0")
    first = controllers.make("LQR", plant, angle_tol=0.00123)
    second = controllers.make("LQR", plant, angle_tol=0.00123)
    assert len(calls) == 1 and second.design is first.design
    controllers.make("LQR", dataclasses.replace(plant, dt=2e-3), angle_tol=0.00123)
    assert len(calls) == 2  # another period is another design


def test_missing_python_control_names_the_extra(monkeypatch):
    monkeypatch.setitem(sys.modules, "control", None)  # import control -> ImportError
    assert "LQR" in controllers.available()
    with pytest.raises(ImportError, match=r"nsmooth-envs\[control\]"):
        controllers.make("LQR", gym.make("BLFPendulum-v0"))
    controllers.make("PID-DZ", gym.make("BLFPendulum-v0"))  # the others need no python-control


def test_pyproject_has_the_control_extra_also_in_dev():
    text = (ROOT / "pyproject.toml").read_text()
    assert 'control = ["control>=0.10"]' in text
    dev = next(line for line in text.splitlines() if line.startswith("dev = ["))
    assert '"control' in text[text.index(dev) : text.index("]", text.index(dev))]


# ---- the tuned defaults -------------------------------------------------------------------------


@pytest.mark.parametrize("plant", PLANT_IDS)
def test_default_gains_are_the_tuned_ones(plant):
    tuning = json.loads((ROOT / "results" / "tuning" / plant / "classical.json").read_text())
    scenario = tuning["scenario"]  # the tuning scenario: no benchmark column shares an episode
    assert scenario["name"] == nsmooth_envs.scenarios.TUNING.name
    assert max(scenario["seeds"]) < nsmooth_envs.scenarios.TUNING_SEEDS_END
    best = {r["controller"]: r["best"]["gains"] for r in tuning["results"]}
    assert set(best) == set(FIELDED)
    env = gym.make(PLANT_IDS[plant])
    for name, gains in best.items():
        ctrl = controllers.make(name, env)
        for g, value in gains.items():
            np.testing.assert_allclose(getattr(ctrl, g), np.broadcast_to(value, (2,)), rtol=1e-12)


def test_default_gains_are_capped_to_the_control_period():
    """At 1 ms the tuned gains; at 10 ms scaled to ω = 0.2 / dt with the same damping (kp ∝ ω²,
    kd ∝ ω, ki ∝ ω³); gains passed explicitly are kept."""
    fast = controllers.make("PID-DZ", nominal("BLFPendulum-v0"))
    slow = controllers.make("PID-DZ", nominal("BLFPendulum-v0", dt=1e-2))
    inertia = np.asarray(fast.plant.inertia)
    omega = np.sqrt(np.max(fast.kp / inertia))
    assert omega * 1e-3 <= BANDWIDTH_PER_SAMPLE * 1.001
    s = BANDWIDTH_PER_SAMPLE / (omega * 1e-2)
    np.testing.assert_allclose([slow.kp, slow.kd, slow.ki], [fast.kp * s**2, fast.kd * s, fast.ki * s**3])
    kept = controllers.make("PID-DZ", nominal("BLFPendulum-v0", dt=1e-2), kp=1.0, ki=2.0, kd=3.0)
    assert (kept.kp[0], kept.ki[0], kept.kd[0]) == (1.0, 2.0, 3.0)


# ---- closed loop ----------------------------------------------------------------------------------


def test_lqr_never_leaves_the_funnel_on_the_pendulum_paper_scenario(paper_metrics):
    m = paper_metrics["LQR", "pendulum"]
    assert m["violation_steps"][0] == 0 and not m["failed"][0]
    assert m["max_xi"].max() < 0.95  # measured 0.904 / 0.579


@pytest.mark.parametrize("plant", PLANT_IDS)
def test_fielded_controllers_hold_the_paper_scenario_where_naive_pid_does_not(paper_metrics, plant):
    """Measured (1 ms, 10 s; steady-state RMS per joint after 2 s): the naive PID violates in
    8105 steps at 60.8 / 35.2 mrad (pendulum) and 4722 steps at 6.44 / 6.37 mrad (scorbot);
    PID-DZ, CT-FF and LQR in none: pendulum 0.053 / 0.015, 0.115 / 0.112 and 0.157 / 0.106
    mrad (max ξ 0.831, 0.831, 0.904), scorbot 0.002 / 0.005, 0.018 / 0.114 and 0.051 / 0.065
    mrad (max ξ 0.917, 0.749, 0.981)."""
    pid = paper_metrics["PID", plant]
    assert pid["violation_steps"][0] > 4000
    for name in FIELDED:
        m = paper_metrics[name, plant]
        assert m["violation_steps"][0] == 0, name
        assert np.all(m["rms_e_ss"] < 1e-3) and np.all(m["rms_e_ss"] < 0.1 * pid["rms_e_ss"]), name


@pytest.mark.parametrize("name", FIELDED)
def test_fielded_controllers_run_at_2ms_and_at_100hz_through_action_repeat(name):
    """At 2 ms (the env's dt) and at 100 Hz (ActionRepeat of 10 on the 1 ms env, the controller
    built on dt = 10 ms) they stay stable: no fall, bounded error."""
    m = paper_rollout(name, "pendulum", dt=2e-3, episode_seconds=3.0)
    assert not m["failed"][0] and m["max_xi"].max() < 5.0
    from nsmooth.agents.rl.wrappers import ActionRepeat

    env = ActionRepeat(gym.make("BLFPendulum-v0", episode_seconds=3.0), 10)
    ctrl = controllers.make(name, dataclasses.replace(controllers.NominalPlant.from_env(env), dt=1e-2))
    obs, _ = env.reset(seed=0)
    for _ in range(300):
        obs, _, terminated, truncated, info = env.step(ctrl.predict(obs)[0])
        assert not terminated
    # bounded, not tight: at 100 Hz the defaults are scaled to ω = 20 rad/s (PID-DZ's integral
    # corner with them) and leave up to ~60 mrad after 3 s
    assert truncated and np.abs(info["tracking_error"]).max() < 0.1


@pytest.mark.parametrize("name", FIELDED)
def test_fielded_controllers_told_one_period_of_latency_hold_the_funnel_without_chattering(name):
    """Told of one period of latency, the fielded controllers hold the pendulum's funnel with a
    torque that does not chatter. PID-DZ and CT-FF predicted the error with an acceleration
    differenced from two successive ė: at their tuned gains that doubled the derivative's
    high-frequency gain, and the loop chattered (TV 4.5e6 N·m over 10 s) and left the funnel in
    19 of the benchmark's 20 ``latency1`` episodes, where the same controllers told nothing left in
    none; they now predict at the measured ė."""
    m = paper_rollout(name, "pendulum", action_delay=1, episode_seconds=3.0)
    assert not m["failed"][0] and m["violation_steps"][0] == 0
    u_max = float(gym.make("BLFPendulum-v0").action_space.high.max())
    assert m["tv_u"].max() / 3.0 < 20.0 * u_max  # the benchmark's chattering bound (cells.CHATTER_TV_RATE)


@pytest.mark.parametrize("delay", [1, 3])
def test_lqr_designed_for_the_latency_holds_where_a_latency_blind_one_leaves(delay):
    """Measured (pendulum paper, 3 s, the Bryson weights below, those tuned on the paper episode
    in 2026-12): aware 0 violating steps at one and three periods of latency (max ξ 0.89, 0.87);
    the same weights designed for no latency 17 and 36 steps. Fixed weights: the test is of the
    design's delay augmentation, not of whichever defaults the tuning gives."""
    weights = {"angle_tol": 0.0004403, "rate_tol": 0.046, "torque_tol": 50.0}
    results = []
    for aware in (True, False):
        venv = gym.make_vec("BLFPendulum-v0", 1, action_delay=delay, episode_seconds=3.0)
        plant = controllers.NominalPlant.from_env(venv)
        ctrl = controllers.make(
            "LQR", plant if aware else dataclasses.replace(plant, action_delay=0), **weights
        )
        results.append(rollout(ctrl, venv, seed=0).metrics["violation_steps"][0])
    assert results[0] == 0 and results[1] > 10


@pytest.mark.parametrize("name", FIELDED)
def test_batch_rows_equal_single_controllers_and_save_load_resumes(tmp_path, name):
    venv = gym.make_vec("BLFScorbot-v0", 3, param_spread=0.2, action_delay=2)  # state in every law
    batch = controllers.make(name, venv)
    singles = [controllers.make(name, venv) for _ in range(3)]
    obs, _ = venv.reset(seed=7)
    for _ in range(30):
        action, _ = batch.predict(obs)
        for k, single in enumerate(singles):
            np.testing.assert_array_equal(single.predict(obs[k])[0], action[k])
        obs, *_ = venv.step(action)
    clone = controllers.load(batch.save(tmp_path / name))
    np.testing.assert_array_equal(clone.predict(obs)[0], batch.predict(obs)[0])


@pytest.mark.parametrize("env_id", nsmooth_envs.ENV_IDS)
@pytest.mark.parametrize("delay", [0, 2])
def test_the_compiled_laws_are_the_numpy_laws(env_id, delay):
    """``predict`` runs each law compiled (controllers/classical_loop.py); the class's numpy
    ``_torque`` is the law as written in the docstrings. Along a closed-loop trajectory of 16
    envs, from a reset with random initial errors through 40 steps (integrals, predicted errors
    and commands in flight carried), the two give the same torques to rounding."""
    venv = gym.make_vec(
        env_id, 16, vectorization_mode="vector_entry_point", action_delay=delay, param_spread=0.2
    )
    q0 = np.asarray(get_plant(nsmooth_envs.plant_of(env_id)).q0)
    for name in ("zero", "PD", "PID", "CT-PD", "PID-DZ", "CT-FF", "LQR"):
        obs, _ = venv.reset(
            seed=3, options={"q0": q0 + np.random.default_rng(1).uniform(-0.05, 0.05, (16, 2))}
        )
        compiled, written = controllers.make(name, venv), controllers.make(name, venv)
        state, u_max = written.initial_state(16), written.plant.torque_limit
        for k in range(40):
            start = np.full(16, k == 0)
            u, _ = compiled.predict(obs, episode_start=start)
            reference = np.clip(written._torque(obs, state, start), -u_max, u_max)
            np.testing.assert_allclose(u, reference, rtol=1e-11, atol=1e-9, err_msg=f"{name} at step {k}")
            obs, *_ = venv.step(u)
        assert np.abs(u).max() > 0 or name == "zero"
