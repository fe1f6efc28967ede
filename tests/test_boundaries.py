"""Bad input is refused where it enters, a refused call changes nothing, and the envs keep the
contracts Gymnasium's wrappers and vector envs (and TorchRL, SB3) rely on."""

import copy
import dataclasses
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode

import nsmooth_envs
from nsmooth_envs import FunnelParams, PendulumParams, TrackingEnv, TrackingVectorEnv
from nsmooth_envs.compiled import cache_location
from nsmooth_envs.nonsmooth import LuGreParams

# --- actions and reset masks (exact shapes, real dtypes) ---------------------------------------


@pytest.mark.parametrize("action", [np.zeros((2, 3)), np.zeros(6), np.zeros((3, 2, 1)), np.zeros(2)])
def test_vector_env_refuses_any_action_shape_but_num_envs_by_two(action):
    env = TrackingVectorEnv(3)
    env.reset(seed=0)
    before = env._core.x.copy()
    with pytest.raises(ValueError, match=r"shape \(3, 2\)"):
        env.step(action)
    np.testing.assert_array_equal(env._core.x, before)


@pytest.mark.parametrize(
    "action, error",
    [
        (np.zeros((2, 1)), ValueError),
        (np.zeros((1, 2)), ValueError),
        (np.zeros(2, dtype=complex), TypeError),
        (np.array([True, False]), TypeError),
        (np.array(["1", "2"]), TypeError),
    ],
)
def test_single_env_takes_two_real_torques_only(action, error):
    env = TrackingEnv()
    env.reset(seed=0)
    with pytest.raises(error):
        env.step(action)
    assert env._core.steps[0] == 0


@pytest.mark.parametrize(
    "mask, error",
    [
        (np.array([True, False]), ValueError),
        (np.array([1, 0, 1]), TypeError),
        ([True, False, True], TypeError),
        (np.zeros(3, dtype=bool), ValueError),
        (np.ones((3, 1), dtype=bool), ValueError),
    ],
)
def test_reset_mask_must_be_a_bool_array_of_num_envs_with_a_true(mask, error):
    """The exception types SyncVectorEnv raises (tests/test_interop.py compares them)."""
    env = TrackingVectorEnv(3)
    env.reset(seed=0)
    with pytest.raises(error, match="reset_mask"):
        env.reset(options={"reset_mask": mask})


def test_a_masked_reset_seeds_only_the_envs_it_resets():
    env = TrackingVectorEnv(2, reference="smooth_random")
    env.reset(seed=0)
    untouched = copy.deepcopy(env._core.rngs[1].bit_generator.state)
    env.reset(seed=10, options={"reset_mask": np.array([True, False])})
    assert env._core.rngs[1].bit_generator.state == untouched


# --- physical parameters and failed resets ------------------------------------------------------


@pytest.mark.parametrize(
    "make",
    [
        lambda: PendulumParams(m=(-2.0, 2.5)),
        lambda: PendulumParams(torque_limit=0.0),
        lambda: PendulumParams(joint_limit=float("nan")),
        lambda: PendulumParams(friction=LuGreParams(vs=(0.0, 0.1))),
        lambda: FunnelParams(psi0=(1.0, 1.0), psi_ss=(0.1, 0.1), M=0.5, a=float("inf")),
        lambda: nsmooth_envs.ScorbotParams(payload=-0.1),
    ],
)
def test_unphysical_parameters_cannot_be_constructed(make):
    with pytest.raises(ValueError, match="must be"):
        make()


def test_a_reset_that_raises_changes_nothing():
    env = TrackingEnv(reference="multisine")
    env.reset(seed=3)
    for _ in range(5):
        env.step(np.array([30.0, -20.0]))
    twin = copy.deepcopy(env)
    with pytest.raises(ValueError, match="outside the funnel"):
        env.reset(options={"q0": (3.0, 0.0), "reference": "paper"})
    assert env._core.steps[0] == 5 and env.unwrapped.reference == twin.unwrapped.reference
    ours, theirs = env.step(np.array([1.0, 2.0])), twin.step(np.array([1.0, 2.0]))
    np.testing.assert_array_equal(ours[0], theirs[0])
    # the generator is where it was: the next reset draws what the twin's draws
    np.testing.assert_array_equal(env.reset()[0], twin.reset()[0])


