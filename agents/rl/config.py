"""One training run's configuration (:class:`TrainConfig`), the algorithms and their hyperparameters.

Hyperparameters are rl-zoo3 YAML files shipped with the package, one per algorithm and agent
rate: ``agents/rl/hyperparams/<algo>.yml`` for agents at the plant's rate (1 kHz, action repeat 1)
and ``agents/rl/hyperparams/<algo>_repeat<k>.yml`` for agents holding each action ``k`` control
periods (``_repeat10``: 100 Hz), one entry per env id, read with ``yaml.safe_load``. The same files
drive rl-zoo3 (``python -m rl_zoo3.train --algo ppo --env BLFPendulum-v0 --gym-packages
nsmooth_envs agents -conf agents/rl/hyperparams/ppo.yml``): their ``env_wrapper`` list (the action
repeat, then actions rescaled to [−1, 1]), ``normalize`` and ``env_kwargs`` say for rl-zoo3 what
:class:`TrainConfig` builds itself, and :func:`hyperparams` checks that they agree.

:func:`hyperparams` translates an entry into the keyword arguments the trainer uses
(``TrainConfig.settings``): rl-zoo3's ``policy`` and ``n_timesteps`` are taken out (the policy
must be ``MlpPolicy``; ``n_timesteps`` is the default of ``TrainConfig.timesteps``),
``noise_type: normal`` + ``noise_std`` become ``action_noise_std``, ``env_kwargs: {reward_type:
...}`` becomes the default of ``TrainConfig.reward_type``, and the ``policy_kwargs`` string
(``"dict(net_arch=[64, 64])"``) is parsed without ``eval``: literals and ``nn.<Activation>``
names only.

This module imports neither SB3 nor torch (the trained-agent loader depends on it).
"""

from __future__ import annotations

import ast
import contextvars
import copy
import functools
import hashlib
import json
from dataclasses import MISSING, asdict, dataclass, field, fields
from pathlib import Path
from typing import Any

import nsmooth_envs
from nsmooth import controllers
from nsmooth_envs.task import REWARD_TYPES

__all__ = [
    "Algorithm",
    "ALGORITHMS",
    "ALGOS",
    "RATES",
    "ACTIVATIONS",
    "TrainConfig",
    "hyperparams",
    "default_timesteps",
    "parse_policy_kwargs",
    "zoo_path",
    "expected_wrappers",
    "yaml_env_kwargs",
]


@dataclass(frozen=True)
class Algorithm:
    """Where an RL algorithm and its ``MlpPolicy`` live, by import path (nothing is unpickled),
    and the agent rates it has hyperparameter files for.

    :param package: the module the algorithm class is an attribute of (its name is the key of
        :data:`ALGORITHMS`)
    :param policy: ``(module, class)`` of its ``MlpPolicy`` (what :mod:`nsmooth.agents.rl.trained` builds)
    :param repeats: the action repeats with a YAML file (1: 1 kHz, 10: 100 Hz)
    """

    package: str
    policy: tuple[str, str]
    repeats: tuple[int, ...] = (1, 10)


ALGORITHMS: dict[str, Algorithm] = {
    "PPO": Algorithm("stable_baselines3", ("stable_baselines3.common.policies", "ActorCriticPolicy")),
    "SAC": Algorithm("stable_baselines3", ("stable_baselines3.sac.policies", "SACPolicy")),
    "TD3": Algorithm("stable_baselines3", ("stable_baselines3.td3.policies", "TD3Policy")),
    "TQC": Algorithm("sb3_contrib", ("sb3_contrib.tqc.policies", "TQCPolicy"), (10,)),
    "CrossQ": Algorithm("sb3_contrib", ("sb3_contrib.crossq.policies", "CrossQPolicy"), (10,)),
}
"""The algorithms a run may name: stable-baselines3's PPO, SAC and TD3 and sb3-contrib's TQC and
CrossQ (tried at 100 Hz, the off-policy agents' rate in the recipe)."""
ALGOS = tuple(ALGORITHMS)
RATES = (1, 10)
"""The action repeats with hyperparameter files (1: 1 kHz, 10: 100 Hz on the 1 ms plants)."""
ACTIVATIONS = ("Tanh", "ReLU", "ELU", "LeakyReLU", "GELU", "SiLU", "Sigmoid")
"""``torch.nn`` activations a ``policy_kwargs`` string or an agent file may name."""

