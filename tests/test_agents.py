"""RL baselines: wrappers, a smoke training of each algorithm (save, load, evaluate), resume;
the agent folder loads without unpickling, checkpoints belong to one run, writes are atomic."""

from __future__ import annotations

import base64
import dataclasses
import importlib.util
import json
import os
import pickle
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

import nsmooth_envs  # noqa: E402
from nsmooth import controllers  # noqa: E402
from nsmooth.agents.rl.train import TrainConfig, evaluate_agent, load_agent, make_train_env, train  # noqa: E402
from nsmooth.agents.rl.wrappers import ActionRepeat, CostPenalty, ResidualAction  # noqa: E402
from nsmooth_envs.evaluation import rollout  # noqa: E402
from nsmooth_envs.files import to_jsonable  # noqa: E402

FAST = {
    "PPO": {"n_envs": 2, "n_steps": 64, "batch_size": 64, "n_epochs": 1},
    "SAC": {"learning_starts": 50, "batch_size": 32, "buffer_size": 1000, "train_freq": 1},
    "TD3": {"learning_starts": 50, "batch_size": 32, "buffer_size": 1000, "train_freq": 1},
    "TQC": {"learning_starts": 50, "batch_size": 32, "buffer_size": 1000, "train_freq": 1},
    "CrossQ": {"learning_starts": 50, "batch_size": 32, "buffer_size": 1000, "train_freq": 1},
}
ROOT = Path(__file__).resolve().parents[1]


def test_action_repeat_averages_reward_and_sums_cost():
    base = gym.make("BLFPendulum-v0")
    rep = ActionRepeat(gym.make("BLFPendulum-v0"), 5)
    base.reset(seed=0)
    rep.reset(seed=0)
    action = np.array([300.0, -300.0])
    rewards, costs = [], []
    for _ in range(5):
        _, r, _, _, info = base.step(action)
        rewards.append(r)
        costs.append(info["cost"])
    _, r_rep, _, _, info_rep = rep.step(action)
    assert r_rep == pytest.approx(np.mean(rewards)) and info_rep["cost"] == pytest.approx(sum(costs))
    with pytest.raises(ValueError):
        ActionRepeat(base, 0)


def _looped_repeat(env, action, k):
    """ActionRepeat's fold written out: what the one-kernel repeat must equal bitwise."""
    total, cost, steps = 0.0, 0.0, 0
    for _ in range(k):
        obs, reward, terminated, truncated, info = env.step(action)
        steps += 1
        total += reward
        cost += info["cost"]
        if terminated or truncated:
            break
    left = max(env.unwrapped._core.n_steps - int(env.unwrapped._core.steps[0]), 0)
    periods = min(k, steps + left) if terminated else steps
    return obs, total / periods, terminated, truncated, {**info, "cost": cost}


@pytest.mark.parametrize(
    "kwargs",
    [
        {"episode_seconds": 0.0235},  # truncation inside a repeat
        {"episode_seconds": 0.5, "terminate_on_violation": True},  # termination inside a repeat
        {"episode_seconds": 0.0235, "obs_noise": 0.01, "param_spread": 0.2},  # noise refills
    ],
)
def test_held_action_repeat_equals_the_step_loop_bitwise(kwargs):
    held, looped = ActionRepeat(gym.make("BLFPendulum-v0", **kwargs), 7), gym.make("BLFPendulum-v0", **kwargs)
    rng = np.random.default_rng(1)
    ends = 0
    for episode in range(2):
        held.reset(seed=episode)
        looped.reset(seed=episode)
        for _ in range(400):
            action = rng.uniform(-60.0, 60.0, 2) if "obs_noise" in kwargs else np.zeros(2)
            a, b = held.step(action), _looped_repeat(looped, action, 7)
            assert np.array_equal(a[0], b[0]) and a[1:4] == b[1:4]
            assert a[4].keys() == b[4].keys()
            assert all(np.array_equal(a[4][key], b[4][key]) for key in a[4])
            if a[2] or a[3]:
                ends += 1
                break
    assert ends == 2
    assert held._held_step() is not None  # the comparison ran through the one-kernel path


def test_residual_with_zero_action_is_the_controller_and_the_shield_drops_the_residual():
    env = gym.make("BLFPendulum-v0")
    alone = rollout(controllers.make("BLF-CESN-WO", env), env, max_steps=300, record=True)
    residual = ResidualAction(gym.make("BLFPendulum-v0"), controllers.make("BLF-CESN-WO", env), 50.0)
    residual.reset(seed=0)
    for k in range(300):
        _, _, _, _, info = residual.step(np.zeros(2))
        assert np.array_equal(info["commanded_torque"], alone.traces["u"][k, 0])
    shielded = ResidualAction(
        gym.make("BLFPendulum-v0"), controllers.make("BLF-CESN-WO", env), 50.0, shield_xi=0.5
    )
    shielded.reset(seed=0)  # ξ1(0) ≈ 0.83 > 0.5: the residual is dropped
    _, _, _, _, info = shielded.step(np.array([50.0, 50.0]))
    assert np.array_equal(info["commanded_torque"], alone.traces["u"][0, 0]) and shielded.shielded_steps == 1


def test_cost_penalty_subtracts_lambda_times_cost():
    env = CostPenalty(gym.make("BLFPendulum-v0", terminate_on_violation=False), lam=3.0)
    plain = gym.make("BLFPendulum-v0")
    env.reset(seed=0)
    plain.reset(seed=0)
    for _ in range(400):  # zero torque: the pendulum falls out of the funnel
        _, r, term, _, info = env.step(np.zeros(2))
        _, r0, _, _, _ = plain.step(np.zeros(2))
        assert r == pytest.approx(r0 - 3.0 * info["cost"])
        if term:
            break
    assert info["cost"] > 0


