"""RL baselines (stable-baselines3) on the nsmooth envs, and trained agents as ``predict`` policies.

``train(TrainConfig(...))`` trains PPO, SAC or TD3 on any registered id through SB3's vector
envs, with the wrapper stack of :mod:`agents.wrappers` (optional residual over a controller and
funnel shield, action repeat, optional Lagrangian cost penalty, actions rescaled to [−1, 1]),
observation normalisation (``VecNormalize``), periodic evaluation on the paper scenario with the
funnel metrics (:func:`nsmooth_envs.evaluation.rollout`), checkpoints that resume, TensorBoard
logs and SB3's progress bar. ``load_agent(dir)`` gives a :class:`TrainedAgent`: a policy on the
raw 1 kHz env (it holds each action for ``action_repeat`` steps, normalises the observation with
the training statistics and rescales the action), so ``nsmooth evaluate`` and ``nsmooth compare``
run it beside the controllers.

Hyperparameters live in :data:`HYPERPARAMS`, one entry per algorithm (per plant where they
differ), not in the code below.
"""

from __future__ import annotations

import csv
import json
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

import controllers
import nsmooth_envs
from controllers.base import ArrayState, NominalPlant, StatefulPolicy
from nsmooth_envs.evaluation import rollout
from nsmooth_envs.funnel import xi

from .wrappers import ActionRepeat, LagrangianPenalty, ResidualAction

__all__ = ["TrainConfig", "HYPERPARAMS", "train", "load_agent", "TrainedAgent", "make_train_env",
           "make_vec_train_env"]

ALGOS = ("PPO", "SAC", "TD3")

HYPERPARAMS: dict[str, dict[str, Any]] = {
    "PPO": {"n_envs": 8, "n_steps": 512, "batch_size": 256, "n_epochs": 10, "learning_rate": 3e-4,
            "gamma": 0.99, "gae_lambda": 0.95, "clip_range": 0.2, "ent_coef": 0.0,
            "policy_kwargs": {"net_arch": [64, 64]}},
    "SAC": {"n_envs": 1, "learning_rate": 3e-4, "buffer_size": 200_000, "batch_size": 256,
            "learning_starts": 2_000, "gamma": 0.99, "tau": 0.005, "train_freq": 1,
            "policy_kwargs": {"net_arch": [128, 128]}},
    "TD3": {"n_envs": 1, "learning_rate": 1e-3, "buffer_size": 200_000, "batch_size": 256,
            "learning_starts": 2_000, "gamma": 0.99, "tau": 0.005, "train_freq": 1,
            "action_noise_std": 0.1, "policy_kwargs": {"net_arch": [128, 128]}},
}
"""Per-algorithm SB3 settings (``n_envs``: parallel training envs; ``action_noise_std``: TD3's
Gaussian exploration noise, in the [−1, 1] action units). The same for both plants."""


@dataclass(frozen=True)
class TrainConfig:
    """One training run.

    :param algo: ``"PPO"``, ``"SAC"`` or ``"TD3"``
    :param env_id: a registered id (``"BLFPendulum-v0"``)
    :param timesteps: agent steps (each ``action_repeat`` plant steps)
    :param seed: seed of the model and the training envs
    :param out: output folder (model, normalisation statistics, config, curves, checkpoints, logs)
    :param action_repeat: plant steps per agent step (10: 100 Hz on the 1 kHz plant)
    :param normalize_obs: ``VecNormalize`` on observations
    :param reference: training reference (``"paper"``, ``"multisine"``, ``"smooth_random"``)
    :param param_spread: training plant randomization (``param_spread`` of the env)
    :param episode_seconds: training episode length, s
    :param residual: controller name the agent's torque is added to (``None``: plain RL)
    :param residual_scale: bound of the residual torque as a fraction of the torque limit
    :param shield_xi: with ``residual``: drop the residual while ξ exceeds this
    :param lagrangian: penalise ``info["cost"]`` with a multiplier adapted to ``cost_limit``
    :param cost_limit: allowed mean cost per agent step (Lagrangian)
    :param lagrangian_lr: multiplier step per rollout / evaluation
    :param eval_every: evaluate on the paper scenario every this many agent steps (0: never)
    :param checkpoint_every: save a checkpoint every this many agent steps (0: never)
    :param hyperparams: overrides of :data:`HYPERPARAMS` for this run
    :param progress_bar: SB3's progress bar (needs ``tqdm`` and ``rich``)
    :param tensorboard: write TensorBoard logs (needs ``tensorboard``)
    """

    algo: str
    env_id: str = "BLFPendulum-v0"
    timesteps: int = 200_000
    seed: int = 0
    out: str = "results/rl/run"
    action_repeat: int = 10
    normalize_obs: bool = True
    reference: str = "paper"
    param_spread: float = 0.0
    episode_seconds: float = 10.0
    residual: str | None = None
    residual_scale: float = 0.2
    shield_xi: float | None = None
    lagrangian: bool = False
    cost_limit: float = 0.0
    lagrangian_lr: float = 0.05
    eval_every: int = 10_000
    checkpoint_every: int = 50_000
    hyperparams: dict[str, Any] = field(default_factory=dict)
    progress_bar: bool = False
    tensorboard: bool = True

    def __post_init__(self) -> None:
        if self.algo not in ALGOS:
            raise ValueError(f"unknown algorithm {self.algo!r}; available: {', '.join(ALGOS)}")
        if self.env_id not in nsmooth_envs.ENV_IDS:
            raise ValueError(f"unknown env id {self.env_id!r}; available: {', '.join(nsmooth_envs.ENV_IDS)}")
        if self.timesteps < 1 or self.action_repeat < 1:
            raise ValueError("timesteps and action_repeat must be >= 1")
        if self.residual is not None and self.residual not in controllers.available():
            raise ValueError(f"unknown residual controller {self.residual!r}; available: "
                             f"{', '.join(controllers.available())}")  # fmt: skip

    @property
    def settings(self) -> dict[str, Any]:
        return {**HYPERPARAMS[self.algo], **self.hyperparams}


