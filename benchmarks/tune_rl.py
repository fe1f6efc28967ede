"""Tune the RL baselines' hyperparameters on the training scenario: a documented optuna search.

    python benchmarks/tune_rl.py --algo SAC [--plant pendulum] [--trials 30] [--jobs 2]
                                 [--timesteps 60000] [--minutes 50] [--out results/tuning]
    python benchmarks/tune_rl.py --algo SAC --report-only     # rewrite the report from the study
    python benchmarks/tune_rl.py --algo PPO --trials 24 --timesteps 200000  # behind ppo_repeat10.yml

What is tuned on: the recipe's training scenario only (:mod:`nsmooth.agents.rl.recipe`: the paper reference
on the nominal plant, the shaped reward, the agent at 100 Hz, i.e. each action held 10 control
periods), trained with seed ``trial number`` (kept when a trial is asked again; below
:data:`~nsmooth_envs.scenarios.TUNING_SEEDS_END`, as every training seed) and scored on the same
scenario. No held-out scenario of the benchmark is looked at.

Objective (maximised): the mean shaped reward per step of one deterministic episode of the paper
scenario after ``--timesteps`` agent steps of training: what the agent is trained to maximise,
as rl-zoo3's ``--optimize`` scores a trial by its evaluation reward. The shaped reward is graded
inside the funnel (the barrier term) and outside it (the distance term), and a fall is charged the
worst step reward for every step left (the env card's ``## Rewards``), so a trial that has not yet
learned to stay inside still tells the sampler which way is better. Each trial also records the
inside share after 2 s and the steady RMS (:func:`nsmooth.agents.rl.train.evaluate_agent`).

Search space (what the recipe's compute leaves free: the update-to-data ratio is capped at 0.25
because the recipe trains 20 off-policy runs of 300 k agent steps on two cores):

* both: ``learning_rate`` ∈ [1e-4, 3e-3] (log), ``gamma`` ∈ {0.95, 0.98, 0.99, 0.995},
  ``batch_size`` ∈ {128, 256, 512}, ``tau`` ∈ {0.005, 0.01, 0.02, 0.05}, ``learning_starts`` ∈
  {1000, 5000, 10000}, update-to-data ratio ∈ {0.125 (``train_freq`` 8), 0.25 (``train_freq`` 4)}
  with one gradient step, hidden layers ∈ {64, 128, 256} × 2;
* SAC: ``ent_coef`` ∈ {auto, auto_0.1, auto_0.01} (automatic tuning from that initial value);
* TQC and CrossQ (sb3-contrib): SAC's space (CrossQ without ``tau``: it has no target network).
  ``--trials 1`` runs only the first trial, the YAML file's settings (SAC's best): the trial
  that says whether either pays over SAC at the same compute;
* TD3: Gaussian exploration ``noise_std`` ∈ {0.05, 0.1, 0.2, 0.3} (action units),
  ``policy_delay`` ∈ {1, 2, 4}, ``target_policy_noise`` ∈ {0.1, 0.2}.
* PPO (:data:`PPO_SPACE`; ``n_envs`` 8 as in the YAML file, so a rollout is 8 × ``n_steps``):
  ``learning_rate`` ∈ [3e-5, 3e-3] (log), ``gamma`` as above, ``n_steps`` ∈ {128, 256, 512,
  1024}, ``batch_size`` ∈ {64, 128, 256, 512}, ``n_epochs`` ∈ {5, 10, 20}, ``gae_lambda`` ∈
  {0.9, 0.95, 0.98}, ``clip_range`` ∈ {0.1, 0.2, 0.3}, ``ent_coef`` ∈ {0, 1e-4, 1e-3, 1e-2},
  hidden layers ∈ {64, 128, 256} × 2. PPO learns per sample more slowly than the off-policy
  agents: its trials take ``--timesteps 200000``.

The search: optuna's TPE sampler (seed: the worker's index), its first trial the YAML file's
current settings (the hand-set starting point); ``--jobs`` workers share one study stored in
an optuna journal file (``study.jsonl``, appended under a lock, so a kill at any moment loses
no finished trial); one search runs per study at a time (a folder lock: a second start exits
naming the first). A trial cut by a kill is marked failed at the next start and asked again
with its parameters and its training seed, so a resumed search runs the same trials.
``--minutes`` bounds a part:
no trial starts after it. The result, ``results/tuning/<plant>/rl-<ALGO>@100Hz.json`` and
``.md`` (atomically written): the command, the space, every trial with its parameters, score,
inside share, RMS and wall time, and the best; the best settings go into
``agents/rl/hyperparams/<algo>_repeat10.yml`` by hand, where ``tests/test_recipe.py`` checks they
match. The trained trial agents stay in ``trials/`` beside the study (git-ignored).
"""