# --- numerics and caching -----------------------------------------------------------------------


def test_mixed_infinities_in_a_split_batch_raise_without_a_numpy_warning():
    env = TrackingVectorEnv(512)
    env.reset(seed=0)
    actions = np.zeros((512, 2))
    actions[7] = (np.inf, -np.inf)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with pytest.raises(ValueError, match="action of env 7 must be finite"):
            env.step(actions)


def test_cache_location_falls_back_to_a_writable_dir_then_to_no_cache(tmp_path, monkeypatch):
    monkeypatch.setattr(nsmooth_envs.compiled.numba.config, "CACHE_DIR", "")
    blocker = tmp_path / "a-file"
    blocker.write_text("")
    unwritable = str(blocker / "sub")  # under a file: no one can make it, root neither
    with pytest.warns(UserWarning, match="caching compiled kernels in"):
        assert cache_location(unwritable, unwritable, str(tmp_path / "c")) == (True, str(tmp_path / "c"))
    with pytest.warns(UserWarning, match="compiled in every process"):
        assert cache_location(unwritable, unwritable, unwritable) == (False, None)
    assert cache_location(str(tmp_path / "tree"), unwritable, unwritable) == (True, None)


# --- the contracts other libraries rely on ------------------------------------------------------


def test_an_unknown_keyword_gives_pythons_own_error_wording():
    """TorchRL's GymEnv retries without a keyword only on Python's standard wording."""
    with pytest.raises(TypeError, match="unexpected keyword argument 'frame_skip'"):
        gym.make("BLFPendulum-v0", frame_skip=2)


def test_info_cost_is_a_numpy_float64_like_the_other_entries():
    env = TrackingEnv()
    _, info = env.reset(seed=0)
    assert type(info["cost"]) is np.float64
    assert type(env.step(np.zeros(2))[4]["cost"]) is np.float64


@pytest.mark.parametrize("mode", [AutoresetMode.SAME_STEP, AutoresetMode.NEXT_STEP])
def test_native_autoreset_modes_match_sync_vector_env(mode):
    kwargs = {"episode_seconds": 0.004, "reference": "multisine"}
    native = gym.make_vec("BLFPendulum-v0", 3, autoreset_mode=mode, **kwargs)
    sync = gym.vector.SyncVectorEnv([lambda: gym.make("BLFPendulum-v0", **kwargs)] * 3, autoreset_mode=mode)
    assert native.metadata["autoreset_mode"] == mode
    for env in (native, sync):
        env.reset(seed=5)
    rng = np.random.default_rng(0)
    for _ in range(11):
        actions = rng.uniform(-50, 50, (3, 2))
        a, b = native.step(actions), sync.step(actions)
        for x, y in zip(a[:4], b[:4], strict=True):
            np.testing.assert_array_equal(x, y)
        np.testing.assert_array_equal(a[4]["xi"], b[4]["xi"])
        if "final_obs" in b[4]:
            assert np.array_equal(a[4]["_final_obs"], b[4]["_final_obs"])
            for k in np.flatnonzero(b[4]["_final_obs"]):
                np.testing.assert_array_equal(a[4]["final_obs"][k], b[4]["final_obs"][k])
                np.testing.assert_array_equal(a[4]["final_info"]["xi"][k], b[4]["final_info"]["xi"][k])


def test_disabled_autoreset_refuses_to_step_an_ended_env_until_it_is_reset():
    env = gym.make_vec("BLFPendulum-v0", 2, autoreset_mode="DISABLED", episode_seconds=0.002)
    env.reset(seed=0)
    env.step(np.zeros((2, 2)))
    assert env.step(np.zeros((2, 2)))[3].all()
    with pytest.raises(ValueError, match="reset_mask"):
        env.step(np.zeros((2, 2)))
    env.reset(options={"reset_mask": np.array([True, True])})
    assert not env.step(np.zeros((2, 2)))[3].any()