@pytest.mark.parametrize("algo", ["PPO", "SAC", "TD3", "TQC", "CrossQ"])
def test_each_algorithm_trains_saves_loads_and_evaluates(tmp_path, algo):
    config = TrainConfig(
        algo=algo,
        timesteps=200,
        out=str(tmp_path / algo),
        eval_every=100,
        checkpoint_every=100,
        hyperparams=FAST[algo],
        episode_seconds=1.0,
        action_repeat=10,
    )
    trained = train(config)
    assert (tmp_path / algo / "policy.pth").exists() and (tmp_path / algo / "obs_stats.npz").exists()
    curve = (tmp_path / algo / "curve.csv").read_text().splitlines()
    steps = [int(row.split(",")[0]) for row in curve[1:]]
    assert steps[1:] == [100, 200] and 1 <= steps[0] <= config.settings["n_envs"]  # first step, every 100
    agent = load_agent(tmp_path / algo)
    assert agent.control_rate_hz == pytest.approx(100.0)
    env = gym.make("BLFPendulum-v0")
    a = rollout(agent, env, max_steps=200).metrics
    b = rollout(trained, env, max_steps=200).metrics
    assert np.array_equal(a["rms_e"], b["rms_e"])  # the loaded agent acts like the trained one
    final = json.loads((tmp_path / algo / "agent.json").read_text())["final"]
    assert final == pytest.approx(to_jsonable(evaluate_agent(agent, config.env_id)))  # what a rerun measures


def test_training_without_tensorboard_leaves_nothing_in_the_temp_dir(tmp_path, monkeypatch):
    import tempfile

    temp = tmp_path / "tmp"
    temp.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(temp))  # where SB3's own logger would go
    monkeypatch.delenv("SB3_LOGDIR", raising=False)
    config = TrainConfig(
        algo="PPO",
        timesteps=64,
        out=str(tmp_path / "run"),
        eval_every=32,
        checkpoint_every=0,
        hyperparams=FAST["PPO"],
        episode_seconds=1.0,
        tensorboard=False,
    )
    train(config)
    assert [p.name for p in temp.iterdir() if p.name.startswith("SB3-")] == []  # (torch may cache there)
    assert len((tmp_path / "run" / "curve.csv").read_text().splitlines()) >= 3  # records still kept


def test_training_resumes_from_the_last_checkpoint(tmp_path):
    config = TrainConfig(
        algo="SAC",
        timesteps=150,
        out=str(tmp_path / "sac"),
        eval_every=0,
        checkpoint_every=100,
        hyperparams=FAST["SAC"],
        episode_seconds=1.0,
    )
    train(config)
    more = TrainConfig(**{**config.__dict__, "timesteps": 250})
    agent = train(more, resume=True)
    assert agent.model.num_timesteps == 250


def test_residual_agent_keeps_the_controller_in_the_loop(tmp_path):
    config = TrainConfig(
        algo="TD3",
        timesteps=120,
        out=str(tmp_path / "res"),
        eval_every=0,
        checkpoint_every=0,
        hyperparams=FAST["TD3"],
        residual="BLF-CESN-WO",
        residual_scale=0.02,
        shield_xi=0.9,
    )
    agent = train(config)
    env = gym.make("BLFPendulum-v0")
    m = rollout(agent, env).metrics
    assert m["violation_steps"][0] == 0 and not m["failed"][0]  # ±10 N·m around a certified law
    assert isinstance(make_train_env(config).action_space, gym.spaces.Box)


def test_bad_training_config_is_rejected():
    with pytest.raises(ValueError, match="available: PPO"):
        TrainConfig(algo="DQN")
    with pytest.raises(ValueError, match="residual controller"):
        TrainConfig(algo="PPO", residual="BLF-MAGIC")


def test_many_seeds_in_parallel_each_get_a_folder_and_one_summary(tmp_path, capsys):
    pytest.importorskip("joblib")
    from nsmooth.agents.cli import main

    argv = [
        "train",
        "SAC",
        "--env",
        "BLFPendulum-v0",
        "--timesteps",
        "60",
        "--seeds",
        "0-1",
        "--backend",
        "joblib",
        "--jobs",
        "2",
        "--eval-every",
        "0",
        "--out",
        str(tmp_path / "sac"),
    ]
    assert main(argv) == 0
    for seed in (0, 1):
        assert (tmp_path / "sac" / f"s{seed}" / "policy.pth").exists()
    summary = (tmp_path / "sac" / "summary.md").read_text()
    assert summary.count("\n") == 4  # header, rule, two seeds
    assert main(argv) == 2 and "holds a run" in capsys.readouterr().err  # never overwritten silently
    assert (tmp_path / "sac" / "summary.md").read_text() == summary


