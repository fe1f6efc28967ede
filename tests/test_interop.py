"""The contracts Gymnasium's own vector and env tests hold its envs to, asserted on our ids.

Gymnasium (1.4) tests its vector envs in ``tests/vector/`` and ``tests/envs/registration/
test_make_vec.py`` on toy envs; a custom vector env registered through ``vector_entry_point``
owes the same behaviour, and ``SyncVectorEnv`` over the single env is the reference it must
equal (Gymnasium's ``data_equivalence``, exact: values, dtypes, shapes, the ``_key`` masks,
``final_obs`` / ``final_info``). Which of Gymnasium's tests each test mirrors is in its docstring.
"""

from __future__ import annotations

import copy
import pickle
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env, data_equivalence
from gymnasium.utils.env_match import check_environments_match
from gymnasium.vector import AutoresetMode
from gymnasium.vector.utils import batch_space
from gymnasium.wrappers import vector as vector_wrappers

from nsmooth_envs import TrackingVectorEnv

N = 3
PUSH = {"BLFPendulum-v0": 500.0, "BLFScorbot-v0": 40.0}
"""A torque that drives env 0 out of its funnel in 22 (pendulum) or 51 (arm) steps."""
SHORT = {"BLFPendulum-v0": 0.03, "BLFScorbot-v0": 0.06}
"""``episode_seconds`` a little longer than that: the other envs truncate."""


def episode_kwargs(env_id: str) -> dict:
    """Episodes that end both ways within a few dozen steps: env 0, pushed, terminates on a funnel
    violation; the others run to the truncation."""
    return {"episode_seconds": SHORT[env_id], "terminate_on_violation": True, "reference": "multisine"}


def vector_pair(env_id: str, mode: AutoresetMode = AutoresetMode.NEXT_STEP, n: int = N, **kwargs):
    """Our native vector env and ``SyncVectorEnv`` over the single env, made alike."""
    native = gym.make_vec(env_id, n, autoreset_mode=mode, **kwargs)
    sync = gym.make_vec(
        env_id, n, vectorization_mode="sync", vector_kwargs={"autoreset_mode": mode}, **kwargs
    )
    assert isinstance(native, TrackingVectorEnv) and isinstance(sync, gym.vector.SyncVectorEnv)
    return native, sync


def actions(env_id: str, steps: int, seed: int = 0) -> np.ndarray:
    """``(steps, N, 2)`` torques: env 0 pushed, env 1 random within the bound, the rest idle."""
    rng = np.random.default_rng(seed)
    u = np.zeros((steps, N, 2))
    u[:, 0] = (PUSH[env_id], -PUSH[env_id])
    u[:, 1] = rng.uniform(-1.0, 1.0, (steps, 2)) * PUSH[env_id] * 0.2
    return u


def difference(a, b, path: str = "") -> str | None:
    """Where ``a`` and ``b`` first differ for ``data_equivalence(exact=True)``, or None."""
    if data_equivalence(a, b, exact=True):
        return None
    if isinstance(a, dict) and isinstance(b, dict):
        if a.keys() != b.keys():
            return f"{path or 'top'}: keys {sorted(a.keys() ^ b.keys())} in one only"
        return next(d for k in a if (d := difference(a[k], b[k], f"{path}[{k!r}]")) is not None)
    if isinstance(a, tuple | list) and isinstance(b, tuple | list) and len(a) == len(b):
        return next(
            d
            for k, (x, y) in enumerate(zip(a, b, strict=True))
            if (d := difference(x, y, f"{path}[{k}]")) is not None
        )
    return f"{path}: {a!r} != {b!r}"


def assert_same(a, b, when: str) -> None:
    where = difference(a, b)
    assert where is None, f"{when}: {where}"


# --- autoreset modes against SyncVectorEnv (tests/vector/test_autoreset_mode.py) ---------------


