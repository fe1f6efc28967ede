"""Training: PPO, SAC or TD3 (stable-baselines3), TQC or CrossQ (sb3-contrib) on the nsmooth envs.

``train(TrainConfig(...))`` trains on any registered id through SB3's vector envs, with the
wrapper stack of :mod:`nsmooth.agents.rl.wrappers` (optional residual over a controller and funnel shield,
action repeat, optional adaptive cost penalty, actions rescaled to [−1, 1]), observation
normalisation (``VecNormalize``), periodic evaluation on the paper scenario with the funnel
metrics (:func:`nsmooth_envs.evaluation.rollout`), checkpoints that resume, TensorBoard logs and
SB3's progress bar. The configuration and the hyperparameters are :mod:`nsmooth.agents.rl.config`; the
trained agent's folder and its loader (no pickle) are :mod:`nsmooth.agents.rl.trained`.

A run's folder ``out/``:

* ``config.json``: written first; the folder now holds this run (another run refuses it unless
  ``overwrite``);
* ``curve.csv``: one row per evaluation, rewritten atomically; on resume cut back to the
  checkpoint's step, so no row is ever duplicated;
* ``checkpoints/step_<N>/``: at the first rollout boundary (SB3's ``on_rollout_start``: the
  previous update done, the next rollout not begun) after every ``checkpoint_every`` agent
  steps, at the end, at a ``deadline`` and on Ctrl-C (at the next boundary; a second Ctrl-C stops
  at once, without one): SB3's ``model.zip``, the replay buffer (off-policy), ``obs_stats.npz``,
  ``run.json`` (the run id, the step, the penalty multiplier, the wall time) and, for plain RL,
  ``resume_state.npz`` / ``.json`` (the training envs' state and the random generators:
  :func:`~nsmooth.agents.rl.checkpoints.resume_state`), each folder renamed into place complete; the newest
  ``keep_checkpoints`` (2) are kept. ``resume`` continues the newest one of the same run
  (:attr:`TrainConfig.run_id`) and refuses a missing checkpoint or another run's. With a resume
  state the continued run is bitwise the uninterrupted one (``tests/test_agents.py``); a residual
  or cost-penalty run (a wrapper stack with a controller inside, no snapshot) continues from the
  checkpoint's model, buffer and statistics with new episodes. SB3's checkpoint files are
  pickles: resume only runs you made; evaluation never reads them;
* ``agent.json``, ``policy.pth``, ``obs_stats.npz``: the trained agent
(:func:`nsmooth.agents.rl.trained.load_agent`);
* ``tb/``: TensorBoard;
* ``.nsmooth.lock``: held while a process trains into the folder (a second one is refused at once).

Every file is written atomically (:mod:`nsmooth_envs.files`).
"""

from __future__ import annotations

import contextlib
import importlib
import json
import math
import shutil
import signal
import sys
import threading
import time
from collections.abc import Iterator, Sequence
from dataclasses import asdict
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from nsmooth.agents.rl.actor import Actor, supports
from nsmooth.agents.rl.agent_file import ObsStats, policy_spec, write_agent
from nsmooth.agents.rl.checkpoints import (
    CURVE_HEADER,
    RUN_FILES,
    Curve,
    RunState,
    check_out,
    read_run,
    restore_resume_state,
    save_checkpoint,
    tracking_venv,
    unstarted_run,
)
from nsmooth.agents.rl.config import ALGORITHMS, ALGOS, TrainConfig, residual_base
from nsmooth.agents.rl.trained import TrainedAgent, load_agent
from nsmooth.agents.rl.wrappers import ActionRepeat, CostPenalty, ResidualAction, steady_inside_fraction
from nsmooth.controllers.base import NominalPlant
from nsmooth_envs.evaluation import rollout
from nsmooth_envs.files import FolderLock, write_json

__all__ = [
    "ALGOS",
    "TrainConfig",
    "train",
    "train_run",
    "load_agent",
    "TrainedAgent",
    "make_train_env",
    "make_vec_train_env",
    "evaluate_agent",
    "evaluated_agent",
    "CURVE_HEADER",
]


