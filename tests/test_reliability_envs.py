"""Reliability of nsmooth_envs' edges: the folder lock never writes through a link, the JSON it
writes is strict, env kwargs are refused by name unless they give a finite task, and the envs'
lifecycle is Gymnasium's (no step before reset, options a dict of known keys)."""

import copy
import json
import math
import os
import re

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.error import ResetNeeded
from hypothesis import event, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

import nsmooth_envs
from nsmooth_envs import PendulumParams, TrackingEnv, TrackingVectorEnv
from nsmooth_envs.checks import MAX_EPISODE_STEPS
from nsmooth_envs.files import (
    LOCK_NAME,
    FolderLock,
    LockFileError,
    dumps_json,
    json_default,
    to_jsonable,
    write_json,
)
from nsmooth_envs.nonsmooth import LuGreParams

# --- the folder lock ------------------------------------------------------------------------------


def test_a_lock_file_linked_to_a_file_outside_the_folder_is_refused_and_the_file_left_intact(tmp_path):
    victim = tmp_path / "victim.txt"
    victim.write_bytes(b"precious results\n" * 100)
    before = victim.read_bytes()
    folder = tmp_path / "run"
    folder.mkdir()
    (folder / LOCK_NAME).symlink_to(os.path.join("..", "victim.txt"))
    with pytest.raises(LockFileError, match="symbolic link"):
        FolderLock(folder).acquire()
    assert victim.read_bytes() == before
    assert os.readlink(folder / LOCK_NAME) == os.path.join("..", "victim.txt")  # left as it was


def test_a_lock_file_linked_to_a_folder_or_dangling_is_refused_and_creates_nothing(tmp_path):
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    (elsewhere / "keep").write_text("x")
    folder = tmp_path / "run"
    folder.mkdir()
    (folder / LOCK_NAME).symlink_to(elsewhere)
    with pytest.raises(LockFileError, match="symbolic link"):
        FolderLock(folder).acquire()
    assert sorted(p.name for p in elsewhere.iterdir()) == ["keep"]
    (folder / LOCK_NAME).unlink()
    (folder / LOCK_NAME).symlink_to(tmp_path / "not-yet")  # O_CREAT must not create the target
    with pytest.raises(LockFileError, match="symbolic link"):
        FolderLock(folder).acquire()
    assert not (tmp_path / "not-yet").exists()


def test_a_lock_file_hard_linked_to_another_file_or_a_folder_is_refused_untouched(tmp_path):
    victim = tmp_path / "victim.txt"
    victim.write_bytes(b"data that must stay")
    folder = tmp_path / "run"
    folder.mkdir()
    os.link(victim, folder / LOCK_NAME)
    with pytest.raises(LockFileError, match="hard link"):
        FolderLock(folder).acquire()
    assert victim.read_bytes() == b"data that must stay"
    (folder / LOCK_NAME).unlink()
    (folder / LOCK_NAME).mkdir()
    with pytest.raises(LockFileError, match="folder"):
        FolderLock(folder).acquire()


def test_the_lock_file_holds_exactly_the_holders_pid(tmp_path):
    (tmp_path / LOCK_NAME).write_text("123456789012345678901234567890\n")  # a longer stale pid
    with FolderLock(tmp_path):
        assert (tmp_path / LOCK_NAME).read_text() == f"{os.getpid()}\n"


# --- strict JSON ----------------------------------------------------------------------------------


def _strict_loads(text: str):
    """``json.loads`` that refuses the NaN / Infinity literals, as strict parsers do."""

    def refuse(literal):
        raise ValueError(f"non-standard JSON literal {literal}")

    return json.loads(text, parse_constant=refuse)