from __future__ import annotations

import argparse
import math
import multiprocessing
import sys
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from nsmooth.agents.rl.recipe import ENV_IDS  # noqa: E402
from nsmooth_envs.files import atomic_write_text, write_json  # noqa: E402

ACTION_REPEAT = 10
PROTOCOLS = {
    "v1": {"prefix": "rl", "charge_discount": None, "score": "paper"},
    "v2": {"prefix": "rl2", "charge_discount": "agent", "score": "tuning"},
}
"""The searches' protocols. ``v1``: the searches behind the YAML files today (results/tuning/<plant>/
rl-<ALGO>@100Hz: the env's full terminal charge, scored on one paper-scenario episode). ``v2``:
every algorithm with the same protocol and budget (``rl2-<ALGO>@100Hz``): the terminal charge
discounted at the agent's own γ (``TrainConfig.charge_discount="agent"``, the setup error of
docs/rl.md#diagnosis fixed in the training configuration) and each trial scored on the
benchmark's tuning scenario (:data:`~nsmooth_envs.scenarios.TUNING`: the nominal plant, the
paper reference, e(0) uniform within 80 % of the funnel, seeds 0-15: no benchmark episode)."""
UTD = {"0.125": (8, 1), "0.25": (4, 1)}
ENTROPY = ("SAC", "TQC", "CrossQ")
"""The algorithms of SAC's family (an entropy coefficient; TQC and CrossQ are tried with SAC's space)."""
PPO_LR = (3e-5, 3e-3)
PPO_SPACE = {
    "learning_rate": f"log-uniform [{PPO_LR[0]:g}, {PPO_LR[1]:g}]",
    "gamma": [0.95, 0.98, 0.99, 0.995],
    "n_steps": [128, 256, 512, 1024],
    "batch_size": [64, 128, 256, 512],
    "n_epochs": [5, 10, 20],
    "gae_lambda": [0.9, 0.95, 0.98],
    "clip_range": [0.1, 0.2, 0.3],
    "ent_coef": [0.0, 1e-4, 1e-3, 1e-2],
    "width": [64, 128, 256],
}
"""PPO's space (rl-zoo3's PPO sampler's parameters but the gradient clip and the value weight)."""
SPACE = {
    "learning_rate": "log-uniform [1e-4, 3e-3]",
    "gamma": [0.95, 0.98, 0.99, 0.995],
    "batch_size": [128, 256, 512],
    "tau": [0.005, 0.01, 0.02, 0.05],
    "learning_starts": [1000, 5000, 10000],
    "utd": list(UTD),
    "width": [64, 128, 256],
    "SAC ent_coef": ["auto", "auto_0.1", "auto_0.01"],
    "TD3 noise_std": [0.05, 0.1, 0.2, 0.3],
    "TD3 policy_delay": [1, 2, 4],
    "TD3 target_policy_noise": [0.1, 0.2],
}


def study_dir(out: Path, plant: str, algo: str, protocol: str = "v1") -> Path:
    """Where the study of ``algo`` on ``plant`` under ``protocol`` (:data:`PROTOCOLS`) lives."""
    return out / plant / f"{PROTOCOLS[protocol]['prefix']}-{algo}@{round(1000 / ACTION_REPEAT)}Hz"