@pytest.mark.parametrize(
    "overrides",
    [
        {"episode_seconds": 0.1},  # truncation at agent step 10
        {"episode_seconds": 0.6, "reference": "multisine", "param_spread": 0.2},  # falls, randomized
    ],
)
def test_tracking_vec_env_is_bitwise_the_wrapper_stack_under_dummy_vec_env(overrides):
    from stable_baselines3.common.env_util import make_vec_env

    from nsmooth.agents.rl.train import make_vec_train_env
    from nsmooth.agents.rl.vec_env import TrackingVecEnv

    config = TrainConfig(algo="PPO", seed=3, action_repeat=10, **overrides)
    fast = make_vec_train_env(config, 3)
    slow = make_vec_env(lambda: make_train_env(config), n_envs=3, seed=config.seed)
    assert isinstance(fast, TrackingVecEnv)
    assert fast.action_space == slow.action_space and fast.observation_space == slow.observation_space
    assert np.array_equal(fast.reset(), slow.reset())
    rng = np.random.default_rng(0)
    episodes = 0
    for _ in range(60):
        actions = rng.uniform(-1.0, 1.0, (3, 2)).astype(np.float32)
        (obs_f, rew_f, done_f, info_f), (obs_s, rew_s, done_s, info_s) = (
            fast.step(actions),
            slow.step(actions),
        )
        assert np.array_equal(obs_f, obs_s) and rew_f.dtype == rew_s.dtype == np.float32
        assert np.array_equal(rew_f, rew_s) and np.array_equal(done_f, done_s)
        for a, b in zip(info_f, info_s, strict=True):
            assert a.keys() == b.keys()
            for key in a:
                if key == "episode":
                    assert (a[key]["r"], a[key]["l"]) == (b[key]["r"], b[key]["l"])
                    episodes += 1
                else:
                    assert np.array_equal(a[key], b[key]), key
    assert episodes >= 3  # the comparison crossed episode ends (and same-step resets)


# --- hyperparameters (rl-zoo3 YAML) and the module split -------------------------------------------


@pytest.mark.parametrize("env_id", list(nsmooth_envs.ENV_IDS))
def test_yaml_files_say_for_rl_zoo3_what_the_trainer_builds(env_id):
    import yaml

    from nsmooth.agents.rl.config import ALGORITHMS, HYPERPARAMS, RATES, hyperparams, zoo_path

    shipped = {p.name for p in zoo_path("PPO").parent.glob("*.yml")}
    assert shipped == {zoo_path(a, k).name for a, spec in ALGORITHMS.items() for k in spec.repeats}
    for algo, spec in ALGORITHMS.items():
        assert set(spec.repeats) <= set(RATES)
        for repeat in spec.repeats:
            raw = yaml.safe_load(zoo_path(algo, repeat).read_text())[env_id]
            wrappers = [next(iter(w)) for w in raw["env_wrapper"]]
            repeated = ["nsmooth.agents.rl.wrappers.ActionRepeat", "gymnasium.wrappers.RescaleAction"]
            assert wrappers == (["gymnasium.wrappers.RescaleAction"] if repeat == 1 else repeated)
            if repeat > 1:
                assert raw["env_wrapper"][0]["nsmooth.agents.rl.wrappers.ActionRepeat"] == {"k": repeat}
            config = TrainConfig(algo=algo, env_id=env_id, action_repeat=repeat)
            assert config.timesteps == int(raw["n_timesteps"]) and config.reward_type == "shaped"
            settings = hyperparams(algo, env_id, repeat)
            assert config.settings == settings
            assert type(settings["learning_rate"]) is float  # !!float: not the string "3e-4"
            assert not {"env_wrapper", "normalize", "env_kwargs", "policy", "n_timesteps"} & set(settings)
    assert HYPERPARAMS["PPO"][env_id] == hyperparams("PPO", env_id, 1)
    override = TrainConfig(algo="SAC", env_id=env_id, action_repeat=10, hyperparams={"batch_size": 7})
    assert override.settings["batch_size"] == 7 and hyperparams("SAC", env_id, 10)["batch_size"] == 128


def test_yaml_entries_that_disagree_with_the_trainer_are_refused(tmp_path, monkeypatch):
    import nsmooth.agents.rl.config as config_module

    good = (config_module.HYPERPARAMS_DIR / "ppo_repeat10.yml").read_text()
    monkeypatch.setattr(config_module, "HYPERPARAMS_DIR", tmp_path)
    cases = {
        "k: 10": ("k: 5", "env_wrapper"),
        "'norm_reward': False": ("'norm_reward': True", "normalize"),
        "reward_type: 'shaped'": ("obs_noise: 0.1", "env_kwargs obs_noise not supported"),
    }
    for old, (new, message) in cases.items():
        (tmp_path / "ppo_repeat10.yml").write_text(good.replace(old, new))
        config_module._zoo_file.cache_clear()
        with pytest.raises(ValueError, match=message):
            config_module.hyperparams("PPO", "BLFPendulum-v0", 10)
    config_module._zoo_file.cache_clear()
    with pytest.raises(ValueError, match="no hyperparameters for PPO at action repeat 3"):
        TrainConfig(algo="PPO", action_repeat=3)
    config_module._zoo_file.cache_clear()


def test_saved_configs_from_before_the_renames_load_as_what_they_ran():
    from dataclasses import asdict

    old = asdict(TrainConfig(algo="PPO", action_repeat=10))
    old["lagrangian"], old["lagrangian_lr"] = old.pop("cost_penalty"), old.pop("penalty_lr")
    del old["reward_type"]
    config = TrainConfig.from_dict(old)
    assert config.reward_type == "funnel" and config.cost_penalty is False and config.penalty_lr == 0.05