def make_train_env(config: TrainConfig, lam: float = 0.0) -> gym.Env:
    """One training env: the registered id with the config's randomization, then the wrappers."""
    env = gym.make(
        config.env_id,
        reference=config.reference,
        param_spread=config.param_spread,
        episode_seconds=config.episode_seconds,
        reward_type=config.reward_type,
        **config.env_charge,
    )
    u_max = env.unwrapped.nominal_params.torque_limit
    if config.residual is not None:
        env = ResidualAction(
            env, residual_base(config.residual, env), config.residual_scale * u_max, config.shield_xi
        )
    if config.action_repeat > 1:
        env = ActionRepeat(env, config.action_repeat)
    if config.cost_penalty:
        env = CostPenalty(env, lam)
    return gym.wrappers.RescaleAction(env, -1.0, 1.0)


def make_vec_train_env(config: TrainConfig, n_envs: int) -> Any:
    """The SB3 vec env of ``n_envs`` training envs, seeded with ``config.seed + k``.

    Plain RL gets :class:`nsmooth.agents.rl.vec_env.TrackingVecEnv` (one kernel call per agent step for all
    envs, bitwise the wrapper stack); a residual controller or the cost penalty gets
    ``make_vec_env`` over :func:`make_train_env`.
    """
    if config.residual is None and not config.cost_penalty:
        from nsmooth.agents.rl.vec_env import TrackingVecEnv

        venv = TrackingVecEnv(
            config.env_id,
            n_envs,
            config.action_repeat,
            reference=config.reference,
            param_spread=config.param_spread,
            episode_seconds=config.episode_seconds,
            reward_type=config.reward_type,
            **config.env_charge,
        )
        venv.seed(config.seed)
        return venv
    from stable_baselines3.common.env_util import make_vec_env

    return make_vec_env(lambda: make_train_env(config), n_envs=n_envs, seed=config.seed)


def _sb3() -> Any:
    try:
        import stable_baselines3 as sb3
    except ImportError as exc:  # pragma: no cover - the rl extra is missing
        raise ImportError("training needs the rl extra: pip install -e '.[rl]'") from exc
    return sb3


def algorithm_class(algo: str) -> Any:
    """The SB3 / sb3-contrib class of ``algo`` (:data:`nsmooth.agents.rl.config.ALGORITHMS`)."""
    _sb3()
    try:
        package = importlib.import_module(ALGORITHMS[algo].package)
    except ImportError as exc:  # pragma: no cover - sb3-contrib is in the rl extra
        raise ImportError(f"{algo} needs {ALGORITHMS[algo].package}: pip install -e '.[rl]'") from exc
    return getattr(package, algo)


def _build_model(config: TrainConfig, venv: Any, log_dir: str | None) -> Any:
    import torch

    settings = dict(config.settings)
    settings.pop("n_envs", None)
    noise_std = settings.pop("action_noise_std", None)
    if noise_std is not None:
        from stable_baselines3.common.noise import NormalActionNoise

        settings["action_noise"] = NormalActionNoise(np.zeros(2), noise_std * np.ones(2))
    policy_kwargs = dict(settings.pop("policy_kwargs", {}))
    if isinstance(policy_kwargs.get("activation_fn"), str):  # the YAML names it
        policy_kwargs["activation_fn"] = getattr(torch.nn, policy_kwargs["activation_fn"])
    cls = algorithm_class(config.algo)
    return cls(
        "MlpPolicy",
        venv,
        seed=config.seed,
        verbose=0,
        tensorboard_log=log_dir,
        device="cpu",
        policy_kwargs=policy_kwargs,
        **settings,
    )


def evaluated_agent(
    model: Any, config: TrainConfig, plant: NominalPlant, stats: ObsStats | None
) -> TrainedAgent:
    """The SB3 ``model`` being trained as the agent its folder will load
    (:func:`~nsmooth.agents.rl.trained.load_agent`): its actor as it is now, compiled
    (:class:`~nsmooth.agents.rl.actor.Actor`), so that what training records is what a loaded agent
    does, bitwise; the model's own ``predict`` for an actor the kernel does not cover."""
    spec = policy_spec(model.policy, config.algo)
    actor = Actor.from_policy(model.policy, spec, stats) if supports(spec) else None
    return TrainedAgent(model, config, plant, stats, actor=actor)