def sample(trial: Any, algo: str) -> dict[str, Any]:
    """The trial's parameters (optuna's names) from the search space."""
    if algo == "PPO":
        params = {"learning_rate": trial.suggest_float("learning_rate", *PPO_LR, log=True)}
        for name, choices in PPO_SPACE.items():
            if name != "learning_rate":
                params[name] = trial.suggest_categorical(name, choices)
        return params
    params = {
        "learning_rate": trial.suggest_float("learning_rate", 1e-4, 3e-3, log=True),
        "gamma": trial.suggest_categorical("gamma", [0.95, 0.98, 0.99, 0.995]),
        "batch_size": trial.suggest_categorical("batch_size", [128, 256, 512]),
    }
    if algo != "CrossQ":  # CrossQ has no target network
        params["tau"] = trial.suggest_categorical("tau", [0.005, 0.01, 0.02, 0.05])
    params |= {
        "learning_starts": trial.suggest_categorical("learning_starts", [1000, 5000, 10000]),
        "utd": trial.suggest_categorical("utd", list(UTD)),
        "width": trial.suggest_categorical("width", [64, 128, 256]),
    }
    if algo in ENTROPY:
        params["ent_coef"] = trial.suggest_categorical("ent_coef", ["auto", "auto_0.1", "auto_0.01"])
    else:
        params["noise_std"] = trial.suggest_categorical("noise_std", [0.05, 0.1, 0.2, 0.3])
        params["policy_delay"] = trial.suggest_categorical("policy_delay", [1, 2, 4])
        params["target_policy_noise"] = trial.suggest_categorical("target_policy_noise", [0.1, 0.2])
    return params


def settings(params: dict[str, Any]) -> dict[str, Any]:
    """The trainer's overrides (:attr:`nsmooth.agents.rl.config.TrainConfig.hyperparams`) of a trial's
    parameters."""
    out = {k: v for k, v in params.items() if k not in ("utd", "width", "noise_std")}
    if "utd" in params:  # (PPO has no replay: no update-to-data ratio)
        out["train_freq"], out["gradient_steps"] = UTD[params["utd"]]
    out["policy_kwargs"] = {"net_arch": [params["width"]] * 2}
    if "noise_std" in params:
        out["action_noise_std"] = float(params["noise_std"])
    return out


def yaml_params(algo: str, env_id: str) -> dict[str, Any]:
    """The YAML file's current settings as the search's parameters (the first trial)."""
    from nsmooth.agents.rl.config import hyperparams

    hp = hyperparams(algo, env_id, ACTION_REPEAT)
    if algo == "PPO":
        return {name: hp[name] for name in PPO_SPACE if name != "width"} | {
            "width": hp["policy_kwargs"]["net_arch"][0]
        }
    utd = {v: k for k, v in UTD.items()}.get((hp["train_freq"], hp["gradient_steps"]))
    params = {
        "learning_rate": hp["learning_rate"],
        "gamma": hp["gamma"],
        "batch_size": hp["batch_size"],
        "learning_starts": hp["learning_starts"],
        "utd": utd,
        "width": hp["policy_kwargs"]["net_arch"][0],
    }
    if "tau" in hp:
        params["tau"] = hp["tau"]
    if algo in ENTROPY:
        params["ent_coef"] = hp.get("ent_coef", "auto")
    else:
        params.update(
            noise_std=hp["action_noise_std"],
            policy_delay=hp.get("policy_delay", 2),
            target_policy_noise=hp.get("target_policy_noise", 0.2),
        )
    return params