def test_termination_reason_is_none_where_no_env_terminated_as_in_sync_vector_env():
    env = TrackingVectorEnv(2, episode_seconds=0.5)
    env.reset(seed=0, options={"q0": np.array([[1.0, 0.5], [0.87, 0.78]])})
    for _ in range(400):
        _, _, terminated, _, infos = env.step(np.array([[500.0, 0.0], [0.0, 0.0]]))
        if terminated.any():
            break
    assert terminated.tolist() == [True, False]
    assert infos["termination_reason"].tolist() == ["joint_limit", None]


def test_make_vec_honours_render_mode_and_max_episode_steps():
    env = gym.make_vec("BLFScorbot-v0", 2, render_mode="rgb_array", max_episode_steps=3)
    env.reset(seed=0)
    truncated = [env.step(np.zeros((2, 2)))[3].all() for _ in range(3)]
    assert truncated == [False, False, True]
    frames = env.render()  # one per env
    assert len(frames) == 2 and all(frame.shape == (300, 480, 3) for frame in frames)


def test_time_aware_observation_reads_the_episode_length_from_the_spec():
    env = gym.wrappers.TimeAwareObservation(gym.make("BLFPendulum-v0", dt=2e-3, episode_seconds=1.0))
    assert env.max_timesteps == 500
    assert env.reset(seed=0)[0].shape == (24,)


def test_np_random_seed_is_the_seed_given():
    env = gym.make_vec("BLFPendulum-v0", 2)
    env.reset(seed=42)
    assert env.np_random_seed == (42, 43)  # one per env, as SyncVectorEnv's
    single = gym.make("BLFPendulum-v0")
    single.reset(seed=42)
    assert single.unwrapped.np_random_seed == 42


def test_render_fps_is_real_time_at_the_control_rate():
    assert gym.make("BLFPendulum-v0", dt=2e-3).metadata["render_fps"] == 500
    assert gym.make_vec("BLFPendulum-v0", 2).metadata["render_fps"] == 1000


def test_env_specs_survive_copies():
    env = gym.make("BLFScorbot-v0", episode_seconds=2.0)
    spec = copy.deepcopy(env.unwrapped).spec
    assert dataclasses.is_dataclass(spec) and spec.max_episode_steps == 2000 and spec.id == "BLFScorbot-v0"


# --- the funnel's episode metrics where loggers look ---------------------------------------------


def test_record_funnel_statistics_reports_what_rollout_measures():
    from nsmooth_envs.evaluation import rollout
    from nsmooth_envs.wrappers import funnel_statistics

    def policy(obs):  # a PD that leaves the funnel now and then
        return -300.0 * obs[[5, 16]] - 30.0 * obs[[6, 17]]

    kwargs = {"episode_seconds": 3.0}
    env = nsmooth_envs.RecordFunnelStatistics(
        gym.wrappers.RecordEpisodeStatistics(gym.make("BLFPendulum-v0", **kwargs))
    )
    obs, _ = env.reset(seed=1)
    done = False
    while not done:
        obs, _, terminated, truncated, info = env.step(policy(obs))
        done = terminated or truncated
    expected = funnel_statistics(rollout(policy, gym.make("BLFPendulum-v0", **kwargs), seed=1).metrics)
    assert {"r", "l", "t"} <= set(info["episode"])  # merged into RecordEpisodeStatistics' dict
    for key, value in expected.items():
        np.testing.assert_allclose(info["episode"][key], value[0])
    assert 0.0 < info["episode"]["funnel_violation_fraction"] < 1.0  # a case that tells metrics apart