def evaluate_agent(
    agent: TrainedAgent, env_id: str, seed: int = 0, transient: float = 2.0
) -> dict[str, float]:
    """Paper-scenario episode at the plant rate; the funnel metrics that the curves plot.

    ``inside_fraction_ss``: the share of the episode's steps after ``transient`` seconds spent
    inside the funnel, the steps a fallen episode did not live counted outside (so a fall never
    reads better than a working agent); ``fell_at_s``: when it fell (NaN: it did not).
    """
    env = gym.make(env_id)
    m = rollout(agent, env, seed=seed, transient=transient).metrics
    dt, n_steps = float(env.unwrapped.dt), int(env.unwrapped.episode_steps)
    inside = steady_inside_fraction(m, n_steps, dt, transient)
    vf_ss = float(m["violation_fraction_ss"][0])
    failed = bool(m["failed"][0])
    return {
        "violation_fraction": float(m["violation_fraction"][0]),
        "violation_fraction_ss": vf_ss,
        "inside_fraction_ss": inside,
        "rms_e_ss_1": float(m["rms_e_ss"][0, 0]),
        "rms_e_ss_2": float(m["rms_e_ss"][0, 1]),
        "failed": failed,
        "seconds": float(m["seconds"][0]),
        "fell_at_s": float(m["seconds"][0]) if failed else math.nan,
    }


def _resume(config: TrainConfig, checkpoint: Path, venv: Any, log_dir: str | None) -> tuple[Any, RunState]:
    from stable_baselines3.common.vec_env import VecNormalize

    run = read_run(checkpoint)
    if config.normalize_obs:
        venv = VecNormalize(venv, norm_obs=True, norm_reward=False)
        if not (checkpoint / "obs_stats.npz").is_file():
            raise FileNotFoundError(
                f"{checkpoint / 'obs_stats.npz'}: missing (the run normalises observations)"
            )
        ObsStats.read(checkpoint / "obs_stats.npz", size=venv.observation_space.shape[0]).apply_to(venv)
    # with a resume state the envs continue where they were (SB3 keeps the model's last
    # observation instead of resetting); without one, every env starts a new episode
    exact = tracking_venv(venv) is not None and (checkpoint / "resume_state.npz").is_file()
    model = algorithm_class(config.algo).load(
        checkpoint / "model.zip", env=venv, device="cpu", tensorboard_log=log_dir, force_reset=not exact
    )
    if model.num_timesteps != int(run["step"]):
        raise ValueError(
            f"{checkpoint}: model.zip is at step {model.num_timesteps}, run.json says {run['step']}"
        )
    buffer = checkpoint / "replay_buffer.pkl"
    if buffer.exists() and hasattr(model, "load_replay_buffer"):
        model.load_replay_buffer(buffer)
    if exact:
        restore_resume_state(model, checkpoint)  # last: loading seeds the generators
    return model, RunState(int(run["step"]), float(run.get("lam", 0.0)), float(run.get("wall_s", 0.0)))


class _Stopped(Exception):
    """Raised at a rollout boundary, after that boundary's checkpoint, to stop a run there (a
    deadline or Ctrl-C)."""