def tuning_score(agent: Any, env_id: str) -> tuple[float, float]:
    """The agent on the tuning scenario's episodes (:data:`~nsmooth_envs.scenarios.TUNING`, one
    vector env): the mean shaped reward per step over them (a fall charged its steps left in full,
    the env's default) and the mean share of steps after 2 s inside the funnel (a fall's missing
    steps outside)."""
    import gymnasium as gym
    import numpy as np

    from nsmooth.agents.rl.wrappers import steady_inside_fraction
    from nsmooth_envs import plant_of
    from nsmooth_envs.evaluation import rollout
    from nsmooth_envs.scenarios import TUNING

    plant, n = plant_of(env_id), TUNING.episodes

    def make() -> Any:
        return gym.make_vec(
            env_id, n, vectorization_mode="vector_entry_point", reward_type="shaped", **TUNING.env_kwargs
        )

    venv = make()
    obs, _ = venv.reset(seed=list(TUNING.episode_seeds), options=TUNING.options(plant))
    total, steps, live, state = np.zeros(n), np.zeros(n), np.ones(n, dtype=bool), None
    start = np.ones(n, dtype=bool)
    while live.any():
        action, state = agent.predict(obs, state, start)
        obs, reward, terminated, truncated, _ = venv.step(action)
        total += np.where(live, reward, 0.0)
        steps += live
        live &= ~(terminated | truncated)
        start[:] = False
    venv.close()
    venv = make()
    m = rollout(agent, venv, seed=list(TUNING.episode_seeds), options=TUNING.options(plant), transient=2.0)
    dt, n_steps = float(venv.unwrapped.dt), int(venv.unwrapped.episode_steps)
    inside = [
        steady_inside_fraction({k: v[i : i + 1] for k, v in m.metrics.items()}, n_steps, dt, 2.0)
        for i in range(n)
    ]
    venv.close()
    return float(total.sum() / steps.sum()), float(np.mean(inside))


def run_trial(
    algo: str,
    plant: str,
    params: dict[str, Any],
    seed: int,
    timesteps: int,
    folder: Path,
    protocol: str = "v1",
) -> dict[str, float]:
    """Train one trial and score it (see the module docstring and :data:`PROTOCOLS`)."""
    import gymnasium as gym

    import nsmooth_envs  # noqa: F401  (registers the ids)
    from nsmooth.agents.rl.config import TrainConfig
    from nsmooth.agents.rl.train import evaluate_agent, train
    from nsmooth_envs.evaluation import rollout

    env_id = ENV_IDS[plant]
    config = TrainConfig(
        algo=algo,
        env_id=env_id,
        timesteps=timesteps,
        seed=seed,
        out=str(folder),
        action_repeat=ACTION_REPEAT,
        reward_type="shaped",
        charge_discount=PROTOCOLS[protocol]["charge_discount"],
        hyperparams=settings(params),
        eval_every=0,
        checkpoint_every=0,
        tensorboard=False,
    )
    start = time.perf_counter()
    agent = train(config, overwrite=True)
    wall = time.perf_counter() - start
    if PROTOCOLS[protocol]["score"] == "tuning":
        score, inside = tuning_score(agent, env_id)
        funnel = evaluate_agent(agent, env_id)  # the paper episode too, as the curves show it
        rms = math.hypot(funnel["rms_e_ss_1"], funnel["rms_e_ss_2"]) / math.sqrt(2)
        return {
            "score": score,
            "inside": inside,
            "paper_inside": funnel["inside_fraction_ss"],
            "rms_ss": rms,
            "fell_at_s": funnel["fell_at_s"],
            "wall_s": wall,
        }
    env = gym.wrappers.RecordEpisodeStatistics(gym.make(env_id, reward_type="shaped"))
    rollout(agent, env, seed=0)
    steps = int(env.unwrapped.episode_steps)
    score = float(env.return_queue[-1]) / steps  # a fall is charged its steps left by the env
    funnel = evaluate_agent(agent, env_id)
    rms = math.hypot(funnel["rms_e_ss_1"], funnel["rms_e_ss_2"]) / math.sqrt(2)
    return {
        "score": score,
        "inside": funnel["inside_fraction_ss"],
        "rms_ss": rms,
        "fell_at_s": funnel["fell_at_s"],
        "wall_s": wall,
    }


def _storage(folder: Path) -> Any:
    from optuna.storages import JournalStorage
    from optuna.storages.journal import JournalFileBackend

    folder.mkdir(parents=True, exist_ok=True)
    return JournalStorage(JournalFileBackend(str(folder / "study.jsonl")))


