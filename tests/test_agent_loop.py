"""Trained agents compiled: the actor kernel against torch's forward pass, its refusals, loading
without torch, and the closed loop (one agent, a group of seeds) bitwise the loop through
``predict``, on every shipped group of both plants."""

import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest

import nsmooth_envs  # noqa: F401
from nsmooth.agents.compare import stacked
from nsmooth.agents.rl.actor import Actor, ActorError
from nsmooth.agents.rl.agent_file import STATS_FILE, ObsStats, read_agent
from nsmooth.agents.rl.config import AGENTS_ROOT
from nsmooth.agents.rl.trained import TrainedAgent, load_agent

GROUPS = sorted(p.relative_to(AGENTS_ROOT) for p in AGENTS_ROOT.glob("*/*") if p.is_dir())
ENV = {"pendulum": "BLFPendulum-v0", "scorbot": "BLFScorbot-v0"}
SHORT = {"episode_seconds": 0.4, "param_spread": 0.2, "obs_noise": 1e-4, "action_delay": 1}


def _same(a, b):
    assert a.metrics.keys() == b.metrics.keys() and a.traces.keys() == b.traces.keys()
    for key in a.metrics:
        assert np.array_equal(a.metrics[key], b.metrics[key], equal_nan=key != "termination_reason"), key
    for key in a.traces:
        assert np.array_equal(a.traces[key], b.traces[key], equal_nan=True), key
    assert a.errors == b.errors


def _arrays(folder):
    config, meta = read_agent(folder)
    spec = meta["policy"]
    with np.load(folder / "actor.npz", allow_pickle=False) as npz:
        arrays = {k: np.array(npz[k]) for k in npz.files}
    stats = ObsStats.read(folder / STATS_FILE, size=spec["obs_dim"]) if config.normalize_obs else None
    return config, spec, arrays, stats


@pytest.mark.parametrize("group", GROUPS[::3], ids=str)
def test_the_compiled_actor_is_torchs_forward_pass_to_float32_rounding(group):
    """The kernel computes in float64 on the float32 weights; torch in float32: the actions agree
    to a few float32 ulps of their inputs (TD3's tanh on a large pre-activation the most)."""
    pytest.importorskip("torch")
    from nsmooth.agents.rl.agent_file import load_policy
    from nsmooth.agents.rl.trained import _EvalForward

    folder = sorted((AGENTS_ROOT / group).iterdir())[0]
    config, spec, arrays, stats = _arrays(folder)
    config, meta = read_agent(folder)
    forward = _EvalForward(load_policy(folder, meta)).predict
    env = gym.make(ENV[group.parts[0]])
    obs = env.reset(seed=0)[0] + np.random.default_rng(0).normal(
        0.0, 0.05, (64, len(env.unwrapped.obs_names))
    )
    seen = obs if stats is None else stats.normalise(obs)
    torch_action = np.clip(forward(seen.astype(np.float32))[0], -1, 1)
    ours = Actor.from_arrays(spec, arrays, stats).act(obs)
    assert np.abs(ours - torch_action).max() < 5e-6
    assert not np.array_equal(ours[0], ours[1])  # the rows are not one repeated action


def test_an_actor_row_is_the_same_alone_in_a_batch_and_beside_other_seeds():
    folders = sorted((AGENTS_ROOT / "pendulum" / "SAC@100Hz").iterdir())[:3]
    actors = [Actor.from_arrays(*_arrays(f)[1:]) for f in folders]
    obs = gym.make("BLFPendulum-v0").reset(seed=0)[0] + np.random.default_rng(1).normal(0.0, 0.05, (6, 23))
    stack = Actor.stack(actors)
    seed_of = np.array([2, 0, 1, 1, 0, 2])
    together = stack.act(obs, seed_of)
    for row, seed in enumerate(seed_of):
        assert np.array_equal(together[row], actors[seed].act(obs[row : row + 1])[0])  # bitwise


def test_an_actor_file_that_is_not_its_architecture_is_refused():
    config, spec, arrays, stats = _arrays(sorted((AGENTS_ROOT / "pendulum" / "PPO@100Hz").iterdir())[0])
    key = "mlp_extractor.policy_net.0.weight"
    cases = {
        "missing": {k: v for k, v in arrays.items() if k != key},
        "shape": {**arrays, key: arrays[key][:, :-1]},
        "dtype": {**arrays, key: arrays[key].astype(np.float64)},
        "nan": {
            **arrays,
            key: np.where(np.eye(*arrays[key].shape) > 0, np.nan, arrays[key]).astype(np.float32),
        },
        "extra": {**arrays, "value_net.weight": arrays[key]},
    }
    messages = {
        "missing": r"missing \['mlp_extractor.policy_net.0.weight'\]",
        "shape": r"policy_net.0.weight is float32\[64, 22\], the architecture's float32\[64, 23\]",
        "dtype": "policy_net.0.weight is float64",
        "nan": "non-finite",
        "extra": r"unexpected \['value_net.weight'\]",
    }
    for case, bad in cases.items():
        with pytest.raises(ActorError, match=messages[case]):
            Actor.from_arrays(spec, bad, stats)
    with pytest.raises(ActorError, match="not a compiled actor"):
        Actor.from_arrays({**spec, "kwargs": {"use_sde": True}}, arrays, stats)
    with pytest.raises(ValueError, match="observations must be"):
        Actor.from_arrays(spec, arrays, stats).act(np.zeros((2, 5)))