def make_train_env(config: TrainConfig, lam: float = 0.0) -> gym.Env:
    """One training env: the registered id with the config's randomization, then the wrappers."""
    env = gym.make(config.env_id, reference=config.reference, param_spread=config.param_spread,
                   episode_seconds=config.episode_seconds)  # fmt: skip
    u_max = env.unwrapped.nominal_params.torque_limit
    if config.residual is not None:
        env = ResidualAction(env, controllers.make(config.residual, env),
                             config.residual_scale * u_max, config.shield_xi)  # fmt: skip
    env = ActionRepeat(env, config.action_repeat)
    if config.lagrangian:
        env = LagrangianPenalty(env, lam)
    return gym.wrappers.RescaleAction(env, -1.0, 1.0)


def make_vec_train_env(config: TrainConfig, n_envs: int) -> Any:
    """The SB3 vec env of ``n_envs`` training envs, seeded with ``config.seed + k``.

    Plain RL gets :class:`agents.vec_env.TrackingVecEnv` (one kernel call per agent step for all
    envs, bitwise the wrapper stack); a residual controller or the Lagrangian penalty gets
    ``make_vec_env`` over :func:`make_train_env`.
    """
    if config.residual is None and not config.lagrangian:
        from .vec_env import TrackingVecEnv

        venv = TrackingVecEnv(config.env_id, n_envs, config.action_repeat, reference=config.reference,
                              param_spread=config.param_spread,
                              episode_seconds=config.episode_seconds)  # fmt: skip
        venv.seed(config.seed)
        return venv
    from stable_baselines3.common.env_util import make_vec_env

    return make_vec_env(lambda: make_train_env(config), n_envs=n_envs, seed=config.seed)


class _AgentState(ArrayState):
    ARRAYS = ("action", "count")

    def __init__(self, n: int) -> None:
        self.action = np.zeros((n, 2))
        self.count = np.zeros(n, dtype=np.int64)


class TrainedAgent(StatefulPolicy):
    """A trained SB3 model as a policy on the raw env (plant rate), like the controllers.

    :param model: the SB3 model
    :param config: its :class:`TrainConfig`
    :param plant: the env's nominal plant
    :param obs_stats: ``(mean, var, clip, epsilon)`` of the training ``VecNormalize`` or ``None``
    """

    def __init__(self, model: Any, config: TrainConfig, plant: NominalPlant,
                 obs_stats: tuple | None = None, name: str | None = None) -> None:  # fmt: skip
        super().__init__(plant, name or f"{config.algo}-s{config.seed}")
        self.model, self.config, self.obs_stats = model, config, obs_stats
        self.control_rate_hz = 1.0 / (plant.dt * config.action_repeat)
        self.residual = controllers.make(config.residual, plant) if config.residual else None
        u_max = plant.torque_limit
        self._scale = config.residual_scale * u_max if self.residual is not None else u_max
        names = plant.obs_names  # e, upper, lower per joint: the shield's ξ from the observation
        self._funnel_cols = [[names.index(f"{f}_{i}") for i in range(2)] for f in ("e", "upper", "lower")]

    def initial_state(self, n: int) -> ArrayState:
        return _AgentState(n)

    def save(self, path: Any, state: Any = None) -> Any:
        raise TypeError(f"{self.name}: a trained agent is its training folder; load it with "
                        "agents.train.load_agent(folder)")  # fmt: skip

    def _normalise(self, obs: np.ndarray) -> np.ndarray:
        if self.obs_stats is None:
            return obs
        mean, var, clip, eps = self.obs_stats
        return np.clip((obs - mean) / np.sqrt(var + eps), -clip, clip)

    def _compute(self, obs: np.ndarray, state: Any, reset: np.ndarray) -> np.ndarray:
        state.count[reset] = 0
        due = state.count % self.config.action_repeat == 0
        if due.any():
            action, _ = self.model.predict(self._normalise(obs[due]).astype(np.float32), deterministic=True)
            state.action[due] = np.clip(np.asarray(action, np.float64).reshape(-1, 2), -1.0, 1.0)
        state.count += 1
        torque = state.action * self._scale
        if self.residual is not None:
            base, _ = self.residual.predict(obs, episode_start=reset)
            residual = torque
            if self.config.shield_xi is not None:
                e, upper, lower = (obs[:, c] for c in self._funnel_cols)
                ratio = xi(e, upper, lower)
                residual = np.where(ratio.max(axis=1, keepdims=True) > self.config.shield_xi, 0.0, residual)
            torque = base + residual
        return np.clip(torque, -self.plant.torque_limit, self.plant.torque_limit)