HYPERPARAMS_DIR = Path(__file__).with_name("hyperparams")
RUN_IGNORED = ("timesteps", "out", "progress_bar", "tensorboard", "checkpoint_every", "keep_checkpoints")
"""Fields that do not change what a run learns or records: a run continued with other values of
these is the same run (:attr:`TrainConfig.run_id`)."""
_UNSUPPORTED = ("vec_env_wrapper", "frame_stack", "callback", "normalize_kwargs")
RENAMED = {"lagrangian": "cost_penalty", "lagrangian_lr": "penalty_lr"}
"""Fields an older saved config names otherwise (the cost penalty was called "Lagrangian")."""
ENV_KWARGS = ("reward_type", "charge_discount")
"""The env kwargs a YAML entry may set (the rest of the env is :class:`TrainConfig`'s)."""
NORMALIZE = "{'norm_obs': True, 'norm_reward': False}"
"""The YAML's ``normalize`` for observation normalisation (what ``normalize_obs=True`` does)."""


def _literal(node: ast.expr, text: str) -> Any:
    """A literal, or ``dict(key=literal, ...)`` (nested), from an expression node."""
    if isinstance(node, ast.Call):
        if not (isinstance(node.func, ast.Name) and node.func.id == "dict" and not node.args):
            raise ValueError(f"policy_kwargs {text!r}: {ast.unparse(node)!r} is not dict(key=value, ...)")
        return {str(kw.arg): _literal(kw.value, text) for kw in node.keywords}
    try:
        return ast.literal_eval(node)
    except ValueError:
        raise ValueError(f"policy_kwargs {text!r}: {ast.unparse(node)!r} is not a literal") from None


def parse_policy_kwargs(text: str | dict) -> dict[str, Any]:
    """rl-zoo3's ``policy_kwargs`` string → a dict, without ``eval``.

    Accepts ``"dict(key=value, ...)"`` (values: literals or nested ``dict(...)``) or a ``{...}``
    literal; an activation is written ``activation_fn=nn.ReLU`` (or ``th.nn.ReLU``) and comes
    back as its name, ``"ReLU"``.
    """
    if isinstance(text, dict):
        return copy.deepcopy(text)
    try:
        tree = ast.parse(text.strip(), mode="eval").body
    except SyntaxError as exc:
        raise ValueError(f"policy_kwargs {text!r} is not an expression") from exc
    activation = None
    if isinstance(tree, ast.Call):
        for kw in [kw for kw in tree.keywords if kw.arg == "activation_fn"]:
            activation = ast.unparse(kw.value).rsplit(".", 1)[-1]
            if activation not in ACTIVATIONS:
                raise ValueError(
                    f"policy_kwargs: unknown activation {ast.unparse(kw.value)!r}; "
                    f"available: {', '.join(ACTIVATIONS)}"
                )
            tree.keywords.remove(kw)
    kwargs = _literal(tree, text)
    if not isinstance(kwargs, dict):
        raise ValueError(f"policy_kwargs {text!r}: expected dict(key=value, ...)")
    if activation is not None:
        kwargs["activation_fn"] = activation
    return kwargs


def zoo_path(algo: str, action_repeat: int = 1) -> Path:
    """The hyperparameter file of ``algo`` for agents holding each action ``action_repeat``
    control periods."""
    suffix = "" if action_repeat == 1 else f"_repeat{action_repeat}"
    return HYPERPARAMS_DIR / f"{algo.lower()}{suffix}.yml"


@functools.cache
def _zoo_file(algo: str, action_repeat: int = 1) -> dict[str, dict[str, Any]]:
    import yaml

    path = zoo_path(algo, action_repeat)
    if not path.is_file():
        raise ValueError(
            f"no hyperparameters for {algo} at action repeat {action_repeat} ({path.name}); "
            f"shipped: {', '.join(sorted(p.name for p in HYPERPARAMS_DIR.glob('*.yml')))}"
        )
    data = yaml.safe_load(path.read_text())
    if not isinstance(data, dict) or not all(isinstance(v, dict) for v in data.values()):
        raise ValueError(f"{path}: expected a mapping of env ids to hyperparameters")
    return data