def run_against_sync(env_id: str, mode: AutoresetMode, steps: int) -> tuple[int, int]:
    """Step both envs through the same actions, comparing every return exactly; with DISABLED
    reset the ended envs by mask. Returns (terminations, truncations) seen."""
    native, sync = vector_pair(env_id, mode, **episode_kwargs(env_id))
    assert native.metadata["autoreset_mode"] is mode is sync.metadata["autoreset_mode"]
    assert_same(native.reset(seed=7), sync.reset(seed=7), "reset")
    ends = [0, 0]
    for t, u in enumerate(actions(env_id, steps)):
        ours, theirs = native.step(u), sync.step(u)
        assert_same(ours, theirs, f"step {t}")
        terminated, truncated, infos = ours[2], ours[3], ours[4]
        ends[0], ends[1] = ends[0] + int(terminated.sum()), ends[1] + int(truncated.sum())
        if mode == AutoresetMode.SAME_STEP and "final_obs" in infos:
            for k in np.flatnonzero(infos["_final_obs"]):
                assert infos["final_obs"][k] in native.single_observation_space
        if mode == AutoresetMode.DISABLED and (terminated | truncated).any():
            mask = terminated | truncated
            assert_same(
                native.reset(options={"reset_mask": mask}),
                sync.reset(options={"reset_mask": mask}),
                f"masked reset after step {t}",
            )
    native.close()
    sync.close()
    return ends[0], ends[1]


@pytest.mark.parametrize("mode", list(AutoresetMode))
def test_each_autoreset_mode_matches_sync_vector_env_step_for_step(env_id, mode):
    """Mirrors test_autoreset_next_step / _within_step / _disabled and test_same_step_final_obs
    (tests/vector/test_autoreset_mode.py), and test_vector_env_equal's exact comparison
    (tests/vector/test_vector_env.py), on real episodes that terminate and truncate."""
    steps = round(2.3 * SHORT[env_id] / 1e-3)  # two episodes and a bit
    terminations, truncations = run_against_sync(env_id, mode, steps)
    assert terminations >= 2 and truncations >= 2 * (N - 1)  # both ends happened, more than once


@pytest.mark.parametrize("mode", list(AutoresetMode))
def test_the_autoreset_mode_may_be_given_as_the_enum_its_value_or_its_name(mode):
    """Mirrors test_autoreset_metadata and test_make_vec_autoreset: metadata holds the enum."""
    for given in (mode, mode.value, mode.name):
        env = gym.make_vec("BLFPendulum-v0", 2, autoreset_mode=given)
        assert env.metadata["autoreset_mode"] is mode
        env.close()
    with pytest.raises(ValueError, match="autoreset_mode"):
        gym.make_vec("BLFPendulum-v0", 2, autoreset_mode="sometimes")


# --- seeding and masked resets (tests/vector/test_vector_env.py) ---------------------------------


def test_an_int_seed_is_the_seed_list_s_to_s_plus_n_minus_1_and_none_keeps_the_generators():
    """Mirrors test_random_seeding_basics: ``reset(seed=s)`` seeds env k with ``s + k``, as
    ``SyncVectorEnv`` does; ``seed=None`` then draws on from the same generators."""
    kwargs = {"reference": "smooth_random", "param_spread": 0.2}
    native, sync = vector_pair("BLFScorbot-v0", **kwargs)
    by_int = native.reset(seed=3)
    assert_same(by_int, native.reset(seed=[3, 4, 5]), "seed list")
    assert_same(by_int, sync.reset(seed=[3, 4, 5]), "sync")
    assert native.np_random_seed == sync.np_random_seed == (3, 4, 5)  # per env, as SyncVectorEnv's
    assert_same(native.reset(), sync.reset(), "the next episodes, unseeded")
    assert native.np_random_seed == sync.np_random_seed == (3, 4, 5)
    u = np.ones((N, 2))
    assert_same(native.step(u), sync.step(u), "a step of them")
    native.reset(seed=3)
    assert not data_equivalence(native.step(u)[0], sync.step(u)[0])  # other plants and references
    with pytest.raises(ValueError, match="seed"):
        native.reset(seed=[1, 2])


def test_a_masked_reset_resets_and_seeds_only_the_masked_envs_and_reports_only_them():
    """Mirrors test_partial_reset: the unmasked envs keep their observations and generators, and
    (as ``SyncVectorEnv``'s) the infos carry only the reset envs, their ``_key`` masks False
    elsewhere."""
    native, sync = vector_pair("BLFPendulum-v0", AutoresetMode.DISABLED, reference="smooth_random")
    for env in (native, sync):
        first, _ = env.reset(seed=[0, 1, 2])
        for _ in range(3):
            stepped, *_ = env.step(np.ones((N, 2)))
        again, _ = env.reset(seed=[0, 1, 0], options={"reset_mask": np.array([True, True, False])})
        assert np.array_equal(again[:2], first[:2]) and np.array_equal(again[2], stepped[2])
    mask = np.array([False, True, False])
    options = {"reset_mask": mask}
    ours = native.reset(seed=[5, 6, 7], options=options)
    assert options == {"reset_mask": mask}  # left as given (SyncVectorEnv pops the mask)
    assert_same(ours, sync.reset(seed=[5, 6, 7], options={"reset_mask": mask}), "masked reset")
    assert ours[1]["_xi"].tolist() == mask.tolist()
    for _ in range(2):
        assert_same(native.step(np.ones((N, 2))), sync.step(np.ones((N, 2))), "steps after it")