@pytest.mark.skipif(importlib.util.find_spec("rl_zoo3") is None, reason="rl-zoo3 not installed")
@pytest.mark.parametrize("algo", ["PPO", "TQC", "CrossQ"])
def test_rl_zoo3_trains_from_the_shipped_yaml(tmp_path, algo):
    from nsmooth.agents.rl.config import zoo_path

    cmd = [
        sys.executable,
        "-m",
        "rl_zoo3.train",
        "--algo",
        algo.lower(),
        "--env",
        "BLFPendulum-v0",
        "--gym-packages",
        "nsmooth_envs",
        "-conf",
        str(zoo_path(algo, 10)),
        "-n",
        "300",
        "-f",
        str(tmp_path / "logs"),
        "--eval-freq",
        "-1",
        "--seed",
        "0",
    ]
    # rl-zoo3 lets SB3 configure its own logger, whose folder is $SB3_LOGDIR, else a new
    # $TMPDIR/SB3-<time>/ left behind: the test keeps it in its own folder.
    env = {**os.environ, "SB3_LOGDIR": str(tmp_path / "sb3-logger")}
    done = subprocess.run(cmd, cwd=tmp_path, capture_output=True, text=True, timeout=600, env=env)
    assert done.returncode == 0, done.stderr[-2000:]
    assert "env_kwargs={'reward_type': 'shaped'}" in done.stdout
    assert (tmp_path / "sb3-logger").is_dir()  # the logger's folder is the test's, not the system's
    assert list((tmp_path / "logs" / algo.lower()).glob("BLFPendulum-v0_*/BLFPendulum-v0.zip"))


def test_policy_kwargs_strings_are_parsed_without_eval():
    from nsmooth.agents.rl.config import parse_policy_kwargs

    assert parse_policy_kwargs("dict(net_arch=dict(pi=[64], vf=[32]), activation_fn=nn.ReLU)") == {
        "net_arch": {"pi": [64], "vf": [32]},
        "activation_fn": "ReLU",
    }
    bad_ones = [
        '__import__("os").system("true")',
        "dict(net_arch=open('x'))",
        "dict(activation_fn=os.system)",
    ]
    for bad in bad_ones:
        with pytest.raises(ValueError, match="policy_kwargs"):
            parse_policy_kwargs(bad)


def test_unknown_env_id_is_rejected_by_the_registry_check():
    with pytest.raises(ValueError, match="unknown env id 'BLFCartpole-v0'; available: BLFPendulum-v0"):
        TrainConfig(algo="PPO", env_id="BLFCartpole-v0")


def test_the_agent_loader_imports_no_training_code():
    code = (
        "import sys, nsmooth.agents.rl.trained, nsmooth.agents.rl.config; "
        "bad = [m for m in ('nsmooth.agents.rl.train', 'stable_baselines3', 'torch') "
        "if m in sys.modules]; "
        "print(bad); sys.exit(1 if bad else 0)"
    )
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    done = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stdout + done.stderr
    import nsmooth.agents.rl.train

    # re-exported for old callers
    assert nsmooth.agents.rl.train.load_agent.__module__ == "nsmooth.agents.rl.trained"
    assert nsmooth.agents.rl.train.TrainConfig.__module__ == "nsmooth.agents.rl.config"


# --- the agent folder: plain files only, nothing executed ------------------------------------------


class _Payload:
    """A pickle that runs code when it is loaded: it writes ``marker``."""

    def __init__(self, marker: Path) -> None:
        self.marker = str(marker)

    def __reduce__(self):
        return (exec, (f"open({self.marker!r}, 'w').write('code ran')",))


def _plant_pickles(folder: Path, marker: Path) -> None:
    """An old-format agent folder whose ``vecnormalize.pkl`` and ``model.zip`` carry the payload."""
    folder.mkdir(parents=True)
    config = dataclasses.asdict(TrainConfig(algo="PPO", out=str(folder)))
    (folder / "config.json").write_text(json.dumps(config))
    (folder / "agent.json").write_text(json.dumps({"config": config, "final": {}}))
    boom = pickle.dumps(_Payload(marker))
    (folder / "vecnormalize.pkl").write_bytes(boom)
    serialized = {":type:": "<class 'type'>", ":serialized:": base64.b64encode(boom).decode()}
    with zipfile.ZipFile(folder / "model.zip", "w") as z:  # SB3's layout: cloudpickled "data" items
        z.writestr(
            "data",
            json.dumps(
                {"policy_class": serialized, "observation_space": serialized, "action_space": serialized}
            ),
        )
        z.writestr("policy.pth", boom)
        z.writestr("pytorch_variables.pth", boom)
        z.writestr("_stable_baselines3_version", "2.3.0")


def test_loading_a_planted_pickle_folder_runs_no_code(tmp_path):
    marker = tmp_path / "marker"
    _plant_pickles(tmp_path / "planted", marker)
    try:
        load_agent(tmp_path / "planted")
    except Exception as exc:  # checked below, after the marker
        error = exc
    else:
        error = None
    assert not marker.exists(), "loading the folder ran the planted code"
    assert isinstance(error, ValueError) and "agent.json" in str(error) and "old pickle format" in str(error)
    from nsmooth.agents.cli import main

    assert main(["evaluate", str(tmp_path / "planted"), "--env", "BLFPendulum-v0"]) == 1  # its row: the error
    assert not marker.exists()


@pytest.fixture(scope="module")
def ppo_run(tmp_path_factory):
    """One tiny trained PPO agent (folder, agent) to copy and damage."""
    out = tmp_path_factory.mktemp("ppo") / "run"
    config = TrainConfig(
        algo="PPO",
        timesteps=128,
        out=str(out),
        eval_every=0,
        checkpoint_every=0,
        hyperparams=FAST["PPO"],
        episode_seconds=1.0,
        tensorboard=False,
    )
    return out, train(config)


def _copy(ppo_run, tmp_path) -> Path:
    folder = tmp_path / "agent"
    shutil.copytree(ppo_run[0], folder, ignore=shutil.ignore_patterns("checkpoints"))
    return folder


def _rehash(folder: Path, name: str) -> None:
    """Make agent.json list ``name``'s new content (so the checks below are not just the hash)."""
    import hashlib

    meta = json.loads((folder / "agent.json").read_text())
    meta["files"][name] = hashlib.sha256((folder / name).read_bytes()).hexdigest()
    (folder / "agent.json").write_text(json.dumps(meta))