_NON_FINITE = {
    "nan": math.nan,
    "inf": math.inf,
    "-inf": -math.inf,
    "np64": np.float64("nan"),
    "np32": np.float32("nan"),
    "np16_inf": np.float16("inf"),
    "array": np.array([1.5, np.nan, np.inf, -np.inf]),
    "array32": np.array([[np.nan, 2.0]], dtype=np.float32),
    "nested": [{"x": (math.nan, 1)}, np.array([np.nan])],
    "ok": 2.5,
    "int": 2**100,
    "flag": np.bool_(True),
    "count": np.int64(7),
}
_EXPECTED = {
    "nan": None,
    "inf": None,
    "-inf": None,
    "np64": None,
    "np32": None,
    "np16_inf": None,
    "array": [1.5, None, None, None],
    "array32": [[None, 2.0]],
    "nested": [{"x": [None, 1]}, [None]],
    "ok": 2.5,
    "int": 2**100,
    "flag": True,
    "count": 7,
}


def test_write_json_writes_every_nan_and_infinity_as_null_and_nothing_a_strict_parser_refuses(tmp_path):
    write_json(tmp_path / "m.json", _NON_FINITE)
    text = (tmp_path / "m.json").read_text()
    assert "NaN" not in text and "Infinity" not in text
    back = _strict_loads(text)
    assert back == _EXPECTED
    assert type(back["flag"]) is bool and type(back["count"]) is int


def test_dumps_json_and_to_jsonable_are_the_strict_form_other_modules_call():
    assert _strict_loads(dumps_json(_NON_FINITE, indent=2)) == _EXPECTED
    assert dumps_json({"a": [1, 2]}, indent=2) == json.dumps({"a": [1, 2]}, indent=2)  # indent honoured
    assert to_jsonable(_NON_FINITE) == _EXPECTED
    with pytest.raises(TypeError, match="set"):
        dumps_json({"s": {1, 2}})


def test_json_default_turns_numpy_non_finite_values_into_null():
    text = json.dumps({"a": np.float32("nan"), "b": np.array([np.inf, 1.0])}, default=json_default)
    assert _strict_loads(text) == {"a": None, "b": [None, 1.0]}


# --- env kwargs: refused by name, or a finite task ------------------------------------------------

_BAD_KWARGS = [
    ({"terminate_on_violation": "no"}, TypeError),
    ({"terminate_on_violation": 1}, TypeError),
    ({"dt": True}, TypeError),
    ({"substeps": True}, TypeError),
    ({"substeps": 2.0}, TypeError),
    ({"action_delay": True}, TypeError),
    ({"param_spread": "0.1"}, TypeError),
    ({"episode_seconds": "5"}, TypeError),
    ({"obs_noise": "0.1"}, TypeError),
    ({"obs_noise": True}, TypeError),
    ({"obs_noise": (1e-3, "x")}, TypeError),
    ({"reward_type": 1}, TypeError),
    ({"reference": 3}, TypeError),
    ({"action_delay": 1e300}, TypeError),
    ({"encoder_resolution": "1e-3"}, TypeError),
    ({"encoder_resolution": 5e-324}, ValueError),
    ({"encoder_resolution": 2.0**14}, ValueError),
    ({"dt": 1e300}, ValueError),
    ({"dt": 0.0}, ValueError),
    ({"dt": 1e-9}, ValueError),
    ({"obs_noise": 1e308}, ValueError),
    ({"obs_noise": (0.0, float("inf"))}, ValueError),
    ({"obs_noise": (1e-3, 1e-3, 1e-3)}, ValueError),
    ({"episode_seconds": 1e300}, ValueError),
    ({"episode_seconds": 10**400}, ValueError),
    ({"episode_seconds": 0.0}, ValueError),
    ({"action_delay": 10**9}, ValueError),
    ({"action_delay": -1}, ValueError),
    ({"substeps": 10**9}, ValueError),
    ({"param_spread": 1.0}, ValueError),
    ({"param_spread": float("nan")}, ValueError),
    ({"reward_type": "sparse"}, ValueError),
]


def _named(kwargs: dict) -> str:
    return next(iter(kwargs))


