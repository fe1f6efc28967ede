"""The RL recipe (nsmooth.agents.rl.recipe) and its report (nsmooth.agents.rl.report)."""

import dataclasses
import json
import math
import time
from pathlib import Path

import numpy as np
import pytest
from scipy import stats

pytest.importorskip("stable_baselines3")
pytest.importorskip("rliable")

from nsmooth.agents.common.stats import iqm_interval
from nsmooth.agents.rl.recipe import GRID, SEEDS, RecipeRun, _train_one, run_recipe, run_status  # noqa: E402
from nsmooth.agents.rl.report import read_runs, summarise  # noqa: E402
from nsmooth.agents.rl.train import CURVE_HEADER  # noqa: E402
from nsmooth_envs.scenarios import TUNING_SEEDS_END  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def test_grid_has_five_seeds_for_every_plain_plant_algorithm_and_rate():
    plain = [r for r in GRID if r.residual is None]
    groups = {(r.plant, r.group) for r in plain}
    assert {g for _, g in groups} == {"PPO@1000Hz", "PPO@100Hz", "SAC@100Hz", "TD3@100Hz"}
    for plant, group in groups:
        assert sorted(r.seed for r in plain if (r.plant, r.group) == (plant, group)) == list(SEEDS)
    assert {r.plant for r in plain} == {"pendulum", "scorbot"}
    assert all(r.seed < TUNING_SEEDS_END for r in GRID)
    assert min(r.timesteps for r in plain if r.algo in ("SAC", "TD3")) >= 300_000
    residual = {(r.residual, r.algo, r.shield_xi is not None) for r in GRID if r.residual}
    assert residual == {
        (b, a, s) for b in ("BLF-CESN-WO", "LQR") for a in ("PPO", "SAC") for s in (True, False)
    }
    assert len({r.folder("x") for r in GRID}) == len(GRID)  # no two runs share a folder


def _fake_run(root, plant, group, seed, inside, rms_mrad, fell=False, budget=1000, curve=(0.1, 0.5, 0.9)):
    folder = root / plant / group / f"s{seed}"
    folder.mkdir(parents=True)
    rms = rms_mrad * 1e-3
    final = {
        "inside_fraction_ss": inside,
        "rms_e_ss_1": math.nan if fell else rms,
        "rms_e_ss_2": math.nan if fell else rms,
        "failed": fell,
        "seconds": 3.2 if fell else 10.0,
        "fell_at_s": 3.2 if fell else math.nan,
        "violation_fraction_ss": 1 - inside,
    }
    meta = {
        "config": {"seed": seed, "timesteps": budget},
        "steps_done": budget,
        "train_seconds": 60.0,
        "final": final,
    }
    (folder / "agent.json").write_text(json.dumps(meta))
    steps = np.linspace(budget / len(curve), budget, len(curve)).astype(int)
    rows = [CURVE_HEADER] + [f"{s},1,0,0,{c},0,0,False,0" for s, c in zip(steps, curve, strict=True)]
    (folder / "curve.csv").write_text("\n".join(rows) + "\n")