BAD_MASKS = [
    ("a list", [True, False, True], TypeError),
    ("too short", np.array([True]), ValueError),
    ("too long", np.array([True, True, False, False]), ValueError),
    ("2-d", np.array([[True, True, True]]), ValueError),
    ("all False", np.zeros(N, dtype=bool), ValueError),
    ("ints", np.array([1, 1, 0]), TypeError),
    ("floats", np.array([1.0, 1.0, 0.0]), TypeError),
]


@pytest.mark.parametrize("what, mask, error", BAD_MASKS, ids=[m[0] for m in BAD_MASKS])
def test_a_bad_reset_mask_is_refused_as_sync_vector_env_refuses_it_and_changes_nothing(what, mask, error):
    """Mirrors test_partial_reset_failure: the same exception type, named for the mask."""
    native, sync = vector_pair("BLFPendulum-v0", AutoresetMode.DISABLED)
    untouched = gym.make_vec("BLFPendulum-v0", N, autoreset_mode=AutoresetMode.DISABLED)
    for env in (native, sync, untouched):
        env.reset(seed=0)
    for env in (native, sync):
        with pytest.raises(error, match="reset_mask"):
            env.reset(options={"reset_mask": mask})
    assert_same(native.step(np.ones((N, 2))), untouched.step(np.ones((N, 2))), "the step after")


@pytest.mark.parametrize(
    "bad, error",
    [
        (np.zeros((N - 1, 2)), ValueError),
        (np.zeros((N + 1, 2)), ValueError),
        (0, TypeError),
        (0.5, TypeError),
    ],
    ids=["too few", "too many", "a scalar int", "a scalar float"],
)
def test_actions_are_one_per_env_or_refused_as_sync_vector_env_refuses_them(bad, error):
    """Mirrors test_action_count_compatibility; ours refuses before any env moves (a
    ``SyncVectorEnv`` has stepped the envs before the missing action by then)."""
    native, sync = vector_pair("BLFScorbot-v0")
    untouched = gym.make_vec("BLFScorbot-v0", N)
    for env in (native, sync, untouched):
        env.reset(seed=0)
    for env in (native, sync):
        with pytest.raises(error):
            env.step(bad)
    assert_same(native.step(np.ones((N, 2))), untouched.step(np.ones((N, 2))), "the step after")


# --- spaces, make_vec and the spec (tests/envs/registration/test_make_vec.py) -------------------


def test_the_spaces_are_the_single_envs_batched(env_id):
    """Mirrors test_vector_obs_action_spaces and the space checks of test_vector_env_equal."""
    native, sync = vector_pair(env_id)
    single = gym.make(env_id)
    assert native.single_observation_space == single.observation_space == sync.single_observation_space
    assert native.single_action_space == single.action_space == sync.single_action_space
    assert native.observation_space == batch_space(single.observation_space, N) == sync.observation_space
    assert native.action_space == batch_space(single.action_space, N) == sync.action_space
    obs, _ = native.reset(seed=0)
    assert obs in native.observation_space
    native.action_space.seed(0)
    obs, *_ = native.step(native.action_space.sample())
    assert obs in native.observation_space


SPEC_KWARGS = [
    {},
    {"num_envs": 3},
    {"vectorization_mode": "vector_entry_point"},
    {"max_episode_steps": 5},
    {"render_mode": "rgb_array"},
    {"episode_seconds": 0.5, "dt": 2e-3},
    {"autoreset_mode": AutoresetMode.SAME_STEP},
]