@pytest.mark.parametrize("kwargs, error", _BAD_KWARGS, ids=lambda v: repr(v)[:40])
@pytest.mark.parametrize("env_id", list(nsmooth_envs.ENV_IDS))
def test_a_wrong_type_or_an_insane_value_of_an_env_kwarg_is_refused_naming_it(kwargs, error, env_id):
    plant = nsmooth_envs.plant_of(env_id)
    for make in (
        lambda: gym.make(env_id, **kwargs),
        lambda: TrackingEnv(plant, **kwargs),
        lambda: TrackingVectorEnv(2, plant, **kwargs),
        lambda: gym.make_vec(env_id, 2, **kwargs),
    ):
        with pytest.raises(error, match=re.escape(_named(kwargs))):
            make()


def test_an_episode_of_more_steps_than_the_cap_is_refused_naming_episode_seconds_and_dt():
    with pytest.raises(ValueError, match="episode_seconds / dt"):
        TrackingEnv(dt=1e-6, episode_seconds=1e3)  # 1e9 steps
    assert TrackingEnv(dt=1e-3, episode_seconds=1e5).episode_steps == MAX_EPISODE_STEPS  # the cap itself


@pytest.mark.parametrize(
    "kwargs, error",
    [
        ({"num_envs": True}, TypeError),
        ({"num_envs": 2.0}, TypeError),
        ({"num_envs": 0}, ValueError),
        ({"max_episode_steps": 2.5}, TypeError),
        ({"max_episode_steps": 0}, ValueError),
    ],
)
def test_the_vector_envs_own_kwargs_are_checked_the_same_way(kwargs, error):
    with pytest.raises(error, match=_named(kwargs)):
        TrackingVectorEnv(**{"num_envs": 2, **kwargs})


def _finite(*values) -> bool:
    return all(np.all(np.isfinite(np.asarray(v, dtype=float))) for v in values)


def _finite_info(info: dict) -> bool:
    return _finite(*(v for k, v in info.items() if not k.startswith("_") and k != "termination_reason"))


@pytest.mark.parametrize(
    "kwargs",
    [
        {"dt": 0.1, "substeps": 1},
        {"dt": 1e-6, "episode_seconds": 1.0},
        {"substeps": 10_000},
        {"obs_noise": 100.0},
        {"obs_noise": np.array([0.0, 100.0])},
        {"encoder_resolution": 1e-12},
        {"encoder_resolution": 2 * np.pi},
        {"action_delay": 1000},
        {"episode_seconds": 1e5},
        {"param_spread": np.nextafter(1.0, 0.0)},
        {"dt": np.float32(2e-3), "substeps": np.int64(3)},
        {"terminate_on_violation": np.bool_(True)},
    ],
)
@pytest.mark.parametrize("plant", list(nsmooth_envs.ENV_IDS.values()))
def test_every_kwarg_at_its_bounds_gives_finite_observations_rewards_and_infos(kwargs, plant):
    env = TrackingEnv(plant, **kwargs)
    obs, info = env.reset(seed=0)
    assert _finite(obs) and _finite_info(info)
    u = env.action_space.high
    for k in range(3):
        obs, reward, terminated, truncated, info = env.step(u * (-1) ** k)
        assert _finite(obs, reward) and _finite_info(info)
        if terminated or truncated:
            break


def test_friction_without_static_torque_is_refused_it_would_divide_by_zero():
    with pytest.raises(ValueError, match="Ts"):
        LuGreParams(Ts=(0.0, 0.0), Tc=(0.0, 0.0))
    with pytest.raises(ValueError, match="Ts"):
        LuGreParams(Ts=(0.0, 5.0))
    with pytest.raises(ValueError, match="Ts"):  # Tc + (Ts − Tc) rounds to 0
        LuGreParams(Ts=(1e-300, 5.0), Tc=(4.8, 4.8))
    env = TrackingEnv(params=PendulumParams(friction=LuGreParams(Ts=(1.0, 1.0), Tc=(0.0, 0.0))))
    obs, info = env.reset(seed=0)  # no Coulomb torque is fine: g(v) >= Ts e^-50 > 0
    assert _finite(obs) and _finite_info(info)