def _progress_callback(
    model: Any,
    config: TrainConfig,
    plant: NominalPlant,
    curve: Curve,
    start: RunState,
    deadline: float | None = None,
) -> Any:
    """The SB3 callback of ``model``'s run: cost-penalty multiplier, evaluations into ``curve``,
    checkpoints at rollout boundaries, the stop at a ``deadline`` (``time.time()``) or after
    Ctrl-C (``interrupted``); its ``state()`` is where the run is."""
    from stable_baselines3.common.callbacks import BaseCallback

    class Progress(BaseCallback):
        def __init__(self) -> None:
            super().__init__()
            self.lam, self.t0 = start.lam, time.perf_counter()
            self.eval_bucket = start.step // config.eval_every if config.eval_every and start.step else -1
            every = config.checkpoint_every
            self.ckpt_bucket = start.step // every if every else 0
            self.interrupted = False

        def state(self) -> RunState:
            return RunState(model.num_timesteps, self.lam, start.wall_s + time.perf_counter() - self.t0)

        def _on_training_start(self) -> None:
            if config.cost_penalty:
                self.training_env.env_method("set_wrapper_attr", "lam", self.lam)

        def _on_rollout_start(self) -> None:
            # The one point of SB3's loop where a checkpoint holds the whole run: the last update
            # is done, the replay buffer holds every step taken, no rollout is half collected.
            n, every = model.num_timesteps, config.checkpoint_every
            due = bool(every) and n // every != self.ckpt_bucket
            stop = self.interrupted or (deadline is not None and time.time() >= deadline)
            if due:
                self.ckpt_bucket = n // every
            if due or stop:
                save_checkpoint(model, config.out, config, self.state())
            if stop:
                raise _Stopped

        def _on_step(self) -> bool:
            n = self.num_timesteps
            if config.cost_penalty:
                costs = [info.get("cost", 0.0) for info in self.locals.get("infos", [])]
                if costs:
                    excess = np.mean(costs) - config.cost_limit
                    self.lam = max(0.0, self.lam + config.penalty_lr * 1e-3 * excess)
                    self.training_env.env_method("set_wrapper_attr", "lam", self.lam)
            if config.eval_every and n // config.eval_every != self.eval_bucket:
                self.eval_bucket = n // config.eval_every
                agent = evaluated_agent(model, config, plant, _stats(model))
                m = evaluate_agent(agent, config.env_id)
                for k, v in m.items():
                    self.logger.record(f"funnel/{k}", float(v))
                curve.add(
                    [
                        n,
                        round(self.state().wall_s, 2),
                        m["violation_fraction"],
                        m["violation_fraction_ss"],
                        m["inside_fraction_ss"],
                        m["rms_e_ss_1"],
                        m["rms_e_ss_2"],
                        m["failed"],
                        self.lam,
                    ]
                )
            return True

    return Progress()


def _stats(model: Any) -> ObsStats | None:
    venv = model.get_vec_normalize_env()
    return ObsStats.from_vec_normalize(venv) if venv is not None else None


def _log_dir(config: TrainConfig) -> str | None:
    if not config.tensorboard:
        return None
    try:
        import tensorboard  # noqa: F401
    except ImportError:
        return None
    return str(Path(config.out) / "tb")


def _start(config: TrainConfig, checkpoint: Path | None, overwrite: bool) -> tuple[Any, RunState]:
    """Prepare the folder and the model: a fresh one, or the checkpoint's."""
    from stable_baselines3.common.vec_env import VecNormalize

    out = Path(config.out)
    if overwrite:
        for name in RUN_FILES:
            target = out / name
            if target.is_dir():
                shutil.rmtree(target)
            else:
                target.unlink(missing_ok=True)
    (out / "checkpoints").mkdir(parents=True, exist_ok=True)
    for partial in [*(out / "checkpoints").glob(".partial-*"), *(out / "checkpoints").glob(".stale-*")]:
        shutil.rmtree(partial, ignore_errors=True)  # an interrupted checkpoint write or removal
    write_json(out / "config.json", asdict(config))
    venv = make_vec_train_env(config, int(config.settings.get("n_envs", 1)))
    if checkpoint is not None:
        return _resume(config, checkpoint, venv, _log_dir(config))
    if config.normalize_obs:
        venv = VecNormalize(venv, norm_obs=True, norm_reward=False)
    return _build_model(config, venv, _log_dir(config)), RunState()