@pytest.mark.filterwarnings("ignore:Detected pickle protocol")
def test_pickled_payloads_in_the_new_files_are_refused_unrun(ppo_run, tmp_path):
    import torch

    from nsmooth.agents.rl.agent_file import AgentFileError

    marker = tmp_path / "marker"
    folder = _copy(ppo_run, tmp_path)
    good = (folder / "policy.pth").read_bytes()
    for payload in (pickle.dumps({"w": _Payload(marker)}), None):
        if payload is None:  # the torch zip format with a payload among the tensors
            torch.save({"w": _Payload(marker)}, folder / "policy.pth")
        else:
            (folder / "policy.pth").write_bytes(payload)
        _rehash(folder, "policy.pth")
        with pytest.raises(AgentFileError, match="policy.pth: not a tensors-only state dict"):
            load_agent(folder)
    (folder / "policy.pth").write_bytes(good)
    _rehash(folder, "policy.pth")
    stats = dict(np.load(folder / "obs_stats.npz"))
    stats["mean"] = np.array([_Payload(marker)], dtype=object)  # np.savez pickles object arrays
    np.savez(folder / "obs_stats.npz", **stats)
    _rehash(folder, "obs_stats.npz")
    with pytest.raises(AgentFileError, match="obs_stats.npz: not the normalisation statistics"):
        load_agent(folder)
    assert not marker.exists()


def test_agent_without_its_normalisation_statistics_is_an_error(ppo_run, tmp_path):
    folder = _copy(ppo_run, tmp_path)
    for name in ("obs_stats.npz", "vecnormalize.pkl"):  # the statistics in either format
        (folder / name).unlink(missing_ok=True)
    with pytest.raises(ValueError, match="obs_stats.npz"):
        load_agent(folder)