def _sb3():
    try:
        import stable_baselines3 as sb3
    except ImportError as exc:  # pragma: no cover - the rl extra is missing
        raise ImportError("training needs the rl extra: pip install -e '.[rl]'") from exc
    return sb3


def _build_model(config: TrainConfig, venv: Any, log_dir: str | None) -> Any:
    sb3 = _sb3()
    settings = dict(config.settings)
    settings.pop("n_envs", None)
    noise_std = settings.pop("action_noise_std", None)
    if noise_std is not None:
        from stable_baselines3.common.noise import NormalActionNoise

        settings["action_noise"] = NormalActionNoise(np.zeros(2), noise_std * np.ones(2))
    cls = getattr(sb3, config.algo)
    return cls("MlpPolicy", venv, seed=config.seed, verbose=0, tensorboard_log=log_dir, device="cpu",
               **settings)  # fmt: skip


def _obs_stats(venv: Any) -> tuple | None:
    from stable_baselines3.common.vec_env import VecNormalize

    if isinstance(venv, VecNormalize):
        return (venv.obs_rms.mean.copy(), venv.obs_rms.var.copy(), venv.clip_obs, venv.epsilon)
    return None


def evaluate_agent(agent: TrainedAgent, env_id: str, seed: int = 0) -> dict[str, float]:
    """Paper-scenario episode at the plant rate; the funnel metrics that the curves plot."""
    env = gym.make(env_id)
    m = rollout(agent, env, seed=seed).metrics
    return {"violation_fraction": float(m["violation_fraction"][0]),
            "violation_fraction_ss": float(m["violation_fraction_ss"][0]),
            "rms_e_ss_1": float(m["rms_e_ss"][0, 0]), "rms_e_ss_2": float(m["rms_e_ss"][0, 1]),
            "failed": bool(m["failed"][0]), "seconds": float(m["seconds"][0])}  # fmt: skip