# --- lifecycle: reset first, options a dict of known keys, a refused reset changes nothing -------


@pytest.mark.parametrize(
    "make",
    [
        lambda: TrackingEnv(),
        lambda: TrackingEnv("scorbot"),
        lambda: TrackingVectorEnv(3),
        lambda: gym.make_vec("BLFScorbot-v0", 2),
    ],
    ids=["single", "single-scorbot", "vector", "make_vec"],
)
def test_a_step_before_the_first_reset_raises_reset_needed_and_moves_nothing(make):
    env = make()
    core = env.unwrapped._core
    action = np.zeros(env.action_space.shape)
    with pytest.raises(ResetNeeded, match="reset"):
        env.step(action)
    assert not core.steps.any() and not core.x.any()
    env.reset(seed=0)
    obs, reward, *_ = env.step(action)
    assert np.all(np.asarray(reward) < 2.0)  # a real episode: not the zero state's perfect score


def test_a_vector_env_steps_only_once_every_env_has_been_reset():
    env = TrackingVectorEnv(3)
    env.reset(seed=0, options={"reset_mask": np.array([True, False, True])})
    with pytest.raises(ResetNeeded, match=r"\[1\]"):
        env.step(np.zeros((3, 2)))
    env.reset(options={"reset_mask": np.array([False, True, False])})
    env.step(np.zeros((3, 2)))


@pytest.mark.parametrize("options", [[("q0", (0.1, 0.0))], [], (), "q0", 1])
@pytest.mark.parametrize("which", ["single", "vector"])
def test_reset_options_that_are_not_a_dict_raise_type_error_instead_of_being_ignored(options, which):
    env = TrackingEnv() if which == "single" else TrackingVectorEnv(2)
    with pytest.raises(TypeError, match="options must be a dict"):
        env.reset(seed=0, options=options)


@pytest.mark.parametrize("options", [{"q_0": (0.1, 0.0)}, {1: 2}, {"q0": (0.0, 0.0), "speed": 3}])
@pytest.mark.parametrize("which", ["single", "vector"])
def test_unknown_reset_options_raise_naming_them_and_the_valid_ones(options, which):
    env = TrackingEnv() if which == "single" else TrackingVectorEnv(2)
    with pytest.raises(ValueError, match=r"unknown reset option.*valid: .*qdot0"):
        env.reset(seed=0, options=options)


def test_the_single_env_refuses_the_vector_envs_reset_mask():
    with pytest.raises(ValueError, match="unknown reset option.*reset_mask"):
        TrackingEnv().reset(seed=0, options={"reset_mask": np.array([True])})


@pytest.mark.parametrize("which", ["single", "vector"])
def test_a_refused_seeded_reset_leaves_the_generators_and_the_seed_as_they_were(which):
    env = (
        TrackingEnv(reference="smooth_random")
        if which == "single"
        else TrackingVectorEnv(2, reference="smooth_random")
    )
    env.reset(seed=1)
    twin = copy.deepcopy(env)
    seed_before = env.unwrapped.np_random_seed
    with pytest.raises(ValueError, match="outside the funnel"):
        env.reset(seed=99, options={"q0": (3.0, 0.0)})
    assert env.unwrapped.np_random_seed == seed_before
    np.testing.assert_array_equal(env.reset()[0], twin.reset()[0])  # the same next draws


@pytest.mark.parametrize(
    "options, error",
    [
        ([("reset_mask", np.array([True, False]))], TypeError),
        ({"reset_mask": np.array([True, False]), "q0": (3.0, 0.0)}, ValueError),
    ],
)  # outside the funnel
def test_a_refused_reset_leaves_the_funnel_statistics_wrapper_as_it_was(options, error):
    env = nsmooth_envs.RecordFunnelStatisticsVector(TrackingVectorEnv(2), transient=0.0)
    env.reset(seed=0)
    for _ in range(5):
        env.step(np.full((2, 2), 30.0))
    before = copy.deepcopy(vars(env._acc))
    with pytest.raises(error):
        env.reset(options=options)
    np.testing.assert_equal(vars(env._acc), before)