def test_mismatched_agent_files_are_errors_naming_the_file(ppo_run, tmp_path):
    from nsmooth.agents.rl.agent_file import AgentFileError, ObsStats

    def damaged(edit) -> Path:
        folder = tmp_path / f"case{len(list(tmp_path.iterdir()))}"
        shutil.copytree(ppo_run[0], folder, ignore=shutil.ignore_patterns("checkpoints"))
        edit(folder)
        return folder

    def agent_json(folder, change):
        meta = json.loads((folder / "agent.json").read_text())
        change(meta)
        (folder / "agent.json").write_text(json.dumps(meta))

    def flip_byte(folder):
        data = bytearray((folder / "policy.pth").read_bytes())
        data[len(data) // 2] ^= 1
        (folder / "policy.pth").write_bytes(bytes(data))

    def small_stats(folder):
        stats = ObsStats(np.zeros(5), np.ones(5), 1.0, 10.0, 1e-8)
        (folder / "obs_stats.npz").write_bytes(stats.to_bytes())
        _rehash(folder, "obs_stats.npz")

    def other_seed(folder):
        config = json.loads((folder / "config.json").read_text())
        (folder / "config.json").write_text(json.dumps({**config, "seed": 9}))

    cases = {
        "policy.pth: does not match agent.json": flip_byte,
        "obs_stats.npz: statistics of shape": small_stats,
        "policy.pth: does not fit the architecture": lambda f: agent_json(
            f, lambda m: m["policy"].update(net_arch=[32, 32])
        ),
        "agent.json: unknown algorithm": lambda f: agent_json(f, lambda m: m["policy"].update(algo="DQN")),
        "agent.json: lists files": lambda f: agent_json(f, lambda m: m["config"].update(normalize_obs=False)),
        "describe different runs": other_seed,
        "agent.json: missing": lambda f: (f / "agent.json").unlink(),
    }
    for message, edit in cases.items():
        with pytest.raises(AgentFileError, match=message):
            load_agent(damaged(edit))


def test_an_actor_only_folder_acts_as_the_whole_policy_and_refuses_what_does_not_fit(ppo_run, tmp_path):
    """nsmooth-agent/2 (what is shipped): actor.npz holds PPO's policy net, action head and
    log-std, not its value net; loaded, the agent's rollout is the whole policy's, and an npz with
    a tensor missing, one too many, of another shape, non-finite or pickled is refused, unrun."""
    from nsmooth.agents.rl.agent_file import AgentFileError, load_policy, npz_bytes, read_agent, write_actor

    folder = _copy(ppo_run, tmp_path)
    _, meta = read_agent(folder)
    actor = tmp_path / "actor"
    actor.mkdir()
    write_actor(actor, load_policy(folder, meta), meta, (folder / "obs_stats.npz").read_bytes())
    with np.load(actor / "actor.npz", allow_pickle=False) as npz:
        arrays = {k: npz[k] for k in npz.files}
    assert "log_std" in arrays and "action_net.weight" in arrays
    assert not [k for k in arrays if "value" in k]
    env = gym.make("BLFPendulum-v0")
    whole = rollout(load_agent(folder), env, max_steps=300).metrics
    alone = rollout(load_agent(actor), env, max_steps=300).metrics
    assert np.array_equal(whole["rms_e"], alone["rms_e"]) and np.array_equal(whole["peak_u"], alone["peak_u"])
    marker = tmp_path / "marker"
    key = "action_net.weight"
    cases = {
        "missing \\['action_net.weight'\\]": {k: v for k, v in arrays.items() if k != key},
        "unexpected \\['value_net.bias'\\]": {**arrays, "value_net.bias": np.zeros(1, np.float32)},
        "action_net.weight is float32\\[2, 3\\]": {**arrays, key: np.zeros((2, 3), np.float32)},
        "action_net.weight is float64": {**arrays, key: arrays[key].astype(np.float64)},
        "non-finite": {**arrays, key: np.full_like(arrays[key], np.nan)},
    }
    for message, changed in cases.items():
        (actor / "actor.npz").write_bytes(npz_bytes(changed))
        _rehash(actor, "actor.npz")
        with pytest.raises(AgentFileError, match=message):
            load_agent(actor)
    np.savez(actor / "actor.npz", **{**arrays, key: np.array([_Payload(marker)], dtype=object)})
    _rehash(actor, "actor.npz")
    with pytest.raises(AgentFileError, match="actor.npz: not an npz of plain arrays"):
        load_agent(actor)
    assert not marker.exists()
    assert npz_bytes(arrays) == npz_bytes(dict(reversed(arrays.items())))  # bytes of the arrays alone


# --- checkpoints belong to one run; resume is exact; nothing is overwritten silently -------------


def _sac(tmp_path, **kw) -> TrainConfig:
    base = {
        "algo": "SAC",
        "timesteps": 60,
        "out": str(tmp_path / "run"),
        "eval_every": 0,
        "checkpoint_every": 0,
        "hyperparams": FAST["SAC"],
        "episode_seconds": 1.0,
        "tensorboard": False,
    }
    return TrainConfig(**{**base, **kw})


def test_resume_refuses_a_missing_checkpoint_and_another_runs_checkpoint(tmp_path):
    config = _sac(tmp_path)
    with pytest.raises(FileNotFoundError, match="no checkpoint to resume"):
        train(config, resume=True)
    assert not (tmp_path / "run" / "agent.json").exists()  # nothing trained from step 0
    from nsmooth.agents.rl.checkpoints import latest_checkpoint

    train(config)
    run = json.loads((latest_checkpoint(config.out) / "run.json").read_text())
    assert run["run_id"] == config.run_id and run["step"] == 60
    with pytest.raises(ValueError, match="another run.*seed"):
        train(dataclasses.replace(config, seed=1, timesteps=80), resume=True)
    with pytest.raises(FileExistsError, match="holds a run"):
        train(dataclasses.replace(config, seed=1))
    train(dataclasses.replace(config, seed=1), overwrite=True)
    runs = [json.loads((p / "run.json").read_text()) for p in (tmp_path / "run" / "checkpoints").iterdir()]
    assert [r["config"]["seed"] for r in runs] == [1]  # the old run's checkpoints went with it


class _CtrlC:
    """An SB3 callback that sends this process SIGINT (Ctrl-C) ``times`` times at a step."""

    def __new__(cls, at: int, times: int = 1):
        import os
        import signal

        from stable_baselines3.common.callbacks import BaseCallback

        class CtrlC(BaseCallback):
            sent = False

            def _on_step(self) -> bool:
                if self.num_timesteps >= at and not self.sent:
                    self.sent = True
                    for _ in range(times):
                        os.kill(os.getpid(), signal.SIGINT)
                return True

        return CtrlC()


def _fingerprint(folder):
    """What a run learned and recorded: its policy's tensors and its curve without the wall times."""
    import torch

    policy = torch.load(folder / "policy.pth", weights_only=True)
    rows = [r.split(",") for r in (folder / "curve.csv").read_text().splitlines()[1:]]
    return {k: v.numpy().tobytes() for k, v in policy.items()}, [r[:1] + r[2:] for r in rows]


EXACT = {"PPO": (512, 200), "SAC": (200, 120), "TD3": (200, 120)}
"""Budget and Ctrl-C step of the exact-resume test (PPO: rollouts of 2 × 64 steps)."""


@pytest.mark.parametrize("algo", list(EXACT))
def test_a_run_stopped_by_ctrl_c_or_a_deadline_and_resumed_is_bitwise_the_uninterrupted_run(tmp_path, algo):
    import time

    from nsmooth.agents.rl.checkpoints import latest_checkpoint

    budget, at = EXACT[algo]
    base = {
        "algo": algo,
        "timesteps": budget,
        "eval_every": 50,
        "checkpoint_every": 0,
        "hyperparams": FAST[algo],
        "episode_seconds": 0.3,
        "tensorboard": False,
    }
    train(TrainConfig(out=str(tmp_path / "whole"), **base))
    whole = _fingerprint(tmp_path / "whole")

    cut = TrainConfig(out=str(tmp_path / "cut"), **base)
    with pytest.raises(KeyboardInterrupt):
        train(cut, callbacks=[_CtrlC(at)])
    step = int(latest_checkpoint(cut.out).name[5:])
    rollout = 2 * 64 if algo == "PPO" else 1  # the checkpoint is the next rollout boundary's
    assert at <= step < at + rollout + 1 and not (tmp_path / "cut" / "agent.json").exists()
    run = json.loads((latest_checkpoint(cut.out) / "run.json").read_text())
    assert run["exact"] and run["step"] == step
    assert train(cut, resume=True).model.num_timesteps == budget
    assert _fingerprint(tmp_path / "cut") == whole

    late = TrainConfig(out=str(tmp_path / "late"), **base)
    train(late, deadline=time.time())  # past: stops at the first boundary, with a checkpoint
    meta = json.loads((tmp_path / "late" / "agent.json").read_text())
    assert meta["steps_done"] == 0 and latest_checkpoint(late.out).name == "step_0"
    train(late, resume=True)
    assert _fingerprint(tmp_path / "late") == whole


def test_a_second_process_cannot_train_into_a_folder_being_trained_into(tmp_path, capsys):
    from nsmooth.agents.cli import main
    from nsmooth_envs.files import FolderBusyError, FolderLock

    config = _sac(tmp_path)
    with FolderLock(config.out):  # as another process's run would hold it
        with pytest.raises(FolderBusyError, match="being written by another nsmooth run"):
            train(config)
        argv = ["train", "SAC", "--env", "BLFPendulum-v0", "--timesteps", "60", "--out", config.out]
        assert main(argv) == 2
        assert "being written" in capsys.readouterr().err
    assert sorted(p.name for p in (tmp_path / "run").iterdir()) == [".nsmooth.lock"]  # nothing written
    assert train(config).model.num_timesteps == 60  # the lock went with its holder


def test_a_second_ctrl_c_stops_at_once_and_the_last_checkpoint_stands(tmp_path):
    from nsmooth.agents.rl.checkpoints import latest_checkpoint

    config = _sac(tmp_path, timesteps=200, checkpoint_every=64)
    with pytest.raises(KeyboardInterrupt):
        train(config, callbacks=[_CtrlC(150, times=2)])  # the second before the boundary
    assert latest_checkpoint(config.out).name == "step_128"
    assert train(config, resume=True).model.num_timesteps == 200


def test_a_residual_run_resumes_from_its_checkpoint_with_new_episodes(tmp_path):
    from nsmooth.agents.rl.checkpoints import latest_checkpoint

    config = TrainConfig(
        algo="SAC",
        timesteps=120,
        out=str(tmp_path / "res"),
        eval_every=0,
        checkpoint_every=0,
        hyperparams=FAST["SAC"],
        residual="LQR",
        episode_seconds=0.3,
        tensorboard=False,
    )
    with pytest.raises(KeyboardInterrupt):
        train(config, callbacks=[_CtrlC(60)])
    checkpoint = latest_checkpoint(config.out)
    assert not json.loads((checkpoint / "run.json").read_text())["exact"]
    assert not (checkpoint / "resume_state.npz").exists()
    assert train(config, resume=True).model.num_timesteps == 120


def test_cli_train_checks_folders_and_passes_checkpoint_every(tmp_path, capsys):
    from nsmooth.agents.cli import main

    # SAC collects train_freq (8) steps between updates: budgets and checkpoints on multiples of 8
    argv = [
        "train",
        "SAC",
        "--env",
        "BLFPendulum-v0",
        "--timesteps",
        "64",
        "--eval-every",
        "0",
        "--checkpoint-every",
        "32",
        "--out",
        str(tmp_path / "a"),
    ]
    assert main([*argv, "--resume"]) == 2 and "no checkpoint" in capsys.readouterr().err
    assert main(argv) == 0
    assert json.loads((tmp_path / "a" / "config.json").read_text())["checkpoint_every"] == 32
    assert sorted(p.name for p in (tmp_path / "a" / "checkpoints").iterdir()) == ["step_32", "step_64"]
    assert main(argv) == 2 and "holds a run" in capsys.readouterr().err
    assert main([*argv[:5], "96", *argv[6:], "--resume"]) == 0
    assert json.loads((tmp_path / "a" / "agent.json").read_text())["steps_done"] == 96


def test_only_the_newest_checkpoints_are_kept_and_resume_continues_from_them(tmp_path, capsys):
    from nsmooth.agents.cli import main

    # 160 SAC steps, a checkpoint every 32: five, of which the newest two stay (a replay buffer
    # each: keeping every one of a 300 k-step run is GBs)
    argv = [
        "train",
        "SAC",
        "--env",
        "BLFPendulum-v0",
        "--timesteps",
        "160",
        "--eval-every",
        "0",
        "--checkpoint-every",
        "32",
        "--out",
        str(tmp_path / "a"),
    ]
    assert main(argv) == 0
    ckpts = tmp_path / "a" / "checkpoints"
    assert sorted(p.name for p in ckpts.iterdir()) == ["step_128", "step_160"]
    assert (ckpts / "step_160" / "replay_buffer.pkl").is_file()
    (ckpts / ".stale-step_96-0000").mkdir()  # a removal a kill cut short
    assert main([*argv[:5], "192", *argv[6:], "--resume"]) == 0
    assert json.loads((tmp_path / "a" / "agent.json").read_text())["steps_done"] == 192
    assert sorted(p.name for p in ckpts.iterdir()) == ["step_160", "step_192"]
    assert main([*argv[:-1], str(tmp_path / "b"), "--keep-checkpoints", "0"]) == 0
    assert len(list((tmp_path / "b" / "checkpoints").iterdir())) == 5
    assert main([*argv[:-1], str(tmp_path / "c"), "--keep-checkpoints", "-1"]) == 2
    assert "keep_checkpoints must be >= 0" in capsys.readouterr().err


def test_atomic_writes_replace_whole_files_or_nothing(tmp_path):
    from nsmooth_envs.files import atomic_path, atomic_write_text, write_json

    path = tmp_path / "a.json"
    write_json(path, {"a": 1})
    with pytest.raises(RuntimeError), atomic_path(path) as tmp:
        tmp.write_text("half a fi")
        raise RuntimeError("killed")
    assert json.loads(path.read_text()) == {"a": 1} and os.listdir(tmp_path) == ["a.json"]
    atomic_write_text(path, "new")
    umask = os.umask(0)
    os.umask(umask)
    assert path.read_text() == "new" and path.stat().st_mode & 0o777 == 0o666 & ~umask


# --- the shipped agents: converted from the pickle format, acting as before ------------------------


def test_converting_an_old_folder_keeps_every_action(ppo_run, tmp_path):
    import importlib.util

    spec = importlib.util.spec_from_file_location("convert_agents", ROOT / "benchmarks" / "convert_agents.py")
    convert = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(convert)
    folder, trained = ppo_run
    old = tmp_path / "old"  # the former format of the same agent (trusted: we just wrote it)
    old.mkdir()
    trained.model.save(old / "model.zip")
    trained.model.get_vec_normalize_env().save(str(old / "vecnormalize.pkl"))
    meta = json.loads((folder / "agent.json").read_text())
    (old / "config.json").write_text(json.dumps(meta["config"]))
    (old / "agent.json").write_text(json.dumps({"config": meta["config"], "final": meta["final"]}))
    with pytest.raises(ValueError, match="old pickle format"):
        load_agent(old)
    done = convert.convert(old, steps=300)
    assert done["identical"] and done["steps_compared"] == 300
    assert not (old / "model.zip").exists() and not (old / "vecnormalize.pkl").exists()
    assert np.array_equal(convert.replay(load_agent(old), done["obs"]), convert.replay(trained, done["obs"]))


def test_shipped_agents_load_without_pickle_and_reproduce_their_recorded_evaluation():
    """The package's agents (agents/rl/shipped, the recipe's actors, written by train_baselines.py
    --ship): the three files load_agent reads and nothing to unpickle; every one, run again on the
    paper scenario, gives the evaluation its agent.json records (``evaluation``, by
    nsmooth.agents.rl.recipe.record_evaluation) to the last digit: the compiled actor is the same
    arithmetic on every machine and at any worker count.

    ``final`` is what training measured when each run ended, on the training machine with torch's
    float32 forward pass: a fall and the funnel fractions agree with the compiled actor (within
    0.013 measured; 0.02 here), the steady RMS not to the digit (up to 21 % at one seed of
    PPO@100Hz, a closed loop that carries rounding on), so it is not compared."""
    root = ROOT / "agents" / "rl" / "shipped"
    metas = sorted(root.glob("*/*/s*/agent.json"))
    assert metas, "no shipped agents: python benchmarks/train_baselines.py --ship"
    assert {p.name for p in root.rglob("*") if p.is_file()} <= {"agent.json", "actor.npz", "obs_stats.npz"}
    assert {json.loads(m.read_text())["format"] for m in metas} == {"nsmooth-agent/2"}  # actors only
    from nsmooth.agents.rl.train import evaluate_agent

    for meta in metas:
        folder = meta.parent
        agent = load_agent(folder)
        recorded = json.loads(meta.read_text())
        again = to_jsonable(evaluate_agent(agent, agent.config.env_id))
        assert again == recorded["evaluation"], folder
        final = recorded["final"]
        assert again["failed"] == final["failed"], folder
        for key in ("inside_fraction_ss", "violation_fraction"):
            assert again[key] == pytest.approx(final[key], abs=0.02), (folder, key)


@pytest.mark.parametrize("looped", [False, True])
def test_a_terminated_agent_step_counts_all_its_periods(looped):
    """An agent step the episode terminates in (the pendulum falls under zero torque) reports the
    sum of the plant steps' rewards, the terminal charge among them, over all ``k`` periods: the
    charge stands for the periods after the end, so an early fall is not charged ``k / m`` times
    over (the mean over the ``m`` periods taken did). Both paths: the kernel's held repeat and the
    loop over ``step`` (a wrapper inside)."""
    k = 10
    inner = gym.make("BLFPendulum-v0", reward_type="shaped")
    rep = ActionRepeat(gym.wrappers.ClipAction(inner) if looped else inner, k)
    plain = gym.make("BLFPendulum-v0", reward_type="shaped")
    rep.reset(seed=0)
    plain.reset(seed=0)
    while True:
        _, r_rep, terminated, _, _ = rep.step(np.zeros(2))
        rewards = []
        for _ in range(k):
            _, r, done, _, _ = plain.step(np.zeros(2))
            rewards.append(r)
            if done:
                break
        if terminated:
            break
    assert done and len(rewards) < k  # the fall inside the repeat
    assert (rep._held_step() is None) == looped
    assert r_rep == pytest.approx(sum(rewards) / k, rel=1e-12)


@pytest.mark.parametrize("looped", [False, True])
def test_a_fall_in_a_short_last_agent_step_is_charged_for_the_periods_it_spans(looped):
    """An episode whose length is not a multiple of ``k``: a fall in its last, short agent step is
    folded over the periods taken and the ones the charge stands for (here 1 left), not over all
    ``k`` (which would under-charge it)."""
    first = gym.make("BLFPendulum-v0", terminate_on_violation=True)
    first.reset(seed=0)
    fall = 0
    while not first.step(np.zeros(2))[2]:
        fall += 1  # the period (0-based) the episode terminates at
    n_steps = fall + 2  # one period left after the fall
    # a repeat whose last agent step holds the fall and the end, and is short
    k = next(k for k in range(3, 40) if n_steps % k and fall // k == (n_steps - 1) // k)
    kwargs = {"terminate_on_violation": True, "episode_seconds": n_steps * 1e-3}
    inner = gym.make("BLFPendulum-v0", **kwargs)
    rep = ActionRepeat(gym.wrappers.ClipAction(inner) if looped else inner, k)
    plain = gym.make("BLFPendulum-v0", **kwargs)
    rep.reset(seed=0)
    plain.reset(seed=0)
    rewards = []
    for period in range(n_steps):
        _, r, done, _, _ = plain.step(np.zeros(2))
        if period >= (fall // k) * k:
            rewards.append(r)
        if done:
            break
    for _ in range(fall // k + 1):
        _, r_rep, terminated, _, _ = rep.step(np.zeros(2))
    assert terminated and (rep._held_step() is None) == looped
    assert r_rep == pytest.approx(sum(rewards) / (len(rewards) + 1), rel=1e-12)
