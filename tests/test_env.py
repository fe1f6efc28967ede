"""The env contract (docs/design.md#env-contract): checkers, seeding, vector = single, bad input,
termination."""

import copy
import os
import pickle
import subprocess
import sys
import threading
import time

import gymnasium as gym
import numpy as np
import pytest
from conftest import rollout_actions

import nsmooth_envs
from nsmooth_envs import FunnelParams, PendulumParams, obs_index
from nsmooth_envs import compiled as _compile

INFO_KEYS = (
    "tracking_error",
    "funnel_upper",
    "funnel_lower",
    "xi",
    "violation",
    "cost",
    "applied_torque",
    "friction_torque",
    "commanded_torque",
)


def _episode(env, seed, actions, options=None):
    obs, info = env.reset(seed=seed, options=options)
    out = [obs]
    infos = [info]
    for a in actions:
        obs, r, term, trunc, info = env.step(a)
        out.append(np.append(obs, r))
        infos.append(info)
        if term or trunc:
            break
    return np.array(out[1:]), infos


def test_gymnasium_check_env_passes(env_id):
    from gymnasium.utils.env_checker import check_env

    env = gym.make(env_id, render_mode="rgb_array")
    check_env(env.unwrapped)


def test_sb3_check_env_passes(env_id):
    pytest.importorskip("stable_baselines3")
    from stable_baselines3.common.env_checker import check_env

    check_env(gym.make(env_id).unwrapped, warn=False)