@pytest.mark.parametrize("kwargs", SPEC_KWARGS, ids=[",".join(k) or "defaults" for k in SPEC_KWARGS])
def test_make_vec_builds_the_native_env_and_its_spec_builds_it_again(kwargs):
    """Mirrors test_make_vec_env_id, test_make_vec_num_envs, test_make_vec_render_mode,
    test_make_vec_with_spec and test_missing_autoreset_mode_metadata (no warning)."""
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        envs = gym.make_vec("BLFPendulum-v0", **kwargs)
        again = gym.make_vec(envs.spec)
    assert type(envs) is type(again) is TrackingVectorEnv
    assert envs.num_envs == again.num_envs == kwargs.get("num_envs", 1)
    assert envs.spec == again.spec and envs.spec.id == "BLFPendulum-v0"
    assert envs.render_mode == again.render_mode == kwargs.get("render_mode")
    assert envs.metadata == again.metadata
    for space in ("observation_space", "single_observation_space", "action_space", "single_action_space"):
        assert getattr(envs, space) == getattr(again, space)
    assert envs.episode_steps == again.episode_steps
    assert_same(envs.reset(seed=1), again.reset(seed=1), "the rebuilt env's reset")


def test_make_vec_refuses_vector_kwargs_and_wrappers_for_the_native_env():
    """Gymnasium's own refusals for a ``vector_entry_point`` env (test_make_vec_vectorization_mode):
    our kwargs go in ``**kwargs``, not ``vector_kwargs``."""
    with pytest.raises(gym.error.Error, match="vector_kwargs"):
        gym.make_vec("BLFPendulum-v0", 2, vector_kwargs={"autoreset_mode": AutoresetMode.SAME_STEP})
    with pytest.raises(gym.error.Error, match="wrappers"):
        gym.make_vec("BLFPendulum-v0", 2, wrappers=[gym.wrappers.ClipAction])


# --- render, close, copies ------------------------------------------------------------------------


def test_render_gives_one_frame_per_env_as_sync_vector_env_does(env_id):
    """``VectorEnv.render`` returns a frame per sub-env (what Gymnasium's vector ``RecordVideo``
    and ``HumanRendering`` take apart: ``len(frames) == num_envs``); the same frames as
    ``SyncVectorEnv``'s."""
    native, sync = vector_pair(env_id, render_mode="rgb_array", reference="smooth_random")
    for env in (native, sync):
        env.reset(seed=4)
        for u in actions(env_id, 20):
            env.step(u)
    frames = native.render()
    assert isinstance(frames, tuple) and len(frames) == N
    assert all(f.dtype == np.uint8 and f.ndim == 3 and f.shape[2] == 3 for f in frames)
    assert_same(frames, sync.render(), "frames")
    assert not np.array_equal(frames[0], frames[2])  # each env's own


def test_close_marks_the_env_closed_and_may_be_called_again():
    env = vector_wrappers.RecordEpisodeStatistics(gym.make_vec("BLFScorbot-v0", 2))
    env.reset(seed=0)
    env.close()
    assert env.closed and env.unwrapped.closed
    env.close()


def test_pickled_and_copied_vector_envs_continue_identically(env_id):
    """Mirrors test_pickle_env (tests/envs/test_envs.py) for the vector env: mid-episode, and
    from a seeded reset."""
    env = gym.make_vec(env_id, N, **episode_kwargs(env_id))
    env.reset(seed=123)
    u = actions(env_id, 30)
    for step in u[:10]:
        env.step(step)
    twins = [pickle.loads(pickle.dumps(env)), copy.deepcopy(env)]
    ours = [env.step(step) for step in u[10:]]
    for twin in twins:
        assert_same([twin.step(step) for step in u[10:]], ours, "a copy's steps")
        assert_same(twin.reset(seed=9), env.reset(seed=9), "a copy's seeded reset")


# --- the vector wrappers (gymnasium.wrappers.vector) ---------------------------------------------

WRAPPERS = {
    "RecordEpisodeStatistics": vector_wrappers.RecordEpisodeStatistics,
    "NormalizeObservation": vector_wrappers.NormalizeObservation,
    "NormalizeReward": vector_wrappers.NormalizeReward,
    "ClipAction": vector_wrappers.ClipAction,
    "RescaleAction": lambda env: vector_wrappers.RescaleAction(env, -1.0, 1.0),
    "TransformObservation": lambda env: vector_wrappers.TransformObservation(env, lambda obs: 2.0 * obs),
    "ClipReward": lambda env: vector_wrappers.ClipReward(env, -1.0, 1.0),
    "DictInfoToList": vector_wrappers.DictInfoToList,
}