def _zoo_entry(algo: str, env_id: str, action_repeat: int = 1) -> dict[str, Any]:
    data = _zoo_file(algo, action_repeat)
    if env_id not in data:
        raise ValueError(
            f"{zoo_path(algo, action_repeat)} has no entry for {env_id!r}; entries: {', '.join(data)}"
        )
    return copy.deepcopy(data[env_id])


def expected_wrappers(action_repeat: int) -> list[Any]:
    """The ``env_wrapper`` list an entry for ``action_repeat`` must hold: what
    :func:`nsmooth.agents.rl.train.make_train_env` wraps a plain env in."""
    rescale = {"gymnasium.wrappers.RescaleAction": {"min_action": -1.0, "max_action": 1.0}}
    if action_repeat == 1:
        return [rescale]
    return [{"nsmooth.agents.rl.wrappers.ActionRepeat": {"k": action_repeat}}, rescale]


def _check_rl_zoo_keys(entry: dict[str, Any], where: str, action_repeat: int) -> dict[str, Any]:
    """Take out the keys only rl-zoo3 reads, checking they say what TrainConfig does; return the
    env kwargs."""
    wrappers = entry.pop("env_wrapper", None)
    if wrappers is not None and wrappers != expected_wrappers(action_repeat):
        raise ValueError(
            f"{where}: env_wrapper {wrappers!r}; the trainer wraps the env in "
            f"{expected_wrappers(action_repeat)!r}"
        )
    normalize = entry.pop("normalize", None)
    if normalize not in (None, False, NORMALIZE):
        raise ValueError(f"{where}: normalize {normalize!r}; only {NORMALIZE!r} (or none)")
    env_kwargs = entry.pop("env_kwargs", None) or {}
    bad = sorted(set(env_kwargs) - set(ENV_KWARGS))
    if bad:
        raise ValueError(f"{where}: env_kwargs {', '.join(bad)} not supported (only {', '.join(ENV_KWARGS)})")
    return env_kwargs


def hyperparams(algo: str, env_id: str, action_repeat: int = 1) -> dict[str, Any]:
    """The trainer's SB3 settings of ``algo`` on ``env_id`` at ``action_repeat`` (a fresh dict),
    from the YAML entry.

    ``n_envs``: parallel training envs; ``action_noise_std``: Gaussian exploration noise in the
    [−1, 1] action units; the rest are the SB3 algorithm's keyword arguments.
    """
    entry = _zoo_entry(algo, env_id, action_repeat)
    where = f"{zoo_path(algo, action_repeat).name}[{env_id}]"
    bad = [k for k in _UNSUPPORTED if k in entry]
    if bad:
        raise ValueError(f"{where}: {', '.join(bad)} not supported (TrainConfig sets the env and wrappers)")
    _check_rl_zoo_keys(entry, where, action_repeat)
    policy = entry.pop("policy", "MlpPolicy")
    if policy != "MlpPolicy":
        raise ValueError(f"{where}: policy {policy!r}; only MlpPolicy (flat observations)")
    entry.pop("n_timesteps", None)
    noise_type, noise_std = entry.pop("noise_type", None), entry.pop("noise_std", None)
    if noise_type is not None:
        if noise_type != "normal" or noise_std is None:
            raise ValueError(f"{where}: noise_type {noise_type!r}; only 'normal' with noise_std")
        entry["action_noise_std"] = float(noise_std)
    if "policy_kwargs" in entry:
        entry["policy_kwargs"] = parse_policy_kwargs(entry["policy_kwargs"])
    return entry


def yaml_env_kwargs(algo: str, env_id: str, action_repeat: int = 1) -> dict[str, Any]:
    """The entry's ``env_kwargs`` (checked)."""
    entry = _zoo_entry(algo, env_id, action_repeat)
    return _check_rl_zoo_keys(entry, f"{zoo_path(algo, action_repeat).name}[{env_id}]", action_repeat)


