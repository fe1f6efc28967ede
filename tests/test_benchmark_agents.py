"""The RL agents' rows of the benchmark (nsmooth.agents.benchmark.agent_rows): seeds pooled, unfinished runs
skipped and named, a held action held as in training, a broken seed failed, the held-out seeds,
and --resume (a row kept, a changed group rerun, an interrupted run completed).

The agents are tiny untrained SB3 policy modules written as the recipe writes its runs (no
training: a few ms each); the episodes are 0.4 s."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from nsmooth.agents.benchmark import agent_rows as benchmark_agents  # noqa: E402
from nsmooth.agents.benchmark.agent_rows import find_agent_groups, seed_rollout  # noqa: E402
from nsmooth.agents.benchmark.plant import benchmark_plant  # noqa: E402
from nsmooth.agents.benchmark.run import summarise  # noqa: E402
from nsmooth.agents.cli import main  # noqa: E402
from nsmooth.agents.rl.config import TrainConfig  # noqa: E402
from nsmooth.controllers.base import NominalPlant  # noqa: E402
from nsmooth_envs.evaluation import rollout  # noqa: E402
from nsmooth_envs.scenarios import Scenario  # noqa: E402

ENV_ID = "BLFPendulum-v0"
SHORT = {"episode_seconds": 0.4}


def _suite() -> list[Scenario]:
    return [
        Scenario("nominal", "paper scenario, short", 2, seed_base=50_000, env_kwargs=SHORT, transient=0.2),
        Scenario(
            "spread", "±20 %", 2, seed_base=51_000, transient=0.2, env_kwargs={**SHORT, "param_spread": 0.2}
        ),
    ]


def _agent(
    root: Path,
    group: str,
    seed: int,
    *,
    algo: str = "PPO",
    repeat: int = 1,
    budget: int = 100,
    steps_done: int | None = None,
    gain: float = 0.05,
    residual: str | None = None,
) -> Path:
    """A recipe run's folder ``root/pendulum/<group>/s<seed>``: a random policy (seeded) whose
    actions are scaled down by ``gain`` (small torques: the episodes live and vary)."""
    import torch

    from nsmooth.agents.rl.agent_file import POLICY_CLASSES, build_policy, write_agent

    folder = root / "pendulum" / group / f"s{seed}"
    folder.mkdir(parents=True)
    obs_dim = len(NominalPlant.from_env(gym.make(ENV_ID)).obs_names)
    spec = {
        "algo": algo,
        "class": POLICY_CLASSES[algo][1],
        "net_arch": [8],
        "activation": "Tanh",
        "obs_dim": obs_dim,
        "obs_dtype": "float32",
        "action_dim": 2,
        "action_dtype": "float32",
        "action_low": [-1.0, -1.0],
        "action_high": [1.0, 1.0],
        "kwargs": {},
    }
    torch.manual_seed(1000 + seed)
    policy = build_policy(spec)
    with torch.no_grad():
        for p in policy.parameters():
            p.mul_(gain if p.shape[0] == 2 else 1.0)  # the action layer's weights and biases
    config = TrainConfig(
        algo=algo,
        env_id=ENV_ID,
        timesteps=budget,
        seed=seed,
        out=str(folder),
        action_repeat=repeat,
        normalize_obs=False,
        eval_every=0,
        checkpoint_every=0,
        tensorboard=False,
        residual=residual,
    )
    write_agent(folder, policy, config, None, {"steps_done": budget if steps_done is None else steps_done})
    return folder


def test_a_group_row_pools_its_seeds_and_lists_each(tmp_path):
    for seed in (0, 1):
        _agent(tmp_path / "rl", "PPO@1000Hz", seed)
    found = find_agent_groups(tmp_path / "rl", "pendulum")
    assert [g.label for g in found.groups] == ["PPO@1000Hz (RL, 2 seeds)"] and not found.skipped
    out = tmp_path / "bench"
    result, _ = benchmark_plant("pendulum", out, _suite(), ["PD"], suite="tiny", agents=found)
    label = "PPO@1000Hz (RL, 2 seeds)"
    assert result.contenders == ["PD", label]  # the controllers first, then the agents
    for name in ("nominal", "spread"):
        cell = result.cells[label][name]
        assert cell["episodes"] == 2 * 2  # seeds × episodes
        assert [s["seed"] for s in cell["seeds"]] == [0, 1] and all(s["episodes"] == 2 for s in cell["seeds"])
        assert cell["violating"] == sum(s["violating"] for s in cell["seeds"])
        assert cell["failed"] == sum(s["failed"] for s in cell["seeds"])
    # the pooled cell is the cell of the seeds' episodes together
    own = [seed_rollout(ENV_ID, s, _suite()[1]) for s in found.groups[0].seeds]
    pooled = summarise(benchmark_agents.pool(own))
    assert pooled["rms_ss"] == result.cells[label]["spread"]["rms_ss"]
    assert pooled["max_xi"] == result.cells[label]["spread"]["max_xi"]
    data = json.loads((out / "leaderboard.json").read_text())
    assert data["contenders"] == ["PD", label] and data["agents"][label]["group"] == "PPO@1000Hz"
    assert len(data["cells"][label]["nominal"]["seeds"]) == 2
    assert [r[0] for r in csv.reader((out / "leaderboard.csv").open())][1:] == ["PD", label]
    md = (out / "leaderboard.md").read_text()
    assert f"| {label} |" in md and "## RL agents" in md and "| s1 |" in md and "no best seed" in md


def test_unfinished_runs_are_skipped_and_named(tmp_path):
    root = tmp_path / "rl"
    _agent(root, "SAC@100Hz", 0, algo="SAC", repeat=10)
    _agent(root, "SAC@100Hz", 1, algo="SAC", repeat=10, steps_done=40)  # stopped by a part's end
    (root / "pendulum" / "SAC@100Hz" / "s2" / "checkpoints" / "step_60").mkdir(parents=True)  # no agent.json
    (root / "pendulum" / "TD3@100Hz" / "s0").mkdir(parents=True)  # a group with nothing finished
    found = find_agent_groups(root, "pendulum")
    assert [g.label for g in found.groups] == ["SAC@100Hz (RL, 1 seed)"]
    skipped = {(s["group"], s["seed"]): s["why"] for s in found.skipped}
    assert set(skipped) == {("SAC@100Hz", 1), ("SAC@100Hz", 2), ("TD3@100Hz", 0)}
    assert "40 of 100 agent steps" in skipped[("SAC@100Hz", 1)]
    assert "no agent.json" in skipped[("SAC@100Hz", 2)] and "60 agent steps" in skipped[("SAC@100Hz", 2)]
    out = tmp_path / "bench"
    result, _ = benchmark_plant("pendulum", out, _suite()[:1], [], suite="tiny", agents=found)
    assert result.contenders == ["SAC@100Hz (RL, 1 seed)"]
    assert result.cells["SAC@100Hz (RL, 1 seed)"]["nominal"]["episodes"] == 2
    md = (out / "leaderboard.md").read_text()
    assert "Skipped, unfinished" in md
    assert "SAC@100Hz s1" in md and "SAC@100Hz s2" in md and "TD3@100Hz s0" in md
    assert len(json.loads((out / "leaderboard.json").read_text())["skipped"]) == 3


def test_an_agent_at_100hz_holds_its_action_ten_periods(tmp_path, monkeypatch):
    folder = _agent(tmp_path / "rl", "PPO@100Hz", 0, repeat=10, gain=0.3)
    group = find_agent_groups(tmp_path / "rl", "pendulum").groups[0]
    scenario = _suite()[1]
    ran = []  # the benchmark's own rollout, its torques recorded
    monkeypatch.setattr(
        benchmark_agents, "rollout", lambda *a, **k: ran.append(rollout(*a, **k, record=True)) or ran[-1]
    )
    cell = benchmark_agents.group_cell(ENV_ID, group, scenario)

    from nsmooth.agents.rl.trained import load_agent

    module = load_agent(folder).model  # the SB3 policy module, with SB3's own predict

    def manual(k: int):
        venv = gym.make_vec(
            ENV_ID, scenario.episodes, vectorization_mode="vector_entry_point", **scenario.env_kwargs
        )
        u_max = NominalPlant.from_env(venv).torque_limit
        held, step = None, [0]

        def policy(obs):
            nonlocal held
            if step[0] % k == 0:
                action, _ = module.predict(np.asarray(obs, np.float32), deterministic=True)
                held = np.clip(np.asarray(action, np.float64), -1, 1) * u_max
            step[0] += 1
            return held

        return rollout(
            policy,
            venv,
            seed=list(scenario.episode_seeds),
            options=scenario.options("pendulum"),
            transient=scenario.transient,
            record=True,
        )

    held, every_step = manual(10), manual(1)
    steps = held.metrics["steps"]
    np.testing.assert_array_equal(ran[0].metrics["steps"], steps)
    for b, n in enumerate(steps):
        u = ran[0].traces["u"][:n, b]
        # the benchmark's agent runs its compiled actor (float64 on the float32 weights), the
        # manual loop SB3's float32 forward: the same actions to rounding, which the closed loop
        # carries on (up to 2e-5 relative here)
        np.testing.assert_allclose(u, held.traces["u"][:n, b], rtol=1e-4, atol=1e-6)
        blocks = u[: n // 10 * 10].reshape(-1, 10, 2)  # one action per 10 periods, from step 0
        assert n >= 100 and np.all(blocks == blocks[:, :1]) and np.all(blocks[1:, 0] != blocks[:-1, 0])
        assert not np.allclose(u, every_step.traces["u"][:n, b], rtol=1e-3)  # holding it matters
    mine = summarise(held)
    assert (cell["violating"], cell["failed"]) == (mine["violating"], mine["failed"])
    for key in ("rms_ss", "max_xi", "peak_u"):
        assert cell[key] == pytest.approx(mine[key], rel=1e-6), key


def test_a_residual_agent_runs_its_base_controller_every_period(tmp_path):
    # a residual of zero at 100 Hz: the base controller's torque at 1 kHz, as its own row has it
    _agent(tmp_path / "rl", "PPO+BLF-CESN-WO@100Hz", 0, repeat=10, gain=0.0, residual="BLF-CESN-WO")
    found = find_agent_groups(tmp_path / "rl", "pendulum")
    result, _ = benchmark_plant(
        "pendulum", tmp_path / "bench", _suite()[1:], ["BLF-CESN-WO"], suite="tiny", agents=found
    )
    agent = result.cells["PPO+BLF-CESN-WO@100Hz (RL, 1 seed)"]["spread"]
    controller = result.cells["BLF-CESN-WO"]["spread"]
    for key in ("episodes", "violating", "failed", "rms_ss", "max_xi", "peak_u"):
        assert agent[key] == controller[key], key


def test_a_residual_agents_faulted_base_fails_its_episode_alone(tmp_path):
    from nsmooth.agents.rl.trained import load_agent

    folder = _agent(tmp_path / "rl", "PPO+BLF-CESN-WO@100Hz", 0, repeat=10, gain=0.0, residual="BLF-CESN-WO")
    scenario = _suite()[0]
    venv = gym.make_vec(
        ENV_ID, scenario.episodes, vectorization_mode="vector_entry_point", **scenario.env_kwargs
    )
    agent = load_agent(folder, venv)
    assert agent.residual.config.safe_mode  # as the benchmark builds the controllers
    base, calls = agent.residual, [0]

    class Faulting:  # the base controller, its state faulting in env 0 at the 50th step
        def predict(self, obs, episode_start=None):
            u, state = base.predict(obs, episode_start=episode_start)
            calls[0] += 1
            state.fault[0] = 1 if calls[0] >= 50 else 0
            return u, state

    agent.residual = Faulting()
    result = rollout(
        agent,
        venv,
        seed=list(scenario.episode_seeds),
        options=scenario.options("pendulum"),
        transient=scenario.transient,
    )
    assert result.metrics["failed"].tolist() == [True, False] and "fault" in result.errors[0]


def test_a_broken_seed_counts_as_failed_episodes(tmp_path):
    root = tmp_path / "rl"
    for seed in (0, 1, 2):
        _agent(root, "PPO@1000Hz", seed)
    pth = root / "pendulum" / "PPO@1000Hz" / "s1" / "policy.pth"
    data = bytearray(pth.read_bytes())
    data[len(data) // 2] ^= 1
    pth.write_bytes(bytes(data))
    (root / "pendulum" / "PPO@1000Hz" / "s2" / "agent.json").write_text("{not json")
    found = find_agent_groups(root, "pendulum")
    assert found.groups[0].label == "PPO@1000Hz (RL, 3 seeds)" and not found.skipped  # none dropped
    out = tmp_path / "bench"
    result, _ = benchmark_plant("pendulum", out, _suite()[:1], [], suite="tiny", agents=found)
    cell = result.cells["PPO@1000Hz (RL, 3 seeds)"]["nominal"]
    assert cell["episodes"] == 6
    seeds = {s["seed"]: s for s in cell["seeds"]}
    assert seeds[1]["failed"] == seeds[1]["episodes"] == 2 and seeds[2]["failed"] == 2
    assert cell["failed"] == seeds[0]["failed"] + 4 and cell["violating"] >= 4
    assert "s1: AgentFileError" in cell["error"] and "policy.pth" in cell["error"]
    assert "s2: " in cell["error"] and "not a readable agent.json" in cell["error"]
    assert cell["rms_ss"] == math.inf or seeds[0]["failed"] < 2  # failed episodes never read as good
    md = (out / "leaderboard.md").read_text()
    assert "Seeds counted as failed" in md and "PPO@1000Hz (RL, 3 seeds) s2" in md


def test_agents_are_scored_on_held_out_seeds_only(tmp_path):
    root = tmp_path / "rl"
    _agent(root, "PPO@1000Hz", 0)
    leaky = Scenario("leaky", "a training seed", 1, seed_base=999, env_kwargs=SHORT, transient=0.2)
    with pytest.raises(ValueError, match="seed 999, below 1000"):
        benchmark_plant(
            "pendulum", tmp_path / "bench", [leaky], [], agents=find_agent_groups(root, "pendulum")
        )
    assert not (tmp_path / "bench" / "leaderboard.json").exists()
    _agent(root, "PPO@1000Hz", 996)  # 8 training envs: seeds 996-1003 reach the benchmark's
    seeds = {s.seed: s for s in find_agent_groups(root, "pendulum").groups[0].seeds}
    assert seeds[0].problem is None and "not all below 1000" in seeds[996].problem


def test_resume_keeps_rows_reruns_changed_groups_and_completes_an_interrupted_run(tmp_path, monkeypatch):
    root, out = tmp_path / "rl", tmp_path / "bench"
    for seed in (0, 1):
        _agent(root, "PPO@1000Hz", seed)
        _agent(root, "PPO@100Hz", seed, repeat=10)
    benchmark_plant("pendulum", out, _suite(), ["PD"], suite="tiny")  # the controllers' leaderboard
    pd = json.loads((out / "leaderboard.json").read_text())["cells"]["PD"]

    real = benchmark_agents.run_agent_group
    calls = []

    def interrupted(env_id, group, scenarios, progress=None):
        calls.append(group.group)
        if group.group == "PPO@100Hz":
            raise KeyboardInterrupt  # killed while running the second group
        return real(env_id, group, scenarios, progress)

    monkeypatch.setattr(benchmark_agents, "run_agent_group", interrupted)
    with pytest.raises(KeyboardInterrupt):
        benchmark_plant(
            "pendulum",
            out,
            _suite(),
            [],
            suite="tiny",
            resume=True,
            agents=find_agent_groups(root, "pendulum"),
        )
    data = json.loads((out / "leaderboard.json").read_text())
    assert data["contenders"] == ["PD", "PPO@1000Hz (RL, 2 seeds)"] and data["cells"]["PD"] == pd
    assert data["pending"] == ["PPO@100Hz (RL, 2 seeds)"]
    assert "Not run yet" in (out / "leaderboard.md").read_text()

    calls.clear()
    monkeypatch.setattr(
        benchmark_agents, "run_agent_group", lambda *a, **k: calls.append(a[1].group) or real(*a)
    )
    result, _ = benchmark_plant(
        "pendulum",
        out,
        _suite(),
        ["PD"],
        suite="tiny",
        resume=True,
        agents=find_agent_groups(root, "pendulum"),
    )
    assert calls == ["PPO@100Hz"]  # PD and the first group were kept
    assert result.contenders == ["PD", "PPO@1000Hz (RL, 2 seeds)", "PPO@100Hz (RL, 2 seeds)"]
    assert not result.pending and result.cells["PD"] == pd

    calls.clear()
    _agent(root, "PPO@1000Hz", 2)  # a seed finished since: that group is rerun, its row replaced
    result, _ = benchmark_plant(
        "pendulum", out, _suite(), [], suite="tiny", resume=True, agents=find_agent_groups(root, "pendulum")
    )
    assert calls == ["PPO@1000Hz"]  # ... in the row's place (a fresh run's order), not at the bottom
    assert result.contenders == ["PD", "PPO@1000Hz (RL, 3 seeds)", "PPO@100Hz (RL, 2 seeds)"]
    data = json.loads((out / "leaderboard.json").read_text())
    assert set(data["cells"]) == set(result.contenders) and len(data["commands"]) == 1
    with pytest.raises(ValueError, match="run without --resume"):  # other scenarios: refused
        benchmark_plant("pendulum", out, _suite()[:1], [], suite="tiny", resume=True)


def test_cli_agents_options_are_checked_before_any_work(tmp_path, capsys):
    out = str(tmp_path / "bench")
    assert (
        main(["benchmark", "--suite", "quick", "--plant", "pendulum", "--contenders", "none", "--out", out])
        == 2
    )
    assert "nothing to do" in capsys.readouterr().err
    assert (
        main(
            [
                "benchmark",
                "--suite",
                "quick",
                "--plant",
                "pendulum",
                "--agents",
                str(tmp_path / "nope"),
                "--out",
                out,
            ]
        )
        == 2
    )
    assert "no such folder" in capsys.readouterr().err
    assert not list((tmp_path / "bench").rglob("leaderboard.*"))


@pytest.mark.parametrize("algo", ["PPO", "SAC", "TD3"])
def test_a_loaded_agents_forward_pass_is_sb3_predict_bitwise(tmp_path, algo):
    from nsmooth.agents.rl.trained import load_agent

    agent = load_agent(_agent(tmp_path, f"{algo}@100Hz", 0, algo=algo, gain=3.0))
    size = agent.model.observation_space.shape[0]
    obs = np.random.default_rng(0).normal(0, 2, (7, size)).astype(np.float32)
    for rows in (obs, obs[:1]):
        expected, _ = agent.model.predict(rows, deterministic=True)  # SB3's, per call
        fast, _ = agent._forward(rows, deterministic=True)
        assert fast.dtype == expected.dtype and np.array_equal(fast, expected)
    assert not agent.model.training


def test_agents_only_leave_a_plant_without_agents_as_it_was(tmp_path, capsys):
    out, root = tmp_path / "bench", tmp_path / "rl"
    assert (
        main(
            [
                "benchmark",
                "--suite",
                "quick",
                "--plant",
                "scorbot",
                "--contenders",
                "zero",
                "--scenarios",
                "paper",
                "--out",
                str(out),
            ]
        )
        == 0
    )
    before = {p.name: p.read_bytes() for p in (out / "scorbot").iterdir() if p.is_file()}
    _agent(root, "PPO@1000Hz", 0)  # pendulum agents only
    assert (
        main(
            [
                "benchmark",
                "--suite",
                "quick",
                "--plant",
                "all",
                "--contenders",
                "none",
                "--scenarios",
                "paper",
                "--agents",
                str(root),
                "--out",
                str(out),
            ]
        )
        == 0
    )
    assert "scorbot: no contender and no agent group" in capsys.readouterr().err
    assert {p.name: p.read_bytes() for p in (out / "scorbot").iterdir() if p.is_file()} == before
    assert (out / "pendulum" / "leaderboard.json").is_file()