@pytest.mark.parametrize("mode", [AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP])
def test_vector_funnel_statistics_match_the_single_env_episode_by_episode(mode):
    from nsmooth_envs.wrappers import RecordFunnelStatisticsVector

    kwargs = {"episode_seconds": 0.05, "reference": "multisine"}
    venv = RecordFunnelStatisticsVector(
        gym.make_vec("BLFPendulum-v0", 2, autoreset_mode=mode, **kwargs), transient=0.02
    )
    singles = [
        nsmooth_envs.RecordFunnelStatistics(gym.make("BLFPendulum-v0", **kwargs), transient=0.02)
        for _ in range(2)
    ]
    venv.reset(seed=4)
    for k, env in enumerate(singles):
        env.reset(seed=4 + k)
    rng = np.random.default_rng(2)
    seen = 0
    for _ in range(160):  # three episodes each (NEXT_STEP: 51 steps an episode)
        actions = rng.uniform(-80, 80, (2, 2))
        _, _, _, _, infos = venv.step(actions)
        for k, env in enumerate(singles):
            if mode == AutoresetMode.NEXT_STEP and getattr(env, "_ended", False):
                env.reset()
                env._ended = False
                continue
            _, _, terminated, truncated, info = env.step(actions[k])
            if terminated or truncated:
                assert infos["_episode"][k]
                for key in ("funnel_max_xi", "funnel_violation_fraction", "funnel_rms_e_ss"):
                    assert infos["episode"][key][k] == pytest.approx(info["episode"][key], nan_ok=True)
                seen += 1
                if mode == AutoresetMode.SAME_STEP:
                    env.reset()
                else:
                    env._ended = True
    assert seen == 6


def test_action_repeat_plays_its_videos_in_real_time():
    from nsmooth.agents.rl.wrappers import ActionRepeat

    assert ActionRepeat(gym.make("BLFPendulum-v0"), 10).metadata["render_fps"] == 100


# --- realism: actuation latency and encoder quantisation (docs/model.md#realism, [A16], [A17])
# -----------------


@pytest.mark.parametrize("delay", [1, 3])
def test_a_delayed_env_is_the_undelayed_env_fed_the_command_from_delay_periods_before(delay):
    delayed, ideal = TrackingEnv("scorbot", action_delay=delay), TrackingEnv("scorbot")
    delayed.reset(seed=0)
    ideal.reset(seed=0)
    commands = np.random.default_rng(1).uniform(-30, 30, (40, 2))
    late = np.concatenate([np.zeros((delay, 2)), commands])  # nothing was commanded before t = 0
    for k in range(40):
        a = delayed.step(commands[k])
        b = ideal.step(late[k])
        np.testing.assert_array_equal(a[0], b[0])
        np.testing.assert_array_equal(a[4]["applied_torque"], b[4]["applied_torque"])
        np.testing.assert_array_equal(a[4]["commanded_torque"], commands[k])


def test_the_actuator_queue_is_part_of_the_state_copies_carry():
    env = TrackingEnv(action_delay=2)
    env.reset(seed=0)
    env.step(np.array([100.0, 50.0]))
    twin = copy.deepcopy(env)
    for _ in range(3):
        np.testing.assert_array_equal(env.step(np.zeros(2))[0], twin.step(np.zeros(2))[0])
    env.reset(seed=0)  # a new episode starts with an empty queue
    assert env.step(np.array([100.0, 50.0]))[4]["applied_torque"].tolist() == [0.0, 0.0]


def test_an_encoder_reports_whole_counts_and_their_difference_as_the_velocity():
    resolution = 2 * np.pi / 2**14
    env = TrackingEnv(encoder_resolution=resolution)
    obs, _ = env.reset(seed=0)
    q_cols, v_cols = [0, 11], [1, 12]
    assert obs[v_cols].tolist() == [0.0, 0.0]  # no velocity sensor, and no earlier count yet
    previous = obs[q_cols]
    for _ in range(200):
        obs, *_ = env.step(np.array([200.0, -100.0]))
        counts = obs[q_cols] / resolution
        np.testing.assert_allclose(counts, np.round(counts), atol=1e-6)
        true_q = env.unwrapped._core.x[0, :2]
        np.testing.assert_allclose(np.abs(obs[q_cols] - true_q), 0.0, atol=resolution / 2)
        np.testing.assert_array_equal(obs[v_cols], (obs[q_cols] - previous) / env.unwrapped.dt)
        previous = obs[q_cols]
    assert np.abs(obs[v_cols]).max() > 0  # it moved by whole counts


@pytest.mark.parametrize(
    "kwargs, error",
    [
        ({"action_delay": -1}, ValueError),
        ({"action_delay": 1.5}, TypeError),
        ({"encoder_resolution": -1e-3}, ValueError),
        ({"encoder_resolution": float("nan")}, ValueError),
    ],
)
def test_realism_knobs_refuse_meaningless_values(kwargs, error):
    with pytest.raises(error, match=next(iter(kwargs))):
        TrackingEnv(**kwargs)