def train(config: TrainConfig, resume: bool = False) -> TrainedAgent:
    """Train (or resume) one run; writes ``out/``: ``model.zip``, ``vecnormalize.pkl``,
    ``agent.json`` (config + final metrics), ``curve.csv`` (evaluations), ``checkpoints/``,
    ``tb/`` (TensorBoard). Returns the trained agent."""
    sb3 = _sb3()
    import torch

    # Small MLPs gain nothing from intra-op threads; on a shared 2-core machine they only contend
    # with the env and with other runs.
    torch.set_num_threads(1)
    from stable_baselines3.common.callbacks import BaseCallback, CallbackList, CheckpointCallback
    from stable_baselines3.common.vec_env import VecNormalize

    out = Path(config.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "config.json").write_text(json.dumps(asdict(config), indent=1))
    n_envs = int(config.settings.get("n_envs", 1))
    venv = make_vec_train_env(config, n_envs)
    checkpoints = sorted((out / "checkpoints").glob("model_*_steps.zip"),
                         key=lambda p: int(p.stem.split("_")[-2]))  # fmt: skip
    last = checkpoints[-1].stem.split("_")[-2] if resume and checkpoints else None
    if config.normalize_obs:
        stats = out / "checkpoints" / f"model_vecnormalize_{last}_steps.pkl"
        if last is not None and stats.exists():
            venv = VecNormalize.load(str(stats), venv)
        else:
            venv = VecNormalize(venv, norm_obs=True, norm_reward=False)
    log_dir = None
    if config.tensorboard:
        try:
            import tensorboard  # noqa: F401

            log_dir = str(out / "tb")
        except ImportError:
            log_dir = None
    if resume and checkpoints:
        model = getattr(sb3, config.algo).load(checkpoints[-1], env=venv, device="cpu",
                                               tensorboard_log=log_dir)  # fmt: skip
        buffer = checkpoints[-1].with_name(f"model_replay_buffer_{last}_steps.pkl")
        if buffer.exists() and hasattr(model, "load_replay_buffer"):
            model.load_replay_buffer(buffer)
    else:
        model = _build_model(config, venv, log_dir)
    plant = NominalPlant.from_env(gym.make(config.env_id))
    curve_path = out / "curve.csv"
    if not (resume and curve_path.exists()):
        curve_path.write_text("timesteps,wall_s,violation_fraction,violation_fraction_ss,rms_e_ss_1,"
                              "rms_e_ss_2,failed,lagrange\n")  # fmt: skip
    started = time.perf_counter()

    class Evaluate(BaseCallback):
        """Paper-scenario funnel metrics every ``eval_every`` steps; Lagrange multiplier update."""

        def __init__(self) -> None:
            super().__init__()
            self.lam, self.last = 0.0, -1

        def _on_step(self) -> bool:
            if config.lagrangian:
                costs = [info.get("cost", 0.0) for info in self.locals.get("infos", [])]
                if costs:
                    excess = np.mean(costs) - config.cost_limit
                    self.lam = max(0.0, self.lam + config.lagrangian_lr * 1e-3 * excess)
                    self.training_env.env_method("set_wrapper_attr", "lam", self.lam)
            due = config.eval_every and self.num_timesteps // config.eval_every != self.last
            if due:
                self.last = self.num_timesteps // config.eval_every
                agent = TrainedAgent(self.model, config, plant, _obs_stats(self.training_env))
                m = evaluate_agent(agent, config.env_id)
                for k, v in m.items():
                    self.logger.record(f"funnel/{k}", float(v))
                with curve_path.open("a") as f:
                    csv.writer(f).writerow([self.num_timesteps, round(time.perf_counter() - started, 2),
                                            m["violation_fraction"], m["violation_fraction_ss"],
                                            m["rms_e_ss_1"], m["rms_e_ss_2"], m["failed"], self.lam])
            return True

    callbacks = [Evaluate()]
    if config.checkpoint_every:
        every = max(config.checkpoint_every // n_envs, 1)
        callbacks.append(CheckpointCallback(every, str(out / "checkpoints"), name_prefix="model",
                                            save_replay_buffer=True,
                                            save_vecnormalize=config.normalize_obs))  # fmt: skip
    remaining = config.timesteps - (model.num_timesteps if resume and checkpoints else 0)
    if remaining > 0:
        model.learn(remaining, callback=CallbackList(callbacks), progress_bar=config.progress_bar,
                    reset_num_timesteps=not (resume and checkpoints), tb_log_name=config.algo)  # fmt: skip
    model.save(out / "model.zip")
    if isinstance(venv, VecNormalize):
        venv.save(str(out / "vecnormalize.pkl"))
    agent = TrainedAgent(model, config, plant, _obs_stats(venv))
    final = evaluate_agent(agent, config.env_id)
    summary = {"config": asdict(config), "final": final, "train_seconds": time.perf_counter() - started}
    (out / "agent.json").write_text(json.dumps(summary, indent=1))
    return agent


def train_run(config: TrainConfig) -> dict[str, Any]:
    """Train one run and return its ``agent.json`` summary (picklable: for joblib / Ray workers)."""
    train(config)
    return json.loads((Path(config.out) / "agent.json").read_text())


def load_agent(path: str | Path, env: Any | None = None) -> TrainedAgent:
    """The agent :func:`train` wrote to ``path`` (a folder with ``agent.json`` / ``config.json``)."""
    sb3 = _sb3()
    import torch

    torch.set_num_threads(1)  # one small MLP forward pass per call: threads only add overhead
    path = Path(path)
    meta = json.loads((path / "config.json").read_text())
    config = TrainConfig(**meta)
    model = getattr(sb3, config.algo).load(path / "model.zip", device="cpu")
    stats = None
    if config.normalize_obs and (path / "vecnormalize.pkl").exists():
        import pickle

        with (path / "vecnormalize.pkl").open("rb") as f:
            stats = _obs_stats(pickle.load(f))
    plant = NominalPlant.from_env(env if env is not None else gym.make(config.env_id))
    return TrainedAgent(model, config, plant, stats, name=f"{config.algo}-s{config.seed}")