def _worker(
    index: int,
    algo: str,
    plant: str,
    out: str,
    trials: int,
    timesteps: int,
    deadline: float,
    protocol: str = "v1",
) -> None:
    import optuna

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    folder = study_dir(Path(out), plant, algo, protocol)
    study = optuna.load_study(
        study_name=f"{plant}-{algo}",
        storage=_storage(folder),
        sampler=optuna.samplers.TPESampler(seed=index, n_startup_trials=8),
    )

    def objective(trial: optuna.Trial) -> float:
        params = sample(trial, algo)
        seed = int(trial.user_attrs.get("seed", trial.number))  # a trial asked again keeps its seed
        trial.set_user_attr("seed", seed)
        result = run_trial(algo, plant, params, seed, timesteps, folder / "trials" / f"t{seed:03d}", protocol)
        for key, value in result.items():
            trial.set_user_attr(key, None if isinstance(value, float) and math.isnan(value) else value)
        print(
            f"  [{plant} {algo}] trial {trial.number}: score {result['score']:.3f} inside "
            f"{100 * result['inside']:.1f} % rms {result['rms_ss']:.4f} rad ({result['wall_s']:.0f} s)",
            flush=True,
        )
        return result["score"]

    done = optuna.study.MaxTrialsCallback(trials, states=(optuna.trial.TrialState.COMPLETE,))
    while time.time() < deadline and _completed(study) < trials:
        study.optimize(objective, n_trials=1, callbacks=[done])


def _completed(study: Any) -> int:
    import optuna

    return len(study.get_trials(deepcopy=False, states=(optuna.trial.TrialState.COMPLETE,)))


def prepare(algo: str, plant: str, out: Path, protocol: str = "v1") -> Any:
    """Create or load the study; mark trials a kill cut as failed and ask their parameters again;
    enqueue the YAML settings as the first trial of a new study."""
    import optuna

    folder = study_dir(out, plant, algo, protocol)
    study = optuna.create_study(
        study_name=f"{plant}-{algo}", storage=_storage(folder), direction="maximize", load_if_exists=True
    )
    for t in study.get_trials(deepcopy=False, states=(optuna.trial.TrialState.RUNNING,)):
        study.tell(t.number, state=optuna.trial.TrialState.FAIL)
        study.enqueue_trial(
            t.params, user_attrs={"seed": int(t.user_attrs.get("seed", t.number))}, skip_if_exists=False
        )
        print(f"  trial {t.number} was cut by a kill: asked again, with its seed")
    if not study.trials:
        study.enqueue_trial(yaml_params(algo, ENV_IDS[plant]))
    return study


def _num(value: Any, spec: str) -> str:
    """``value`` formatted, or "n/a" (a metric a trial has none of, e.g. the RMS of a fall)."""
    missing = value is None or (isinstance(value, float) and not math.isfinite(value))
    return "n/a" if missing else format(value, spec)