def default_timesteps(algo: str, env_id: str, action_repeat: int = 1) -> int:
    """The YAML entry's ``n_timesteps`` (200 000 when it has none)."""
    return int(_zoo_entry(algo, env_id, action_repeat).get("n_timesteps", 200_000))


def __getattr__(name: str) -> Any:
    """``HYPERPARAMS``: every 1 kHz YAML entry, translated, ``{algo: {env_id: settings}}`` (read
    lazily)."""
    if name == "HYPERPARAMS":
        return {
            a: {e: hyperparams(a, e) for e in _zoo_file(a)}
            for a, spec in ALGORITHMS.items()
            if 1 in spec.repeats
        }
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def migrated(data: dict[str, Any]) -> dict[str, Any]:
    """A saved config dict in today's field names: one saved before reward types ran the funnel
    reward; :data:`RENAMED` fields take their new names."""
    data = {"reward_type": "funnel", **data}
    for old, new in RENAMED.items():
        if old in data and new not in data:
            data[new] = data.pop(old)
    return data


@dataclass(frozen=True)
class TrainConfig:
    """One training run.

    :param algo: a key of :data:`ALGORITHMS` (``"PPO"``, ``"SAC"``, ``"TD3"``, ``"TQC"``, ``"CrossQ"``)
    :param env_id: a registered id (``"BLFPendulum-v0"``)
    :param timesteps: agent steps (each ``action_repeat`` plant steps); ``None``: the YAML
        entry's ``n_timesteps``
    :param seed: seed of the model and the training envs
    :param out: output folder (agent files, config, curves, checkpoints, logs)
    :param action_repeat: plant steps per agent step (1: the plant's rate, 1 kHz, the controllers'
        rate; 10: 100 Hz); picks the hyperparameter file (:func:`zoo_path`)
    :param normalize_obs: ``VecNormalize`` on observations
    :param reference: training reference (``"paper"``, ``"multisine"``, ``"smooth_random"``)
    :param param_spread: training plant randomization (``param_spread`` of the env)
    :param episode_seconds: training episode length, s
    :param reward_type: the env's reward (``"funnel"`` or ``"shaped"``, the env card's
        ``## Rewards``); ``None``: the YAML entry's ``env_kwargs`` (``"funnel"`` when it has none)
    :param charge_discount: the env's terminal-charge discount per plant step (its
        ``charge_discount``, the env card's ``## Rewards``), or ``"agent"``: the agent's own ``γ``
        per plant step, ``γ^(1/action_repeat)`` (a fall charged at what staying at the floor to
        the end is worth to it, docs/rl.md#diagnosis); ``None``: the YAML entry's ``env_kwargs``
        (the env's default, every step in full, when it has none)
    :param residual: controller name the agent's torque is added to (``None``: plain RL)
    :param residual_scale: bound of the residual torque as a fraction of the torque limit
    :param shield_xi: with ``residual``: drop the residual while ξ exceeds this
    :param cost_penalty: subtract ``λ · info["cost"]`` from the reward, ``λ`` raised while the
        mean cost exceeds ``cost_limit`` (an adaptive penalty, not constrained RL)
    :param cost_limit: allowed mean cost per agent step (cost penalty)
    :param penalty_lr: multiplier step per agent step, × 1e-3
    :param eval_every: evaluate on the paper scenario every this many agent steps (0: never)
    :param checkpoint_every: save a checkpoint every this many agent steps (0: only at the end
        and on Ctrl-C)
    :param keep_checkpoints: keep the newest this many checkpoints, older ones are removed once a
        newer one is complete (0: keep all). An off-policy checkpoint holds the replay buffer
        (about 200 MB at 300 k transitions), so keeping all of a recipe's is tens of GB
    :param hyperparams: overrides of the YAML settings (:func:`nsmooth.agents.rl.config.hyperparams`) for this
        run
    :param progress_bar: SB3's progress bar (needs ``tqdm`` and ``rich``)
    :param tensorboard: write TensorBoard logs (needs ``tensorboard``)
    """

    algo: str
    env_id: str = "BLFPendulum-v0"
    timesteps: int | None = None
    seed: int = 0
    out: str = "results/rl/run"
    action_repeat: int = 1
    normalize_obs: bool = True
    reference: str = "paper"
    param_spread: float = 0.0
    episode_seconds: float = 10.0
    reward_type: str | None = None
    charge_discount: float | str | None = None
    residual: str | None = None
    residual_scale: float = 0.2
    shield_xi: float | None = None
    cost_penalty: bool = False
    cost_limit: float = 0.0
    penalty_lr: float = 0.05
    eval_every: int = 10_000
    checkpoint_every: int = 50_000
    keep_checkpoints: int = 2
    hyperparams: dict[str, Any] = field(default_factory=dict)
    progress_bar: bool = False
    tensorboard: bool = True

    def __post_init__(self) -> None:
        if self.algo not in ALGOS:
            raise ValueError(f"unknown algorithm {self.algo!r}; available: {', '.join(ALGOS)}")
        nsmooth_envs.plant_of(self.env_id)  # raises on an unknown id, listing the ids
        if int(self.action_repeat) != self.action_repeat or self.action_repeat < 1:
            raise ValueError(f"action_repeat must be a whole number >= 1, got {self.action_repeat}")
        if self.timesteps is None:
            object.__setattr__(
                self, "timesteps", default_timesteps(self.algo, self.env_id, self.action_repeat)
            )
        if self.reward_type is None:
            kwargs = yaml_env_kwargs(self.algo, self.env_id, self.action_repeat)
            object.__setattr__(self, "reward_type", kwargs.get("reward_type", "funnel"))
        if self.charge_discount is None and not _SAVED.get():  # left unset where the YAML has none
            kwargs = yaml_env_kwargs(self.algo, self.env_id, self.action_repeat)
            object.__setattr__(self, "charge_discount", kwargs.get("charge_discount"))
        if self.charge_discount is not None and self.charge_discount != "agent":
            from nsmooth_envs.checks import check_real

            check_real("charge_discount", self.charge_discount, 0.0, 1.0, unit="per plant step (or 'agent')")
        if self.reward_type not in REWARD_TYPES:
            raise ValueError(
                f"reward_type must be one of {', '.join(REWARD_TYPES)}, got {self.reward_type!r}"
            )
        if self.timesteps < 1:
            raise ValueError("timesteps must be >= 1")
        if not (isinstance(self.seed, int) and 0 <= self.seed < 2**32):
            raise ValueError(f"seed must be in [0, 2**32) (numpy's global seed), got {self.seed!r}")
        if self.eval_every < 0 or self.checkpoint_every < 0 or self.keep_checkpoints < 0:
            raise ValueError("eval_every, checkpoint_every and keep_checkpoints must be >= 0")
        if self.residual is not None and self.residual not in controllers.available():
            raise ValueError(
                f"unknown residual controller {self.residual!r}; available: "
                f"{', '.join(controllers.available())}"
            )
        self._check_env_options()

    def _check_env_options(self) -> None:
        """The env's and the residual's options, checked as the env would (before any file is
        written: a run folder is never left holding a run that cannot start)."""
        from nsmooth_envs.checks import PARAM_SPREAD_RANGE, check_real
        from nsmooth_envs.references import REFERENCE_NAMES

        if not isinstance(self.reference, str) or self.reference not in REFERENCE_NAMES:
            raise ValueError(f"unknown reference {self.reference!r}; available: {', '.join(REFERENCE_NAMES)}")
        check_real("param_spread", self.param_spread, *PARAM_SPREAD_RANGE, high_open=True)
        if self.shield_xi is not None:
            if self.residual is None:
                raise ValueError("shield_xi (--shield) is for a residual agent: give --residual too")
            check_real("shield_xi", self.shield_xi, 0.0, 1.0, low_open=True, high_open=True)

    @property
    def env_charge(self) -> dict[str, float]:
        """The env kwarg ``charge_discount`` of this run's envs (``{}``: the env's default)."""
        if self.charge_discount is None:
            return {}
        if self.charge_discount == "agent":
            return {"charge_discount": float(self.settings.get("gamma", 0.99)) ** (1.0 / self.action_repeat)}
        return {"charge_discount": float(self.charge_discount)}

    @property
    def settings(self) -> dict[str, Any]:
        """The YAML settings of ``algo`` on ``env_id`` at this run's action repeat, with this
        run's overrides."""
        return {**hyperparams(self.algo, self.env_id, self.action_repeat), **copy.deepcopy(self.hyperparams)}

    @property
    def run_id(self) -> str:
        """What makes two runs the same one: a hash of the fields that change what is learned
        (all but :data:`RUN_IGNORED`) and of the resolved settings. Fields at their default are
        left out, so that a field added later with a default keeps every run's id."""
        defaults = {
            f.name: f.default_factory() if f.default_factory is not MISSING else f.default
            for f in fields(self)
        }
        keyed = {k: v for k, v in asdict(self).items() if k not in RUN_IGNORED and v != defaults[k]}
        text = json.dumps({"config": keyed, "settings": self.settings}, sort_keys=True, default=str)
        return hashlib.sha256(text.encode()).hexdigest()[:16]

    def differences(self, other: dict[str, Any]) -> list[str]:
        """The run-defining fields where ``other`` (a saved config dict) differs from this one."""
        other, mine = migrated(other), asdict(self)
        return [k for k in mine if k not in RUN_IGNORED and other.get(k) != mine[k]]

    @classmethod
    def from_dict(cls, data: dict[str, Any], where: str = "config") -> TrainConfig:
        """A config from its saved dict (``asdict``); unknown keys are an error naming ``where``."""
        if not isinstance(data, dict):
            raise ValueError(f"{where}: expected a JSON object of TrainConfig fields")
        data = migrated(data)
        unknown = sorted(set(data) - {f.name for f in fields(cls)})
        if unknown:
            raise ValueError(f"{where}: unknown TrainConfig fields {', '.join(unknown)}")
        token = _SAVED.set(True)  # as saved: an unset charge_discount stays unset (no YAML read)
        try:
            return cls(**data)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"{where}: {exc}") from exc
        finally:
            _SAVED.reset(token)