def test_report_gives_iqm_intervals_and_a_fallen_seed_reads_worse(tmp_path):
    inside = [0.2, 0.9, 0.95, 0.97, 0.0]
    for seed, x in enumerate(inside):
        _fake_run(tmp_path, "pendulum", "PPO@1000Hz", seed, x, 2.0 + seed, fell=seed == 4)
    _fake_run(tmp_path, "pendulum", "SAC@100Hz", 0, 0.5, 9.0, budget=1000)
    unfinished = tmp_path / "pendulum" / "SAC@100Hz" / "s1"
    _fake_run(tmp_path, "pendulum", "SAC@100Hz", 1, 1.0, 0.1)
    meta = json.loads((unfinished / "agent.json").read_text())
    (unfinished / "agent.json").write_text(json.dumps({**meta, "steps_done": 10}))  # stopped by a part's end
    summary = summarise(tmp_path, figures=True, with_controllers=False)
    ppo = summary["plants"]["pendulum"]["PPO@1000Hz"]
    assert ppo["runs"] == 5 and ppo["fell"] == 1 and summary["plants"]["pendulum"]["SAC@100Hz"]["runs"] == 1
    assert ppo["inside"]["iqm"] == pytest.approx(stats.trim_mean(inside, 0.25))
    assert ppo["inside"]["lo"] <= ppo["inside"]["iqm"] <= ppo["inside"]["hi"]
    assert [s["seed"] for s in ppo["seeds"]] == [0, 1, 2, 3, 4]  # every seed, no "best seed"
    assert ppo["seeds"][4]["rms_ss"] == math.inf and ppo["seeds"][4]["fell_at_s"] == 3.2
    assert ppo["rms_ss"]["hi"] == math.inf  # a fallen seed never narrows the RMS interval
    assert ppo["curve_flattened"] is False  # 0.5 -> 0.9 over the last 20 % of the budget
    md = (tmp_path / "summary.md").read_text()
    assert "| PPO@1000Hz | 5 | 1 |" in md and "best" not in md
    saved = json.loads((tmp_path / "summary.json").read_text())
    assert saved["plants"]["pendulum"]["PPO@1000Hz"]["runs"] == 5
    for name in ("curves-pendulum.png", "profiles-pendulum.png"):
        assert (tmp_path / name).stat().st_size > 10_000


def test_iqm_interval_is_a_bootstrap_of_the_iqm():
    values = np.array([0.1, 0.4, 0.5, 0.6, 0.9])
    a, b = iqm_interval(values, seed=1), iqm_interval(values, seed=1)
    assert a == b  # seeded
    assert a["iqm"] == pytest.approx(stats.trim_mean(values, 0.25))
    assert 0.1 <= a["lo"] < a["iqm"] < a["hi"] <= 0.9
    # continuous values and few resamples: an unseeded bootstrap would differ from call to call
    spread = np.random.default_rng(3).uniform(size=12)
    outer = np.random.get_state()  # noqa: NPY002 (rliable's global generator)
    first = iqm_interval(spread, seed=5, reps=200)
    np.random.rand(7)  # whatever the caller does with numpy's global generator in between  # noqa: NPY002 (rliable's global generator)
    assert iqm_interval(spread, seed=5, reps=200) == first
    assert iqm_interval(spread, seed=6, reps=200) != first
    np.random.set_state(outer)  # noqa: NPY002 (rliable's global generator)
    iqm_interval(spread, seed=5, reps=200)
    after = np.random.get_state()  # noqa: NPY002 (rliable's global generator)
    assert after[0] == outer[0] and np.array_equal(after[1], outer[1]) and after[2] == outer[2]  # given back
    same = iqm_interval(np.full(5, 0.7))
    assert same["lo"] == same["iqm"] == same["hi"] == pytest.approx(0.7)


def test_a_run_stopped_by_its_part_resumes_to_finished(tmp_path):
    run = RecipeRun("pendulum", "PPO", 10, 0, 4096)
    assert run_status(run, tmp_path) == "fresh"
    first = _train_one(run, str(tmp_path), deadline=time.time() - 1)  # the part is over at once
    assert first["status"] == "fresh" and first["steps"] < run.timesteps
    assert run_status(run, tmp_path) == "resume"
    second = _train_one(run, str(tmp_path), deadline=None)
    # PPO learns in whole rollouts (8 envs x 512 steps): the resumed run ends on its first
    # rollout boundary past the budget
    assert second["status"] == "resume" and run.timesteps <= second["steps"] < run.timesteps + 4096
    assert run_status(run, tmp_path) == "finished"
    assert _train_one(run, str(tmp_path), deadline=None)["status"] == "finished"  # skipped
    assert read_runs(tmp_path)["pendulum"]["PPO@100Hz"][0]["steps"] == second["steps"]


@dataclasses.dataclass(frozen=True)
class TinyRun(RecipeRun):
    """A recipe run of tests/test_agents.py's fast SAC settings and 1 s episodes (module-level: a
    spawned worker unpickles it)."""

    def config(self, out):
        fast = {"learning_starts": 50, "batch_size": 32, "buffer_size": 1000, "train_freq": 1}
        return dataclasses.replace(super().config(out), hyperparams=fast, episode_seconds=1.0, eval_every=60)


