"""Controllers at a lower rate than the env's (controllers.rate.HeldPolicy)."""

import gymnasium as gym
import numpy as np
import pytest

import nsmooth_envs  # noqa: F401  (registers the ids)
from nsmooth import controllers
from nsmooth.controllers.base import NominalPlant
from nsmooth.controllers.rate import HeldPolicy, slower_plant


def _run(policy, env, steps):
    obs, _ = env.reset(seed=0)
    observations, actions = [], []
    for _ in range(steps):
        action, _ = policy.predict(obs)
        observations.append(obs)
        actions.append(np.array(action))
        obs, *_ = env.step(action)
    return np.array(observations), np.array(actions)


@pytest.mark.parametrize("name", ["BLF-CESN-WO", "PID"])
def test_held_policy_acts_every_kth_step_as_the_controller_at_its_own_rate(name):
    env = gym.make("BLFPendulum-v0")
    held = HeldPolicy(lambda p: controllers.make(name, p), env, 10)
    observations, actions = _run(held, env, 60)
    for start in range(0, 60, 10):  # held for 10 steps
        assert np.all(actions[start : start + 10] == actions[start])
    # the same controller made for a 10 ms plant, fed the observation of every 10th step
    ten_ms = controllers.make(name, slower_plant(NominalPlant.from_env(env), 10))
    assert ten_ms.plant.dt == pytest.approx(0.01)
    for start in range(0, 60, 10):
        u, _ = ten_ms.predict(observations[start])
        assert np.array_equal(u, actions[start])
    assert held.rate_hz == pytest.approx(100.0) and held.name == f"{name}@100Hz"


def test_held_policy_at_k1_is_the_controller():
    env = gym.make("BLFScorbot-v0")
    _, a = _run(HeldPolicy(lambda p: controllers.make("BLF-CESN-WF", p), env, 1), env, 200)
    _, b = _run(controllers.make("BLF-CESN-WF", env), env, 200)
    assert np.array_equal(a, b)


def test_held_policy_refuses_a_batch_out_of_step():
    venv = gym.make_vec("BLFPendulum-v0", 2, vectorization_mode="vector_entry_point")
    held = HeldPolicy(lambda p: controllers.make("PID", p), venv, 10)
    obs, _ = venv.reset(seed=0)
    for _ in range(3):
        action, _ = held.predict(obs)
        obs, *_ = venv.step(action)
    with pytest.raises(ValueError, match="not in step"):
        held.predict(obs, episode_start=np.array([True, False]))


def test_slower_plant_keeps_the_delay_in_seconds_rounded_up():
    env = gym.make("BLFPendulum-v0", action_delay=3)
    plant = NominalPlant.from_env(env)
    assert slower_plant(plant, 10).action_delay == 1 and slower_plant(plant, 2).action_delay == 2
    assert slower_plant(plant, 1) == plant
    with pytest.raises(ValueError, match="whole number"):
        slower_plant(plant, 0)