class OptionsCopied(gym.vector.VectorWrapper):
    """Hands the vector env a copy of ``options``: ``SyncVectorEnv.reset`` pops ``reset_mask``
    from the caller's dict, so a wrapper above it that reads the mask after the reset (vector
    ``RecordEpisodeStatistics``) no longer sees it and clears every env's running return
    (Gymnasium 1.4; open PR Farama-Foundation/Gymnasium#1696). Ours leaves the dict alone; the
    reference is SyncVectorEnv without that quirk."""

    def reset(self, *, seed=None, options=None):
        return self.env.reset(seed=seed, options=None if options is None else dict(options))


def without_wall_time(out):
    """``RecordEpisodeStatistics``' ``episode["t"]`` is wall-clock time: equal in no two runs."""
    if not isinstance(out, dict):
        return [without_wall_time(x) for x in out] if isinstance(out, list) else out
    return {k: without_wall_time(v) for k, v in out.items() if k not in ("t", "_t")}


@pytest.mark.parametrize("mode", list(AutoresetMode))
@pytest.mark.parametrize("name", list(WRAPPERS))
def test_gymnasium_vector_wrappers_see_what_they_see_on_sync_vector_env(name, mode):
    """Each wrapper over our env returns exactly what it returns over ``SyncVectorEnv`` (or both
    refuse the autoreset mode, as the observation wrappers refuse SAME_STEP)."""
    env_id = "BLFPendulum-v0"
    native, sync = vector_pair(env_id, mode, **episode_kwargs(env_id))
    try:
        theirs = WRAPPERS[name](OptionsCopied(sync))
    except ValueError as refusal:
        with pytest.raises(ValueError, match="autoreset_mode"):
            WRAPPERS[name](native)
        assert "autoreset_mode" in str(refusal)
        return
    ours = WRAPPERS[name](native)
    assert ours.metadata == native.metadata
    assert_same(ours.reset(seed=3), theirs.reset(seed=3), "reset")
    scale = 1.0 / PUSH[env_id] if name == "RescaleAction" else 1.0
    for t, u in enumerate(actions(env_id, 40) * scale):
        a, b = ours.step(u), theirs.step(u)
        assert_same(without_wall_time(list(a)), without_wall_time(list(b)), f"step {t}")
        if mode == AutoresetMode.DISABLED and (a[2] | a[3]).any():
            mask = a[2] | a[3]
            assert_same(
                ours.reset(options={"reset_mask": mask}),
                theirs.reset(options={"reset_mask": mask}),
                f"masked reset after step {t}",
            )


# --- the single env (tests/envs/test_envs.py, gymnasium.utils.env_checker / env_match) -----------

EXPECTED_CHECK_ENV_WARNINGS = (
    # the ones Gymnasium's test_all_env_api lets its own envs give (torques in N·m, unbounded obs)
    "A Box observation space minimum value is -infinity",
    "A Box observation space maximum value is infinity",
    "For Box action spaces, we recommend using a symmetric and normalized space",
)


def test_check_env_passes_with_only_the_warnings_gymnasium_allows_its_own_envs(env_id):
    """Mirrors test_all_env_api (check_env, render included) and test_all_env_passive_env_checker
    (no warning at all from gym.make's passive checker on reset and step)."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(gym.make(env_id, render_mode="rgb_array").unwrapped)
    unexpected = [
        str(w.message)
        for w in caught
        if not any(text in str(w.message) for text in EXPECTED_CHECK_ENV_WARNINGS)
    ]
    assert unexpected == []
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        env = gym.make(env_id)
        env.reset(seed=0)
        env.step(env.action_space.sample())
        env.close()


def test_two_envs_made_alike_match_step_for_step_renders_included(env_id):
    """Mirrors test_env_determinism_rollout with Gymnasium's check_environments_match: the id and
    its module-qualified form, across episode ends (re-seeded resets) and with renders."""
    kwargs = {
        "episode_seconds": 0.01,
        "render_mode": "rgb_array",
        "reference": "smooth_random",
        "param_spread": 0.2,
        "obs_noise": 1e-3,
    }
    check_environments_match(
        gym.make(env_id, **kwargs), gym.make(f"nsmooth_envs:{env_id}", **kwargs), num_steps=25, seed=11
    )