def _learned(folder: Path) -> tuple[bytes, bytes, dict]:
    """A run's weights, statistics and agent.json but for its wall time."""
    meta = json.loads((folder / "agent.json").read_text())
    meta.pop("train_seconds")
    return (folder / "policy.pth").read_bytes(), (folder / "obs_stats.npz").read_bytes(), meta


def test_the_recipe_on_processes_trains_the_serial_runs_and_starts_none_past_its_part(tmp_path):
    runs = [TinyRun("pendulum", "SAC", 10, seed, 120) for seed in (0, 1)]
    logs = []
    for backend in ("serial", "processes"):  # into the same folder (its path is in agent.json), moved after
        records = run_recipe(tmp_path / "out", runs, jobs=2, log=logs.append, backend=backend)
        assert sorted((r["seed"], r["status"], r["steps"]) for r in records) == [
            (0, "fresh", 120),
            (1, "fresh", 120),
        ]
        (tmp_path / "out").rename(tmp_path / backend)
    for run in runs:
        assert _learned(run.folder(tmp_path / "processes")) == _learned(run.folder(tmp_path / "serial"))
    assert (
        _learned(runs[0].folder(tmp_path / "serial"))[0] != _learned(runs[1].folder(tmp_path / "serial"))[0]
    )
    late = tmp_path / "late"
    assert run_recipe(late, runs, jobs=2, minutes=-1.0, log=logs.append, backend="processes") == []
    assert not (late / "pendulum").exists()  # the part was over before any run started
    with pytest.raises(ValueError, match="unknown backend 'threads'"):
        run_recipe(late, runs, backend="threads")


def test_a_run_that_cannot_be_configured_is_reported_not_trained(tmp_path):
    run = RecipeRun("pendulum", "PPO", 1, 0, 1000, residual="no-such-controller")
    assert run_status(run, tmp_path).startswith("invalid: unknown residual controller")
    assert _train_one(run, str(tmp_path), None)["status"].startswith("invalid")
    assert not (tmp_path / "pendulum").exists()


def test_every_group_of_a_full_recipe_has_a_colour_of_its_own_and_residuals_are_dashed():
    import matplotlib

    import nsmooth.agents.rl.report as report
    from nsmooth.agents.rl.recipe import GRID
    from nsmooth.agents.rl.report import group_styles

    groups = list(dict.fromkeys(run.group for run in GRID))  # 12 on the pendulum: tab10 repeated
    styles = group_styles(groups)
    colours = [matplotlib.colors.to_hex(c) for c, _ in styles.values()]
    assert len(set(colours)) == len(groups) > 10
    assert all((ls == "--") == ("+" in g) for g, (_, ls) in styles.items())
    assert report._legend_title(groups) == "dashed: residual RL"
    assert report._legend_title([g for g in groups if "+" not in g]) is None  # no dashes to explain


def test_profile_legend_names_each_group_in_its_lines_colour(tmp_path, monkeypatch):
    import matplotlib

    matplotlib.use("Agg")
    import nsmooth.agents.rl.report as report

    figures = []
    monkeypatch.setattr(report, "_save", lambda fig, path: figures.append(fig))
    groups = {
        "PPO@1000Hz": {"seeds": [{"inside": v} for v in (0.1, 0.5, 0.9)]},
        "PPO@100Hz": {"seeds": [{"inside": v} for v in (0.6, 0.7, 0.8)]},
        "SAC@100Hz": {"seeds": [{"inside": 0.0}, {"inside": 0.0}]},
    }
    report._profiles(tmp_path, "pendulum", groups)
    (ax,) = figures[0].axes
    legend = ax.get_legend()
    entries = zip(legend.get_texts(), legend.legend_handles, strict=True)
    named = {t.get_text(): h.get_color() for t, h in entries}
    assert list(named) == list(groups)
    for line in ax.get_lines():  # each profile line: its colour is its group's legend colour
        ys = line.get_ydata()
        if len(ys) < 10:
            continue
        # SAC: no share above 0.01; PPO@100Hz: every seed above 0.55; PPO@1000Hz: one of three
        group = "SAC@100Hz" if ys[1] == 0 else ("PPO@100Hz" if ys[55] == 1.0 else "PPO@1000Hz")
        assert matplotlib.colors.same_color(line.get_color(), named[group]), group
    # the bands are bootstraps (rliable draws from numpy's global generator): the same every time,
    # and the caller's generator is left as it was
    outer = np.random.get_state()  # noqa: NPY002
    report._profiles(tmp_path, "pendulum", groups)
    after = np.random.get_state()  # noqa: NPY002
    assert np.array_equal(after[1], outer[1]) and after[2] == outer[2]
    bands = [[c.get_paths()[0].vertices for c in f.axes[0].collections] for f in figures]
    assert len(bands[0]) == 3 and all(np.array_equal(a, b) for a, b in zip(*bands, strict=True))