def _sync(n: int) -> gym.vector.SyncVectorEnv:
    return gym.vector.SyncVectorEnv([lambda: gym.make("BLFPendulum-v0", reference="smooth_random")] * n)


def test_np_random_seed_is_the_tuple_of_the_envs_seeds_as_sync_vector_envs_is():
    native, sync = TrackingVectorEnv(3, reference="smooth_random"), _sync(3)
    for env in (native, sync):
        env.reset(seed=42)
    assert native.np_random_seed == sync.np_random_seed == (42, 43, 44)
    for env in (native, sync):
        env.reset()  # unseeded: the seeds stay
        env.reset(seed=7, options={"reset_mask": np.array([False, True, False])})  # seeds env 1 only
    assert native.np_random_seed == sync.np_random_seed == (42, 8, 44)


def test_a_never_seeded_envs_seed_is_a_real_seed_that_reproduces_its_episode():
    kwargs = {"reference": "smooth_random", "obs_noise": 1e-3}  # the observations show the draws
    env = TrackingVectorEnv(2, **kwargs)
    first = env.reset(seed=[5, None])[0], env.step(np.zeros((2, 2)))[0]
    seeds = env.np_random_seed
    assert seeds[0] == 5 and isinstance(seeds[1], int) and seeds[1] >= 0
    twin = TrackingVectorEnv(2, **kwargs)
    again = twin.reset(seed=list(seeds))[0], twin.step(np.zeros((2, 2)))[0]
    for a, b in zip(first, again, strict=True):
        np.testing.assert_array_equal(a, b)
    other = TrackingVectorEnv(2, **kwargs)
    other.reset(seed=[5, seeds[1] + 1])
    assert not np.array_equal(first[1][1], other.step(np.zeros((2, 2)))[0][1])  # the seed matters


# --- fuzz: any kwargs are refused by name, or give a finite task -----------------------------------


def _is_real(v) -> bool:
    return isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, (bool, np.bool_))


def _is_int(v) -> bool:
    return isinstance(v, (int, np.integer)) and not isinstance(v, (bool, np.bool_))


def _noise_ok(v) -> bool:
    if isinstance(v, (tuple, list)):
        return len(v) == 2 and all(_is_real(x) and 0 <= x <= 100 for x in v)
    return _is_real(v) and 0 <= v <= 100


_VALID = {  # the documented rules (TrackingEnv's ## Arguments), written out once more as an oracle
    "dt": lambda v: v is None or (_is_real(v) and 1e-6 <= v <= 0.1),
    "substeps": lambda v: v is None or (_is_int(v) and 1 <= v <= 10_000),
    "episode_seconds": lambda v: _is_real(v) and 0 < v <= 1e5,
    "param_spread": lambda v: _is_real(v) and 0 <= v < 1,
    "obs_noise": _noise_ok,
    "encoder_resolution": lambda v: _is_real(v) and (v == 0 or 1e-12 <= v <= 2 * math.pi),
    "action_delay": lambda v: _is_int(v) and 0 <= v <= 1000,
    "terminate_on_violation": lambda v: isinstance(v, (bool, np.bool_)),
    "reward_type": lambda v: isinstance(v, str) and v in ("funnel", "shaped"),
    "reference": lambda v: isinstance(v, str) and v in ("paper", "multisine", "smooth_random"),
    "max_episode_steps": lambda v: v is None or (_is_int(v) and v >= 1),
}
_JUNK = st.one_of(
    st.booleans(),
    st.none(),
    st.text(max_size=3),
    st.just([1.0]),
    st.just(1j),
    st.floats(allow_nan=True, allow_infinity=True),
    st.integers(-(10**12), 10**12),
)
_KWARG_VALUES = {
    "dt": st.one_of(st.floats(1e-6, 0.1), st.sampled_from([1e-6, 0.1, 1e-3, np.float32(2e-3)]), _JUNK),
    "substeps": st.one_of(st.integers(1, 8), st.sampled_from([10_000, 10_001, 0, np.int64(3), 2.0]), _JUNK),
    "episode_seconds": st.one_of(st.floats(1e-3, 20.0), st.sampled_from([1e5, 1e5 + 1, 10**400, 0.0]), _JUNK),
    "param_spread": st.one_of(st.floats(0.0, 1.0, exclude_max=True), st.just(1.0), _JUNK),
    "obs_noise": st.one_of(
        st.floats(0.0, 100.0),
        st.tuples(st.floats(0, 1e3), st.floats(0, 1e3)),
        st.lists(st.floats(0, 1), max_size=3),
        _JUNK,
    ),
    "encoder_resolution": st.one_of(
        st.sampled_from([0.0, 1e-12, 2 * math.pi, 2 * math.pi / 2**14, 5e-324]), st.floats(0.0, 7.0), _JUNK
    ),
    "action_delay": st.one_of(st.integers(0, 4), st.sampled_from([1000, 1001, -1, 10**9, 1e300]), _JUNK),
    "terminate_on_violation": st.one_of(st.booleans(), st.just(np.bool_(True)), _JUNK),
    "reward_type": st.one_of(st.sampled_from(["funnel", "shaped", "sparse"]), _JUNK),
    "reference": st.one_of(st.sampled_from(["paper", "multisine", "smooth_random", "ramp"]), _JUNK),
}