_SAVED: contextvars.ContextVar[bool] = contextvars.ContextVar("nsmooth_saved_config", default=False)
"""Set while :meth:`TrainConfig.from_dict` builds a saved config: what was recorded is kept as it
is, so loading an agent reads no YAML file (and needs no pyyaml: the ``plot`` extra loads the
shipped agents)."""

AGENTS_ROOT = Path(__file__).resolve().with_name("shipped")
"""Where ``nsmooth compare`` looks for trained agents unless ``--agents`` says otherwise: the
agents shipped in the package (package data ``agents/rl/shipped/<plant>/<group>/s<seed>/``, the
finished runs of the RL recipe copied from ``results/rl`` by ``python
benchmarks/train_baselines.py --ship``), so an installed package finds them wherever it is."""


RESIDUAL_BASE_GAINS: dict[tuple[str, str], dict[str, float]] = {
    ("LQR", "pendulum"): {"angle_tol": 0.0004403, "rate_tol": 0.046, "torque_tol": 50.0},
    ("LQR", "scorbot"): {"angle_tol": 9.548e-05, "rate_tol": 0.02441, "torque_tol": 4.0},
}
"""The base controllers' gains the residual agents are trained and evaluated over, per (base,
plant): the LQR's Bryson tolerances when the shipped and recipe agents were trained (its
defaults before the benchmark's tuning scenario retuned it). A residual agent learns a
correction to one base: a base whose defaults change under it is another task, so the base is
pinned here (``TrainConfig`` does not record it yet)."""


def residual_base(name: str, env: Any, **options: Any) -> Any:
    """The residual agents' base controller ``name`` on ``env`` (a NominalPlant or an env), with
    its pinned gains (:data:`RESIDUAL_BASE_GAINS`) where it has some."""
    from nsmooth import controllers

    plant = controllers.NominalPlant.from_env(env)
    return controllers.make(name, plant, **{**RESIDUAL_BASE_GAINS.get((name, plant.name), {}), **options})