def report(
    algo: str, plant: str, out: Path, command: str, timesteps: int, protocol: str = "v1"
) -> dict[str, Any]:
    """Write ``rl-<ALGO>@100Hz.json`` and ``.md`` from the study; return the JSON's content."""
    import optuna

    folder = study_dir(out, plant, algo, protocol)
    objective = (
        "mean shaped reward per step over the tuning scenario's 16 episodes (maximised); trained with "
        "the terminal charge discounted at the agent's gamma"
        if PROTOCOLS[protocol]["score"] == "tuning"
        else "mean shaped reward per step, one paper-scenario episode (maximised)"
    )
    study = optuna.load_study(study_name=f"{plant}-{algo}", storage=_storage(folder))
    done = [t for t in study.trials if t.state == optuna.trial.TrialState.COMPLETE]
    rows = [{"trial": t.number, "score": t.value, **t.params, **t.user_attrs} for t in done]
    best = max(done, key=lambda t: t.value) if done else None
    data = {
        "command": command,
        "algo": algo,
        "plant": plant,
        "env_id": ENV_IDS[plant],
        "action_repeat": ACTION_REPEAT,
        "timesteps_per_trial": timesteps,
        "protocol": protocol,
        "objective": objective,
        "sampler": "optuna TPE (n_startup_trials 8), first trial the YAML settings",
        "space": PPO_SPACE if algo == "PPO" else SPACE,
        "trials": rows,
        "failed_or_cut": sum(t.state != optuna.trial.TrialState.COMPLETE for t in study.trials),
        "best": None
        if best is None
        else {
            "trial": best.number,
            "score": best.value,
            "params": best.params,
            "settings": settings(best.params),
            **best.user_attrs,
        },
    }
    write_json(folder.with_suffix(".json"), data)
    lines = [
        f"# {algo} at 100 Hz on {plant}: hyperparameter search",
        "",
        f"`{command}`; {len(done)} trials of {timesteps} agent steps each, scored by the "
        + (
            f"{objective} (no benchmark episode); inside: the tuning episodes' mean share of steps "
            "after 2 s inside the funnel."
            if protocol != "v1"
            else "mean shaped reward per step of one paper-scenario episode (the training scenario; no "
            "held-out scenario)."
        ),
        "",
        "| trial | score | inside after 2 s | steady RMS (rad) | wall (s) | parameters |",
        "|---:|---:|---:|---:|---:|---|",
    ]
    for r in sorted(rows, key=lambda r: -r["score"]):
        params = ", ".join(
            f"{k}={r[k]:.3g}" if isinstance(r[k], float) else f"{k}={r[k]}"
            for k in sorted(done[0].params)
            if k in r
        )
        lines.append(
            f"| {r['trial']} | {r['score']:.3f} | {_num(r.get('inside'), '.1%')} | "
            f"{_num(r.get('rms_ss'), '.4f')} | {_num(r.get('wall_s'), '.0f')} | {params} |"
        )
    atomic_write_text(folder.with_suffix(".md"), "\n".join(lines) + "\n")
    return data


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0], formatter_class=argparse.ArgumentDefaultsHelpFormatter
    )
    parser.add_argument(
        "--algo", choices=("PPO", "SAC", "TD3", *ENTROPY[1:]), required=True, help="algorithm to tune"
    )
    parser.add_argument("--plant", choices=tuple(ENV_IDS), default="pendulum", help="training plant")
    parser.add_argument("--trials", type=int, default=30, help="completed trials to reach")
    parser.add_argument("--jobs", type=int, default=2, help="worker processes sharing the study")
    parser.add_argument("--timesteps", type=int, default=60_000, help="agent steps per trial")
    parser.add_argument("--minutes", type=float, default=50.0, help="no trial starts after this")
    parser.add_argument("--out", type=Path, default=ROOT / "results" / "tuning", help="results folder")
    parser.add_argument("--report-only", action="store_true", help="only rewrite the report")
    parser.add_argument(
        "--protocol",
        choices=tuple(PROTOCOLS),
        default="v2",
        help="v2: the equal searches; v1: the recorded ones (PROTOCOLS)",
    )
    args = parser.parse_args(argv)
    command = "python benchmarks/tune_rl.py " + " ".join(
        f"--{k.replace('_', '-')} {v}"
        for k, v in (
            ("algo", args.algo),
            ("plant", args.plant),
            ("trials", args.trials),
            ("timesteps", args.timesteps),
            ("protocol", args.protocol),
        )
    )
    if not args.report_only:
        from nsmooth_envs.files import FolderLock

        # one search per study at a time (a second would take the first's running trials for
        # trials a kill cut): a second start exits naming the first's pid
        folder = study_dir(args.out, args.plant, args.algo, args.protocol)
        folder.mkdir(parents=True, exist_ok=True)
        lock = FolderLock(folder).acquire()
        try:
            prepare(args.algo, args.plant, args.out, args.protocol)
            deadline = time.time() + 60 * args.minutes
            context = multiprocessing.get_context("spawn")  # torch and numba threads: no fork
            work = (args.algo, args.plant, str(args.out), args.trials, args.timesteps, deadline)
            work += (args.protocol,)
            workers = [context.Process(target=_worker, args=(i, *work)) for i in range(args.jobs)]
            for w in workers:
                w.start()
            for w in workers:
                w.join()
        finally:
            lock.release()
    data = report(args.algo, args.plant, args.out, command, args.timesteps, args.protocol)
    best = data["best"]
    print(
        f"{len(data['trials'])} trials; best: "
        + (
            "none"
            if best is None
            else f"trial {best['trial']}, score {best['score']:.3f}, inside {100 * best['inside']:.1f} %, "
            f"settings {best['settings']}"
        )
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