def _invalid(kwargs: dict, plant: str) -> set[str]:
    """The kwargs the oracle refuses (the step cap names episode_seconds)."""
    bad = {name for name, value in kwargs.items() if not _VALID[name](value)}
    dt = kwargs.get("dt") or nsmooth_envs.plants.get_plant(plant).dt
    seconds = kwargs.get("episode_seconds", 10.0)
    if not bad & {"dt", "episode_seconds"} and round(seconds / dt) > MAX_EPISODE_STEPS:
        bad.add("episode_seconds")
    return bad


@settings(max_examples=100, deadline=None)
@given(
    kwargs=st.fixed_dictionaries({}, optional=_KWARG_VALUES),
    vector_only=st.fixed_dictionaries(
        {}, optional={"max_episode_steps": st.one_of(st.integers(1, 5), _JUNK)}
    ),
    plant=st.sampled_from(list(nsmooth_envs.ENV_IDS.values())),
    how=st.sampled_from(["single", "vector", "make"]),
    actions=st.lists(hnp.arrays(np.float64, 2, elements=st.floats(-1e4, 1e4)), min_size=1, max_size=3),
)
def test_any_env_kwargs_are_refused_naming_a_bad_one_or_give_finite_episodes(
    kwargs, vector_only, plant, how, actions
):
    if how == "vector":
        kwargs = {**kwargs, **vector_only}
    bad = _invalid(kwargs, plant)
    env_id = {"pendulum": "BLFPendulum-v0", "scorbot": "BLFScorbot-v0"}[plant]
    make = {
        "single": lambda: TrackingEnv(plant, **kwargs),
        "make": lambda: gym.make(env_id, **kwargs),
        "vector": lambda: TrackingVectorEnv(2, plant, **kwargs),
    }[how]
    try:
        env = make()
    except (TypeError, ValueError) as exc:
        event("refused")
        message = str(exc).split(" was raised from the environment creator")[0]  # gym.make's suffix
        named = {name for name in kwargs if re.search(rf"\b{name}\b", message)}
        assert named & bad, f"refused {kwargs} with {message!r}, which names none of the bad ones {bad}"
        return
    assert not bad, f"accepted {kwargs}, though {bad} break the documented rules"
    event("accepted")
    obs, info = env.reset(seed=0)
    assert _finite(obs) and _finite_info(info)
    for action in actions:
        if how == "vector":
            action = np.stack([action, -action])
        obs, reward, terminated, truncated, info = env.step(action)
        assert _finite(obs, reward) and _finite_info(info), (kwargs, obs, reward, info)
        if np.any(terminated) or np.any(truncated):
            break