@pytest.mark.parametrize("algo", ["PPO", "SAC", "TD3"])
def test_the_shipped_100hz_settings_are_the_best_trial_of_the_documented_search(algo):
    from nsmooth.agents.rl.config import hyperparams

    search = ROOT / "results" / "tuning" / "pendulum" / f"rl-{algo}@100Hz.json"
    best = json.loads(search.read_text())["best"]
    yaml = hyperparams(algo, "BLFPendulum-v0", action_repeat=10)
    for key, value in best["settings"].items():
        assert yaml[key] == value, key
    trials = json.loads(search.read_text())["trials"]
    assert len(trials) >= 5 and best["score"] == max(t["score"] for t in trials)


def test_a_raised_budget_continues_the_same_runs(tmp_path):
    """Raising a budget to the cap must not make the finished runs foreign: the continued run
    keeps its id (same evaluations), so the recipe resumes it from its last checkpoint."""
    from nsmooth.agents.rl.recipe import EVALUATIONS, GRID, RAISED, RecipeRun

    for (algo, repeat, plant), cap in RAISED.items():
        raised = [
            r for r in GRID if (r.algo, r.action_repeat, r.plant, r.residual) == (algo, repeat, plant, None)
        ]
        assert len(raised) == 5 and all(r.timesteps == cap for r in raised)
        first = RecipeRun(plant, algo, repeat, 0, {1: 1_500_000, 10: 1_000_000}[repeat])
        assert raised[0].config(tmp_path).run_id == first.config(tmp_path).run_id
        assert raised[0].config(tmp_path).eval_every == first.timesteps // EVALUATIONS


def test_a_second_recipe_in_the_same_folder_is_refused_before_any_work(tmp_path):
    from nsmooth.agents.rl.recipe import RecipeRun, run_recipe
    from nsmooth_envs.files import FolderBusyError, FolderLock

    runs = [RecipeRun("pendulum", "SAC", 10, 0, 64)]
    with FolderLock(tmp_path), pytest.raises(FolderBusyError):
        run_recipe(tmp_path, runs, jobs=1)
    assert not (tmp_path / "pendulum").exists()


def _recipe_agent(run, out: Path, steps: int, seed: int) -> Path:
    """A finished-looking recipe run in ``out``: a built (untrained, seeded) SAC policy written by
    ``write_agent`` with the run's own config, so its ``run_id`` is the recipe's."""
    import gymnasium as gym
    import torch
    from stable_baselines3.sac.policies import SACPolicy

    from nsmooth.agents.rl.agent_file import ObsStats, write_agent
    from nsmooth.controllers.base import NominalPlant

    config = run.config(out)
    obs_dim = len(NominalPlant.from_env(gym.make(config.env_id)).obs_names)
    torch.manual_seed(seed)
    obs_space = gym.spaces.Box(-np.inf, np.inf, (obs_dim,), dtype=np.float32)
    act_space = gym.spaces.Box(-1.0, 1.0, (2,), dtype=np.float32)
    policy = SACPolicy(obs_space, act_space, lambda _: 0.0, net_arch=[16, 16])
    stats = ObsStats(np.full(obs_dim, 0.1), np.full(obs_dim, 2.0), 10.0, 10.0, 1e-8)
    Path(config.out).mkdir(parents=True, exist_ok=True)  # as training makes it
    write_agent(config.out, policy, config, stats, {"steps_done": steps})
    return Path(config.out)