@contextlib.contextmanager
def _stop_at_boundary_on_ctrl_c(progress: Any) -> Iterator[None]:
    """While training: the first Ctrl-C (SIGINT) asks the run to stop at its next rollout
    boundary with a checkpoint; a second one interrupts at once (Python's default). Only in the
    main thread (signal handlers live there); elsewhere Ctrl-C interrupts at once."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def first(signum: int, frame: Any) -> None:
        progress.interrupted = True
        signal.signal(signal.SIGINT, signal.default_int_handler)
        print(
            "Ctrl-C: stopping at the next rollout boundary, with a checkpoint (Ctrl-C again: at "
            "once, without one)",
            file=sys.stderr,
            flush=True,
        )

    previous = signal.signal(signal.SIGINT, first)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


def train(
    config: TrainConfig,
    resume: bool = False,
    overwrite: bool = False,
    callbacks: Sequence[Any] = (),
    deadline: float | None = None,
) -> TrainedAgent:
    """Train one run into ``config.out`` (see the module docstring) and return the trained agent.

    :param resume: continue the newest checkpoint of this same run (an error if there is none;
        this run killed before its first checkpoint starts again, with or without ``resume``)
    :param overwrite: replace the run the folder holds (without it, such a folder is refused)
    :param callbacks: more SB3 callbacks, called after the run's own on every step (one that
        stops the run stops it where it is: no checkpoint is written there, ``resume`` continues
        from the last one)
    :param deadline: ``time.time()`` at which to stop, at the next rollout boundary, with a
        checkpoint (the agent's files are written; ``resume`` continues)
    :raises KeyboardInterrupt: on Ctrl-C, after the checkpoint of the next rollout boundary
        (``resume`` continues from it); at a second Ctrl-C at once, without one
    :raises nsmooth_envs.files.FolderBusyError: another process is training into ``config.out``
        (the folder is locked for the whole run; nothing is written)
    """
    with FolderLock(config.out):
        return _train_locked(config, resume, overwrite, callbacks, deadline)


def _train_locked(
    config: TrainConfig, resume: bool, overwrite: bool, callbacks: Sequence[Any], deadline: float | None
) -> TrainedAgent:
    checkpoint = check_out(config, resume, overwrite)
    restart = checkpoint is None and unstarted_run(config)  # killed before its first checkpoint
    _sb3()
    import torch

    # Small MLPs gain nothing from intra-op threads; on a shared 2-core machine they only contend
    # with the env and with other runs.
    torch.set_num_threads(1)
    from stable_baselines3.common.callbacks import CallbackList

    model, start = _start(config, checkpoint, overwrite or restart)
    if _log_dir(config) is None:
        # Without TensorBoard SB3 would configure a logger folder of its own, an empty
        # $TMPDIR/SB3-<time>/ left behind by every run; the run's records are its own files.
        from stable_baselines3.common.logger import Logger

        model.set_logger(Logger(folder=None, output_formats=[]))
    plant = NominalPlant.from_env(gym.make(config.env_id))
    curve = Curve(Path(config.out) / "curve.csv", upto=start.step if checkpoint is not None else None)
    progress = _progress_callback(model, config, plant, curve, start, deadline)
    stopped = False
    with _stop_at_boundary_on_ctrl_c(progress):
        try:
            if config.timesteps > start.step:
                model.learn(
                    config.timesteps - start.step,
                    callback=CallbackList([progress, *callbacks]),
                    progress_bar=config.progress_bar,
                    reset_num_timesteps=checkpoint is None,
                    tb_log_name=config.algo,
                )
        except _Stopped:
            stopped = True  # at a boundary, its checkpoint written
    if stopped and progress.interrupted:  # (a Ctrl-C after the last boundary lets the run finish)
        raise KeyboardInterrupt
    state = progress.state()
    if model.num_timesteps >= config.timesteps:  # SB3's loop ends at a boundary: the last checkpoint
        save_checkpoint(model, config.out, config, state)
    stats = _stats(model)
    agent = evaluated_agent(model, config, plant, stats)
    final = evaluate_agent(agent, config.env_id)
    write_agent(
        config.out,
        model.policy,
        config,
        stats,
        {"final": final, "train_seconds": state.wall_s, "steps_done": model.num_timesteps},
    )
    return agent


def train_run(config: TrainConfig, resume: bool = False, overwrite: bool = False) -> dict[str, Any]:
    """Train one run and return its ``agent.json`` summary (picklable: for joblib / Ray workers)."""
    train(config, resume=resume, overwrite=overwrite)
    return json.loads((Path(config.out) / "agent.json").read_text())