def test_a_shipped_agent_loads_and_acts_without_torch():
    """What the Quickstart's venv (the ``plot`` extra) has: no torch, SB3 or pyyaml."""
    code = (
        "import sys, importlib.abc\n"
        "class NoTorch(importlib.abc.MetaPathFinder):\n"
        "    def find_spec(self, name, path=None, target=None):\n"
        "        if name.split('.')[0] in ('torch', 'stable_baselines3', 'yaml'):\n"
        "            raise ImportError(name + ' is not installed here')\n"
        "sys.meta_path.insert(0, NoTorch())\n"
        "import gymnasium as gym, nsmooth_envs\n"
        "from nsmooth.agents.rl.trained import load_agent\n"
        "from nsmooth_envs.evaluation import rollout\n"
        f"a = load_agent({str(sorted((AGENTS_ROOT / 'pendulum' / 'SAC+LQR@100Hz').iterdir())[0])!r})\n"
        "m = rollout(a, gym.make('BLFPendulum-v0', episode_seconds=0.2)).metrics\n"
        "print(int(m['steps'][0]), bool(m['failed'][0]), 'torch' in sys.modules)\n"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    assert done.stdout.split() == ["200", "False", "False"]


def _without_loops(monkeypatch):
    monkeypatch.setattr(TrainedAgent, "closed_loop", lambda self, n: None)
    monkeypatch.setattr(stacked.SeedGroup, "closed_loop", lambda self, n: None)


@pytest.mark.parametrize("group", GROUPS, ids=str)
def test_an_agents_compiled_loop_is_its_predict_loop_bitwise(group, monkeypatch):
    """One agent on a vector env of spread plants with measurement noise, guarded where it is a
    residual: the compiled closed loop and the loop through ``predict`` give the same rollout."""
    from nsmooth_envs.evaluation import rollout

    folder = sorted((AGENTS_ROOT / group).iterdir())[0]
    env_id = ENV[group.parts[0]]
    guard = "+" in group.name

    def run():
        env = gym.make_vec(env_id, 3, **SHORT)
        agent = load_agent(folder, env, guard=guard)
        used = agent.closed_loop(3) is not None
        agent.reset()
        return rollout(agent, env, seed=5, record=True), used

    fused, used = run()
    assert used  # every shipped agent has a compiled loop
    with monkeypatch.context() as m:
        _without_loops(m)
        alone, _ = run()
    _same(fused, alone)


@pytest.mark.parametrize(
    "group", ["pendulum/PPO+LQR+shield@1000Hz", "pendulum/SAC+BLF-CESN-WO+shield@100Hz", "scorbot/SAC@100Hz"]
)
def test_a_groups_compiled_loop_is_its_predict_loop_and_a_broken_seed_fails_alone(group, monkeypatch):
    folders = sorted((AGENTS_ROOT / group).iterdir())
    env_id = ENV[group.split("/")[0]]

    def make(folder, nan=False):
        def build(env):
            agent = load_agent(folder, env)
            if nan:
                agent.actor.weights[0][0, 0, 0] = np.nan
            return agent

        return build

    factories = [make(f, nan=(k == 1)) for k, f in enumerate(folders)]
    built = []
    real = stacked.SeedGroup.closed_loop
    monkeypatch.setattr(
        stacked.SeedGroup, "closed_loop", lambda self, n: built.append(real(self, n)) or built[-1]
    )
    fused = stacked.rollout_stacked(env_id, factories, episodes=2, seed=1, env_kwargs=SHORT, record=True)
    assert built and built[0] is not None  # the group ran its compiled loop
    with monkeypatch.context() as m:
        _without_loops(m)
        alone = stacked.rollout_stacked(env_id, factories, episodes=2, seed=1, env_kwargs=SHORT, record=True)
    for (_, a), (_, b) in zip(fused, alone, strict=True):
        _same(a, b)
    assert fused[1][1].metrics["failed"].all() and "non-finite torque" in next(
        iter(fused[1][1].errors.values())
    )
    assert not fused[0][1].metrics["failed"].any()


def test_a_reused_group_fails_a_seed_that_failed_before_as_predict_does(monkeypatch):
    """A SeedGroup run twice: the seed that failed in the first rollout fails again in the second
    (its rows flagged at the first step), the other seed's rollout unchanged, as through predict."""
    from nsmooth_envs.evaluation import rollout

    folders = sorted((AGENTS_ROOT / "pendulum" / "PPO@100Hz").iterdir())[:2]

    def runs():
        env = gym.make_vec("BLFPendulum-v0", 4, **SHORT)
        agents = [load_agent(f, env) for f in folders]
        agents[1].actor.weights[0][0, 0, 0] = np.nan
        group = stacked.SeedGroup(agents, 2)
        return [rollout(group, env, seed=2, record=True) for _ in range(2)]

    fused = runs()
    with monkeypatch.context() as m:
        _without_loops(m)
        alone = runs()
    for a, b in zip(fused, alone, strict=True):
        _same(a, b)
    assert fused[1].metrics["failed"].tolist() == [False, False, True, True]


def test_a_residual_agents_loop_checks_its_bases_observation_range():
    """The DSC refuses a funnel side narrower than its minimum, which the agent's own range allows:
    the compiled loop checks both, as the base's predict does."""
    folder = sorted((AGENTS_ROOT / "pendulum" / "PPO+BLF-CESN-WO@1000Hz").iterdir())[0]
    env = gym.make_vec("BLFPendulum-v0", 2, **SHORT)
    agent = load_agent(folder, env)
    fused = agent.closed_loop(2)
    for col in (agent.plant.obs_names.index(f"{f}_{j}") for f in ("upper", "lower") for j in range(2)):
        assert fused.low[col] == max(agent._obs_low[col], agent.residual._obs_low[col])
        assert fused.high[col] == min(agent._obs_high[col], agent.residual._obs_high[col])
    upper = agent.plant.obs_names.index("upper_0")
    assert fused.low[upper] > agent._obs_low[upper]  # the DSC's is the narrower