def test_ship_writes_actors_only_that_act_as_the_trained_runs_and_never_empties_the_package(tmp_path):
    from nsmooth.agents.rl.agent_file import ACTOR_FORMAT
    from nsmooth.agents.rl.recipe import RecipeRun, ship
    from nsmooth.agents.rl.trained import load_agent

    out, dest = tmp_path / "rl", tmp_path / "shipped"
    runs = [RecipeRun("pendulum", "SAC", 10, seed, 100) for seed in (0, 1)]
    for seed, run in enumerate(runs):
        _recipe_agent(run, out, 100, seed)
    assert ship(out, dest, runs) == [r.folder(dest) for r in runs]
    shipped = runs[0].folder(dest)
    assert sorted(p.name for p in shipped.iterdir()) == ["actor.npz", "agent.json", "obs_stats.npz"]
    meta = json.loads((shipped / "agent.json").read_text())
    trained_meta = json.loads((runs[0].folder(out) / "agent.json").read_text())
    assert meta["format"] == ACTOR_FORMAT
    assert meta["trained_policy_sha256"] == trained_meta["files"]["policy.pth"]
    with np.load(shipped / "actor.npz", allow_pickle=False) as npz:
        assert npz.files and all(k.startswith("actor.") for k in npz.files)  # no critic, no target
    rng = np.random.default_rng(0)
    obs = rng.normal(size=(50, meta["policy"]["obs_dim"])).astype(np.float32)
    from nsmooth.agents.rl.agent_file import load_policy, read_agent
    from nsmooth.agents.rl.trained import _EvalForward

    for deterministic in (True, False):
        import torch

        acts = []
        for folder in (runs[0].folder(out), shipped):
            torch.manual_seed(5)
            forward = _EvalForward(load_policy(folder, read_agent(folder)[1])).predict
            acts.append(forward(obs, deterministic=deterministic)[0])
        assert np.array_equal(*acts)  # the actor alone acts as the whole policy, sampled or not
    raw = rng.normal(size=(50, meta["policy"]["obs_dim"]))
    compiled = [load_agent(folder).choose(raw) for folder in (runs[0].folder(out), shipped)]
    assert np.array_equal(*compiled)  # and the compiled actor of either folder is the same
    before = {p.name: p.read_bytes() for p in shipped.iterdir()}
    ship(out, dest, runs)
    assert {p.name: p.read_bytes() for p in shipped.iterdir()} == before  # the same run, the same bytes
    with pytest.raises(ValueError, match="no finished recipe run"):  # a mistyped --out
        ship(tmp_path / "typo", dest, runs)
    assert (shipped / "agent.json").is_file()  # ... left the package as it was
    _recipe_agent(runs[1], out, 50, 1)  # s1 is being retrained: no longer finished
    assert ship(out, dest, runs) == [shipped] and not runs[1].folder(dest).exists()
    policy = runs[0].folder(out) / "policy.pth"
    policy.write_bytes(policy.read_bytes() + b"altered")
    with pytest.raises(ValueError, match="SHA-256"):
        ship(out, dest, runs)


def _tune_rl():
    import importlib.util

    spec = importlib.util.spec_from_file_location("tune_rl", ROOT / "benchmarks" / "tune_rl.py")
    tune = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(tune)
    return tune


def test_rl_search_asks_a_trial_a_kill_cut_again_with_its_seed(tmp_path):
    optuna = pytest.importorskip("optuna")
    tune = _tune_rl()
    study = tune.prepare("SAC", "pendulum", tmp_path)
    first = study.ask()
    assert tune.sample(first, "SAC") == tune.yaml_params("SAC", "BLFPendulum-v0")  # enqueued first
    first.set_user_attr("seed", 7)  # ... then the process is killed mid-training
    again = tune.prepare("SAC", "pendulum", tmp_path)
    states = {t.number: t.state for t in again.trials}
    assert states[first.number] == optuna.trial.TrialState.FAIL
    assert sum(t.state == optuna.trial.TrialState.WAITING for t in again.trials) == 1
    retry = again.ask()  # the next trial the search runs: the cut one, same parameters, same seed
    assert tune.sample(retry, "SAC") == first.params and retry.user_attrs["seed"] == 7