def test_make_with_module_qualified_id_needs_no_import():
    code = (
        "import gymnasium as gym; env = gym.make('nsmooth_envs:BLFPendulum-v0'); "
        "obs, _ = env.reset(seed=0); print(obs.shape)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "(23,)"


def test_import_pulls_no_torch_sb3_or_matplotlib():
    code = (
        "import sys, nsmooth_envs, gymnasium as gym; gym.make('BLFPendulum-v0').reset(seed=0);"
        "print([m for m in ('torch', 'stable_baselines3', 'matplotlib') if m in sys.modules])"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


def test_info_has_every_contract_key_with_shapes(env_id):
    env = gym.make(env_id)
    _, info = env.reset(seed=1)
    _, _, _, _, info2 = env.step(np.zeros(2))
    for d in (info, info2):
        for key in INFO_KEYS:
            assert key in d
            if key != "cost":
                assert np.shape(d[key]) == (2,)
        assert d["violation"].dtype == bool
        np.testing.assert_allclose(
            d["xi"] * np.where(d["tracking_error"] >= 0, d["funnel_upper"], d["funnel_lower"]),
            d["tracking_error"],
        )
    names = env.unwrapped.obs_names
    assert len(names) == env.observation_space.shape[0] == 23 and names[-1] == "t"
    obs, *_ = env.step(np.zeros(2))
    assert obs[obs_index(env, "t")] == pytest.approx(2 * env.unwrapped.dt)
    np.testing.assert_allclose(
        obs[obs_index(env, "e_1")], obs[obs_index(env, "q_1")] - obs[obs_index(env, "yd_1")]
    )


@pytest.mark.parametrize("options", [None, {"param_spread": 0.2}])
def test_same_seed_gives_bitwise_identical_episodes(env_id, options):
    kwargs = dict(reference="smooth_random", obs_noise=(1e-3, 1e-2), param_spread=0.1)
    actions = rollout_actions(env_id, 300)
    a, _ = _episode(gym.make(env_id, **kwargs), 7, actions, options)
    b, _ = _episode(gym.make(env_id, **kwargs), 7, actions, options)
    c, _ = _episode(gym.make(env_id, **kwargs), 8, actions, options)
    assert np.array_equal(a, b)
    assert not np.array_equal(a, c)


@pytest.mark.parametrize("num_envs, threads", [(3, "numba"), (300, "numba"), (300, "pool")])
def test_vector_env_k_equals_single_env_seeded_s_plus_k(num_envs, threads, monkeypatch):
    """300 envs are split across threads: numba's where its threading layer is fast (as on
    Linux with OpenMP), and the Python pool otherwise."""
    if threads == "pool":
        monkeypatch.setattr(_compile, "_layer_fast", False)
    kwargs = dict(reference="multisine", param_spread=0.2, obs_noise=1e-3)
    steps = 120
    venv = gym.make_vec("BLFPendulum-v0", num_envs, **kwargs)
    rng = np.random.default_rng(0)
    actions = rng.uniform(-60, 60, size=(steps, num_envs, 2))
    vobs, _ = venv.reset(seed=100)
    traj = [vobs]
    for a in actions:
        traj.append(venv.step(a)[0])
    traj = np.array(traj)
    for k in (0, 1, num_envs - 1):
        env = gym.make("BLFPendulum-v0", **kwargs)
        obs, _ = env.reset(seed=100 + k)
        single = [obs] + [env.step(a)[0] for a in actions[:, k]]
        assert np.array_equal(np.array(single), traj[:, k]), f"env {k} differs"


@pytest.mark.parametrize("num_envs", [3, 300])
def test_envs_reset_with_other_params_step_with_their_own(num_envs):
    """While every env has the same parameters the step kernel loads one row of them for the
    whole batch; resetting some envs with other parameters (or all of them) must be seen."""
    heavy = PendulumParams(m=(3.0, 3.5))
    venv = gym.make_vec("BLFPendulum-v0", num_envs)
    venv.reset(seed=0)
    actions = np.random.default_rng(0).uniform(-60, 60, size=(40, num_envs, 2))

    def check(expected):
        traj = np.array([venv.step(a)[0] for a in actions])
        for k, params in expected.items():
            env = gym.make("BLFPendulum-v0")
            env.reset(seed=0, options={"params": params})
            single = np.array([env.step(a)[0] for a in actions[:, k]])
            assert np.array_equal(single, traj[:, k]), f"env {k} differs"

    mask = np.zeros(num_envs, dtype=bool)
    mask[[1, num_envs - 1]] = True
    venv.reset(options={"params": heavy, "reset_mask": mask})
    check({0: PendulumParams(), 1: heavy, num_envs - 1: heavy})
    venv.reset(options={"params": heavy})
    check({0: heavy, num_envs - 1: heavy})


def test_split_batches_use_numba_threads_only_where_they_may_run(monkeypatch):
    """numba's threads when the layer spins (omp, tbb); the pool when it is numba's workqueue,
    or in a child forked from a process that had started numba's threads."""
    calls = []

    def kernel(lo, hi):
        return lo

    def threaded(edges):
        calls.append(edges.tolist())
        return edges[:-1]

    monkeypatch.setenv("NSMOOTH_NUM_THREADS", "2")
    for fast, expect_numba in [(True, True), (False, False)]:
        monkeypatch.setattr(_compile, "_layer_fast", fast)
        calls.clear()
        assert _compile.run_rows(kernel, 1000, threaded=threaded) == [0, 500]
        assert calls == ([[0, 500, 1000]] if expect_numba else [])
    assert _compile.run_rows(kernel, 10, threaded=threaded) == [0]  # small: one inline call
    assert calls == []
    from numba.np.ufunc import parallel

    for started in (False, True):  # the fork hook, in a process that had / had not started them
        monkeypatch.setattr(parallel, "_is_initialized", started)
        monkeypatch.setattr(_compile, "_layer_fast", True)
        monkeypatch.setattr(_compile, "_layer_lock", _compile._layer_lock)  # restored after
        monkeypatch.setattr(_compile, "_pool_lock", _compile._pool_lock)
        _compile._after_fork_in_child()
        assert _compile._layer_fast is (not started)


def test_only_the_first_split_batch_probes_a_layer_that_turns_out_not_thread_safe(monkeypatch):
    """Threads that wait while the first one probes numba's threading layer must not enter it
    when it is ``workqueue`` (numba aborts on concurrent use)."""
    calls = []

    def threaded(edges):
        calls.append(threading.get_ident())
        time.sleep(0.2)  # the others queue on the probe's lock meanwhile
        return edges[:-1]

    monkeypatch.setenv("NSMOOTH_NUM_THREADS", "2")
    monkeypatch.setattr(_compile, "_layer_fast", None)
    monkeypatch.setattr(_compile.numba, "threading_layer", lambda: "workqueue")
    results = []
    workers = [
        threading.Thread(
            target=lambda: results.append(_compile.run_rows(lambda lo, hi: lo, 1000, threaded=threaded))
        )
        for _ in range(3)
    ]
    for w in workers:
        w.start()
    for w in workers:
        w.join()
    assert len(calls) == 1 and results == [[0, 500]] * 3
    assert _compile._layer_fast is False


def _vector_steps(num_envs: int) -> np.ndarray:
    venv = gym.make_vec("BLFPendulum-v0", num_envs)
    venv.reset(seed=0)
    for _ in range(5):
        obs = venv.step(np.full((num_envs, 2), 30.0))[0]
    return obs


@pytest.mark.skipif(not hasattr(os, "fork"), reason="needs fork")
def test_a_fork_of_a_process_that_ran_split_batches_still_runs_them():
    """GNU OpenMP is not fork-safe: numba ends a forked child that enters its parent's thread
    pool with SIGTERM. The child must fall back to the Python pool, with the same results."""
    expected = _vector_steps(300)  # the parent splits batches across numba's threads
    read, write = os.pipe()
    pid = os.fork()
    if pid == 0:  # the child: step a batch that splits, send the result, leave without cleanup
        try:
            os.write(write, _vector_steps(300).tobytes())
        finally:
            os._exit(0)
    os.close(write)
    with os.fdopen(read, "rb") as pipe:
        data = pipe.read()
    _, status = os.waitpid(pid, 0)
    assert os.waitstatus_to_exitcode(status) == 0
    assert np.array_equal(np.frombuffer(data).reshape(expected.shape), expected)


@pytest.mark.parametrize("mode", ["sync", "async"])
def test_make_vec_sync_and_async_match_the_native_vector_env(mode):
    native = gym.make_vec("BLFScorbot-v0", 2)
    other = gym.make_vec("BLFScorbot-v0", 2, vectorization_mode=mode)
    try:
        a, _ = native.reset(seed=3)
        b, _ = other.reset(seed=3)
        for _ in range(20):
            u = np.full((2, 2), 5.0)
            a = native.step(u)[0]
            b = other.step(u)[0]
        assert np.array_equal(a, b)
    finally:
        other.close()


def test_vector_autoreset_is_next_step():
    venv = gym.make_vec("BLFPendulum-v0", 2, episode_seconds=0.005)
    venv.reset(seed=0)
    for _ in range(5):
        _, _, term, trunc, _ = venv.step(np.zeros((2, 2)))
    assert trunc.all() and not term.any()
    obs, rew, term, trunc, info = venv.step(np.zeros((2, 2)))
    assert np.all(rew == 0) and obs[0, obs_index(venv, "t")] == 0.0
    assert venv.metadata["autoreset_mode"] == gym.vector.AutoresetMode.NEXT_STEP


def test_deepcopy_and_pickle_continue_identically(env_id):
    env = gym.make(env_id, reference="smooth_random", obs_noise=1e-3)
    env.reset(seed=5)
    actions = rollout_actions(env_id, 50)
    for a in actions[:20]:
        env.step(a)
    twins = [copy.deepcopy(env), pickle.loads(pickle.dumps(env))]
    ref = [env.step(a)[0] for a in actions[20:]]
    for twin in twins:
        assert np.array_equal(np.array([twin.step(a)[0] for a in actions[20:]]), np.array(ref))


def test_a_core_continues_bitwise_from_its_state_on_a_new_core_and_refuses_another_cores():
    """The snapshot behind an exact resume of training: arrays and generators, no pickle."""
    import json

    from nsmooth_envs.core import make_core

    kwargs = {"reference": "smooth_random", "obs_noise": 1e-3, "param_spread": 0.1, "episode_seconds": 0.05}
    a = make_core("pendulum", 3, **kwargs)
    a.seed([4, 5, 6])
    obs, info = a.new_buffers()
    a.reset(np.arange(3), None, obs, info)
    rng = np.random.default_rng(0)
    torques = rng.uniform(-5, 5, (120, 3, 2))

    def run(core, steps):  # with the resets at episode ends (new references, plants, noise)
        out = []
        for u in steps:
            obs, info = core.new_buffers()
            core.step(u, None, obs, info)
            ended = np.flatnonzero(core.steps >= core.n_steps)
            if ended.size:
                core.reset(ended, None, obs, info)
            out.append(obs.copy())
        return np.array(out)

    run(a, torques[:70])  # mid-episode, after a reset
    state = a.get_state()
    state = {
        **json.loads(json.dumps({k: v for k, v in state.items() if k != "arrays"})),
        "arrays": state["arrays"],
    }  # what a checkpoint stores: JSON and plain arrays
    ahead = run(a, torques[70:])
    b = make_core("pendulum", 3, **kwargs)
    b.set_state(state)
    assert np.array_equal(run(b, torques[70:]), ahead)

    other = make_core("pendulum", 2, **kwargs)
    before = other.get_state()
    with pytest.raises(ValueError, match="must be float64"):
        other.set_state(state)
    bad = {**state, "rngs": [{"bit_generator": "MT19937"}] * 3}
    with pytest.raises(ValueError, match="PCG64 generator states"):
        make_core("pendulum", 3, **kwargs).set_state(bad)
    with pytest.raises(ValueError, match="reference kind"):
        make_core("pendulum", 3, **{**kwargs, "reference": "paper"}).set_state(state)
    after = other.get_state()
    assert all(np.array_equal(before["arrays"][k], after["arrays"][k]) for k in before["arrays"])


def test_nan_action_raises_and_leaves_state_untouched(env_id):
    env = gym.make(env_id)
    env.reset(seed=0)
    env.step(np.ones(2))
    before = env.unwrapped._core.x.copy()
    with pytest.raises(ValueError, match="action"):
        env.step(np.array([np.nan, 0.0]))
    with pytest.raises(ValueError, match="action"):
        env.step(np.array([0.0, np.inf]))
    assert np.array_equal(env.unwrapped._core.x, before)
    obs, *_ = env.step(np.ones(2))
    assert np.all(np.isfinite(obs))
    venv = gym.make_vec(env_id, 3)
    venv.reset(seed=0)
    bad = np.zeros((3, 2))
    bad[2, 1] = np.nan
    with pytest.raises(ValueError, match="env 2"):
        venv.step(bad)


@pytest.mark.parametrize("bad_value", [np.nan, np.inf, -np.inf])
def test_nonfinite_action_in_a_threaded_batch_moves_no_env(bad_value):
    """A batch large enough to be split across threads checks every action before any range
    moves, whatever the bad value (a NaN, or infinities that would cancel in a sum)."""
    venv = gym.make_vec("BLFPendulum-v0", 600)
    venv.reset(seed=0)
    core = venv.unwrapped._core
    before = core.x.copy()
    bad = np.zeros((600, 2))
    bad[450, 0] = bad_value
    bad[451, 0] = -bad_value
    with pytest.raises(ValueError, match="env 450"):
        venv.step(bad)
    assert np.array_equal(core.x, before) and np.all(core.steps == 0)
    obs, *_ = venv.step(np.zeros((600, 2)))  # the next valid step works
    assert np.all(np.isfinite(obs))


def test_out_of_range_action_is_saturated_and_reported(env_id):
    env = gym.make(env_id)
    env.reset(seed=0)
    u_max = env.action_space.high[0]
    *_, info = env.step(np.array([10 * u_max, -10 * u_max]))
    np.testing.assert_allclose(info["commanded_torque"], [u_max, -u_max])
    assert abs(info["applied_torque"][0]) < u_max  # after the deadzone


@pytest.mark.parametrize(
    "kwargs, error",
    [
        (dict(bogus=1), TypeError),
        (dict(dt=-1e-3), ValueError),
        (dict(dt=float("nan")), ValueError),
        (dict(substeps=0), ValueError),
        (dict(param_spread=1.5), ValueError),
        (dict(obs_noise=-1.0), ValueError),
        (dict(reference="nope"), ValueError),
        (dict(funnel=FunnelParams(psi0=(0.5, 0.5), psi_ss=(0.01, 0.01), M=0.2, a=1.0)), ValueError),
    ],
)
def test_bad_construction_raises_clear_errors(kwargs, error):
    with pytest.raises(error):
        gym.make("BLFPendulum-v0", **kwargs)


def test_initial_error_outside_funnel_raises_at_reset():
    env = gym.make("BLFPendulum-v0")
    with pytest.raises(ValueError, match="outside the funnel"):
        env.reset(seed=0, options={"q0": (1.2, 0.0)})
    with pytest.raises(ValueError, match="unknown reset option"):
        env.reset(seed=0, options={"q_0": (0.1, 0.0)})


def test_falling_pendulum_terminates_with_reason_and_charged_reward():
    env = gym.make("BLFPendulum-v0")
    env.reset(seed=0)
    for _ in range(5000):
        obs, reward, terminated, truncated, info = env.step(np.zeros(2))
        if terminated:
            break
    assert terminated and info["termination_reason"] == "joint_limit"
    assert reward < -100  # charged the worst reward for every remaining step
    assert np.all(np.isfinite(obs))


def test_nonfinite_state_terminates_without_nan_observation():
    env = gym.make("BLFPendulum-v0", params=PendulumParams(J=(1e-300, 0.625)))
    env.reset(seed=0)
    obs, _, terminated, _, info = env.step(np.array([400.0, 0.0]))
    assert terminated and info["termination_reason"] == "nonfinite_state"
    assert np.all(np.isfinite(obs))


def test_violation_never_pays():
    worst_inside = -0.01  # xi -> 1 on both joints at full torque: 2 * (1 - 1) - 0.01
    for terminate in (False, True):
        env = gym.make("BLFPendulum-v0", terminate_on_violation=terminate)
        env.reset(seed=0)
        _, r_inside, *_ = env.step(np.zeros(2))
        assert r_inside > worst_inside
        for _ in range(3000):
            _, r, term, _, info = env.step(np.array([-500.0, -500.0]))
            if info["cost"] > 0:
                break
        assert info["cost"] > 0
        # per joint: out gives -1, inside gives (0, 1]; so a step with `cost` joints out earns at
        # most 2 - 2 cost, which is below what those joints would earn inside
        assert r <= 2.0 - 2.0 * info["cost"]
        assert r < r_inside
        assert term == terminate
        if terminate:
            assert info["termination_reason"] == "funnel_violation" and r < -100


def test_dt_kwarg_keeps_episode_length_in_seconds():
    env = gym.make("BLFScorbot-v0", dt=2e-3, episode_seconds=0.1)
    env.reset(seed=0)
    steps = 0
    while True:
        steps += 1
        *_, truncated, _ = env.step(np.zeros(2))
        if truncated:
            break
    assert steps == 50 and env.unwrapped.dt == 2e-3


def test_param_spread_randomizes_the_true_plant_not_the_nominal():
    env = gym.make("BLFPendulum-v0", param_spread=0.2)
    env.reset(seed=0)
    p0 = env.unwrapped._core.p[0].copy()
    env.reset(seed=1)
    assert not np.array_equal(p0, env.unwrapped._core.p[0])
    assert env.unwrapped.nominal_params == PendulumParams()


def test_render_draws_the_plant_and_funnel(env_id):
    env = gym.make(env_id, render_mode="rgb_array")
    env.reset(seed=0)
    frame = env.render()
    assert frame.shape == (300, 480, 3) and frame.dtype == np.uint8
    assert len(np.unique(frame.reshape(-1, 3), axis=0)) >= 4  # background, links, funnel, marker


def test_public_attributes():
    env = gym.make("BLFScorbot-v0")
    assert env.unwrapped.dt == 1e-3
    assert env.unwrapped.nominal_params == nsmooth_envs.ScorbotParams()
    assert env.action_space.high[0] == 40.0


def test_realism_settings_are_public_on_both_envs():
    for env in (
        gym.make("BLFScorbot-v0", action_delay=2, encoder_resolution=1e-4),
        gym.make_vec("BLFScorbot-v0", 2, action_delay=2, encoder_resolution=1e-4),
    ):
        assert (env.unwrapped.action_delay, env.unwrapped.encoder_resolution) == (2, 1e-4)
