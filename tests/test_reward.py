"""The reward types: the default funnel reward and the shaped option (env card, ``## Rewards``)."""

import math

import gymnasium as gym
import numpy as np
import pytest

import nsmooth_envs

U_MAX = {"BLFPendulum-v0": 500.0, "BLFScorbot-v0": 500.0}


def _shaped_joint(xi: float, violation: bool) -> float:
    """The env card's shaped reward of one joint, written out here from its formula."""
    if violation:
        return -1.0 - min(xi - 1.0, 4.0) / 4.0
    return max(1.0 + math.log(1.0 - xi * xi) / 3.0, 0.0)


def _walk(env_id: str, reward_type: str, seed: int, steps: int, torque: float):
    env = gym.make(env_id, reward_type=reward_type)
    env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    u_max = env.unwrapped.nominal_params.torque_limit
    out = []
    for _ in range(steps):
        action = rng.uniform(-torque, torque, 2)
        _, r, terminated, _, info = env.step(action)
        out.append((r, info, u_max))
        if terminated:
            break
    return out


@pytest.mark.parametrize("env_id", list(nsmooth_envs.ENV_IDS))
def test_shaped_reward_follows_the_env_card(env_id):
    # random torques take the error from the centre of the funnel to far outside it
    inside = outside = 0
    for r, info, u_max in _walk(env_id, "shaped", seed=3, steps=400, torque=200.0):
        if info.get("termination_reason"):
            break
        cmd = info["commanded_torque"]
        expected = sum(
            _shaped_joint(float(x), bool(v)) for x, v in zip(info["xi"], info["violation"], strict=True)
        )
        expected -= 0.01 * 0.5 * float(np.sum((cmd / u_max) ** 2))
        assert r == pytest.approx(expected, abs=1e-12)
        inside += int(not info["violation"].any())
        outside += int(info["violation"].any())
    assert inside > 0 and outside > 0  # both branches were seen


def test_shaped_reward_tells_how_far_out_while_funnel_reward_does_not():
    by_type = {t: _walk("BLFPendulum-v0", t, seed=0, steps=3000, torque=0.0) for t in ("funnel", "shaped")}
    far = [
        (r, info)
        for r, info, _ in by_type["shaped"]
        if info["violation"].all() and not info.get("termination_reason")
    ]
    flat = [
        r
        for r, info, _ in by_type["funnel"]
        if info["violation"].all() and not info.get("termination_reason")
    ]
    assert len(far) > 10 and len(flat) > 10
    # the funnel reward is the same -2 - effort wherever outside; the shaped one falls with xi
    assert np.ptp(flat) < 1e-9
    xi = np.array([info["xi"].sum() for _, info in far])
    rewards = np.array([r for r, _ in far])
    assert np.ptp(rewards) > 0.1
    assert np.all(np.diff(rewards)[np.diff(xi) > 1e-6] < 0)  # further out: less reward


def test_shaped_inside_always_beats_outside_and_terminal_charge():
    # inside at the floor (xi -> 1) and full torque vs just outside with no torque
    assert _shaped_joint(0.999, False) - 0.01 > _shaped_joint(1.0, True)
    env = gym.make("BLFPendulum-v0", reward_type="shaped")
    env.reset(seed=0)
    n_steps = env.unwrapped._core.n_steps
    k = 0
    while True:
        k += 1
        _, r, terminated, _, info = env.step(np.zeros(2))
        if terminated or k >= 5000:
            break
    assert info["termination_reason"] == "joint_limit"
    charge = -4.01 * (n_steps - k)
    # the step's own reward is within [-4.01, 2]; the rest is the charge for the steps left
    assert charge - 4.01 <= r <= charge + 2.0


def test_unknown_reward_type_is_refused():
    with pytest.raises(ValueError, match="reward_type must be one of 'funnel', 'shaped'"):
        gym.make("BLFPendulum-v0", reward_type="dense")
    with pytest.raises(ValueError, match="reward_type"):
        gym.make_vec("BLFPendulum-v0", 2, vectorization_mode="vector_entry_point", reward_type="")


def test_shaped_vector_env_equals_single_env():
    n, steps = 3, 200
    venv = gym.make_vec(
        "BLFScorbot-v0", n, vectorization_mode="vector_entry_point", reward_type="shaped", param_spread=0.2
    )
    venv.reset(seed=[5, 6, 7])
    envs = [gym.make("BLFScorbot-v0", reward_type="shaped", param_spread=0.2) for _ in range(n)]
    for k, env in enumerate(envs):
        env.reset(seed=5 + k)
    rng = np.random.default_rng(1)
    for _ in range(steps):
        actions = rng.uniform(-100, 100, (n, 2))
        _, rewards, *_ = venv.step(actions)
        singles = [env.step(actions[k])[1] for k, env in enumerate(envs)]
        assert np.array_equal(rewards, np.array(singles))


def _fall(charge_discount: float | None) -> tuple[float, float, int]:
    """The pendulum under zero torque until it falls (joint limit): the terminating step's reward,
    the one before, and the steps left at the fall."""
    kwargs = {} if charge_discount is None else {"charge_discount": charge_discount}
    env = gym.make("BLFPendulum-v0", reward_type="shaped", **kwargs)
    env.reset(seed=0)
    n_steps, rewards = env.unwrapped._core.n_steps, []
    while True:
        _, r, terminated, _, info = env.step(np.zeros(2))
        rewards.append(r)
        if terminated:
            break
    assert info["termination_reason"] == "joint_limit"
    return rewards[-1], rewards[-2], n_steps - len(rewards)


@pytest.mark.parametrize("gamma", [0.0, 0.9995, 0.99])
def test_the_discounted_terminal_charge_is_the_discounted_sum_of_the_worst_steps(gamma):
    """``charge_discount=γ`` charges ``r_worst Σ_{i=1..n} γ^i`` for the ``n`` steps left (the sum
    written out here term by term); the default (γ = 1) charges every step in full; the fall
    itself (the same zero-torque episode) does not change."""
    full, before, left = _fall(None)
    assert left > 100
    discounted, before_discounted, left_discounted = _fall(gamma)
    assert (before_discounted, left_discounted) == (before, left)
    own = full - (-4.01 * left)  # the terminating step's own reward
    expected = own + sum(-4.01 * gamma**i for i in range(1, left + 1))
    assert discounted == pytest.approx(expected, rel=1e-9, abs=1e-9)
    if gamma == 0.0:
        assert discounted == pytest.approx(own)


def test_a_bad_charge_discount_is_refused():
    for bad in (1.5, -0.1, math.nan):
        with pytest.raises(ValueError, match="charge_discount"):
            gym.make("BLFPendulum-v0", charge_discount=bad)
    with pytest.raises(TypeError, match="charge_discount"):
        gym.make_vec("BLFPendulum-v0", 2, vectorization_mode="vector_entry_point", charge_discount="0.99")