def test_the_ppo_search_starts_from_the_shipped_settings_and_keeps_batches_within_a_rollout(tmp_path):
    from nsmooth.agents.rl.config import hyperparams

    optuna = pytest.importorskip("optuna")
    tune = _tune_rl()
    study = tune.prepare("PPO", "pendulum", tmp_path)
    shipped = hyperparams("PPO", "BLFPendulum-v0", action_repeat=10)
    trial = tune.settings(tune.sample(study.ask(), "PPO"))
    assert {k: shipped[k] for k in trial} == trial and "train_freq" not in trial
    sampler = optuna.samplers.RandomSampler(seed=0)
    free = optuna.create_study(sampler=sampler)
    for _ in range(50):  # every point of the space is a valid PPO run: a minibatch fits a rollout
        hp = tune.settings(tune.sample(free.ask(), "PPO"))
        assert hp["batch_size"] <= hp["n_steps"] * shipped["n_envs"]
        assert tune.PPO_LR[0] <= hp["learning_rate"] <= tune.PPO_LR[1]


@pytest.mark.parametrize("algo", ["TQC", "CrossQ"])
def test_the_tqc_and_crossq_trial_trains_exactly_their_shipped_settings(tmp_path, algo):
    """``tune_rl.py --algo TQC --trials 1`` is the trial of the YAML settings (SAC's best), so the
    score it reports is that of what the package ships; CrossQ's space has no τ (no target net)."""
    from nsmooth.agents.rl.config import hyperparams

    pytest.importorskip("optuna")
    tune = _tune_rl()
    params = tune.sample(tune.prepare(algo, "pendulum", tmp_path).ask(), algo)
    shipped = hyperparams(algo, "BLFPendulum-v0", action_repeat=10)
    trial = tune.settings(params)
    assert {k: shipped[k] for k in trial} == trial
    assert ("tau" in params) == ("tau" in shipped) == (algo == "TQC")
    sac = hyperparams("SAC", "BLFPendulum-v0", action_repeat=10)
    assert {k: sac[k] for k in trial if k != "tau"} == {k: v for k, v in trial.items() if k != "tau"}


def test_the_training_envs_take_the_charge_discount():
    """``charge_discount``: unset, the env's default and every recorded run's id kept; a number
    reaches the env; ``"agent"`` is the agent's own γ per plant step; out of range refused."""
    from nsmooth.agents.rl.config import TrainConfig
    from nsmooth.agents.rl.train import make_train_env

    plain = TrainConfig(algo="SAC", action_repeat=10)
    assert plain.charge_discount is None and plain.env_charge == {}
    assert plain.run_id == TrainConfig(algo="SAC", action_repeat=10, charge_discount=None).run_id
    agent = TrainConfig(algo="SAC", action_repeat=10, charge_discount="agent")
    assert agent.env_charge["charge_discount"] == pytest.approx(agent.settings["gamma"] ** 0.1)
    assert agent.run_id != plain.run_id
    env = make_train_env(TrainConfig(algo="SAC", action_repeat=10, charge_discount=0.99))
    assert env.unwrapped._core.charge_discount == 0.99
    with pytest.raises(ValueError, match="charge_discount"):
        TrainConfig(algo="SAC", charge_discount=1.5)


def test_an_equal_search_trial_trains_with_the_discounted_charge_and_scores_on_the_tuning_scenario(tmp_path):
    """The v2 protocol (``tune_rl.py --protocol v2``): its own study folder beside the recorded
    ones, the trial's config discounting the terminal charge at the agent's γ, and a score from the
    tuning scenario's 16 episodes (a mean shaped reward per step: within the reward's range)."""
    pytest.importorskip("optuna")
    tune = _tune_rl()
    assert tune.study_dir(tmp_path, "pendulum", "SAC", "v2").name == "rl2-SAC@100Hz"
    assert tune.study_dir(tmp_path, "pendulum", "SAC").name == "rl-SAC@100Hz"  # the recorded searches
    params = tune.yaml_params("SAC", "BLFPendulum-v0") | {"learning_starts": 1000, "batch_size": 128}
    result = tune.run_trial("SAC", "pendulum", params, 0, 300, tmp_path / "t000", "v2")
    assert -4.01 * 10_000 <= result["score"] <= 2.0 and 0.0 <= result["inside"] <= 1.0
    config = json.loads((tmp_path / "t000" / "config.json").read_text())
    assert config["charge_discount"] == "agent"
