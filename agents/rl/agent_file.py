"""The trained-agent folder format (``agent.json`` ``"format": "nsmooth-agent/1"``), written by
:func:`write_agent` and read by :func:`read_agent` / :func:`nsmooth.agents.rl.trained.load_agent`.

* ``agent.json``: the :class:`~nsmooth.agents.rl.config.TrainConfig`, the policy's architecture (algorithm,
  SB3 policy class, ``net_arch``, activation, observation and action sizes, dtypes and bounds),
  the SHA-256 of each file below, the final metrics;
* ``policy.pth``: the SB3 policy's ``state_dict``, tensors only, read with
  ``torch.load(weights_only=True)`` into the policy module built from ``agent.json``;
* ``obs_stats.npz``: the observation normalisation (:class:`ObsStats`), read with
  ``np.load(allow_pickle=False)``; present exactly when the config has ``normalize_obs``.

Nothing is unpickled. A folder with missing, altered or mismatched files raises
:class:`AgentFileError` naming the file. torch and SB3's policy classes are imported when a policy
is built.
"""

from __future__ import annotations

import hashlib
import importlib
import io
import json
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from nsmooth.agents.rl.config import ACTIVATIONS, ALGORITHMS, TrainConfig
from nsmooth_envs.files import atomic_write_bytes, write_json

__all__ = [
    "AGENT_FORMAT",
    "AGENT_FILE",
    "POLICY_FILE",
    "STATS_FILE",
    "POLICY_CLASSES",
    "POLICY_KWARGS",
    "AgentFileError",
    "ObsStats",
    "read_agent",
    "write_agent",
    "policy_spec",
    "build_policy",
    "read_checked",
    "load_weights",
]

AGENT_FORMAT = "nsmooth-agent/1"
AGENT_FILE, POLICY_FILE, STATS_FILE = "agent.json", "policy.pth", "obs_stats.npz"
POLICY_CLASSES = {algo: a.policy for algo, a in ALGORITHMS.items()}
"""The policy module and class each algorithm's ``MlpPolicy`` is, by import path (no class is
unpickled): :data:`nsmooth.agents.rl.config.ALGORITHMS`."""
POLICY_KWARGS = (
    "normalize_images",
    "use_sde",
    "log_std_init",
    "squash_output",
    "full_std",
    "use_expln",
    "ortho_init",
    "clip_mean",
    "n_critics",
    "share_features_extractor",
    "n_quantiles",
    "batch_norm",
    "batch_norm_momentum",
    "batch_norm_eps",
    "renorm_warmup_steps",
)
"""Constructor arguments of the policy classes an ``agent.json`` may set (JSON scalars)."""
_DTYPES = ("float32", "float64")


class AgentFileError(ValueError):
    """A trained-agent folder that cannot be loaded; the message names the file and why."""


@dataclass(frozen=True)
class ObsStats:
    """Observation normalisation of ``VecNormalize``: ``clip((obs − mean) / √(var + ε), ±clip)``."""

    mean: np.ndarray
    var: np.ndarray
    count: float
    clip: float
    epsilon: float

    def normalise(self, obs: np.ndarray) -> np.ndarray:
        """The observation as the policy saw it in training."""
        return np.clip((obs - self.mean) / np.sqrt(self.var + self.epsilon), -self.clip, self.clip)

    @classmethod
    def from_vec_normalize(cls, venv: Any) -> ObsStats:
        """The statistics of an SB3 ``VecNormalize`` (copied)."""
        rms = venv.obs_rms
        return cls(
            rms.mean.copy(), rms.var.copy(), float(rms.count), float(venv.clip_obs), float(venv.epsilon)
        )

    def apply_to(self, venv: Any) -> None:
        """Set a ``VecNormalize``'s running statistics to these (resuming training)."""
        venv.obs_rms.mean, venv.obs_rms.var = self.mean.copy(), self.var.copy()
        venv.obs_rms.count = self.count
        venv.clip_obs, venv.epsilon = self.clip, self.epsilon

    def to_bytes(self) -> bytes:
        """The ``.npz`` file (plain arrays)."""
        buf = io.BytesIO()
        np.savez(
            buf,
            mean=self.mean,
            var=self.var,
            count=np.float64(self.count),
            clip=np.float64(self.clip),
            epsilon=np.float64(self.epsilon),
        )
        return buf.getvalue()

    @classmethod
    def read(cls, path: str | Path, size: int | None = None, data: bytes | None = None) -> ObsStats:
        """Statistics from an ``.npz`` (``allow_pickle=False``), checked: shapes (``size``), finite.

        :param data: the file's bytes, already read (``path`` then only names it in errors)
        """
        source = io.BytesIO(data) if data is not None else path
        try:
            with np.load(source, allow_pickle=False) as data:
                arrays = {
                    k: np.array(data[k], dtype=np.float64)
                    for k in ("mean", "var", "count", "clip", "epsilon")
                }
        except (OSError, ValueError, KeyError) as exc:  # also a pickled object array: refused
            raise AgentFileError(
                f"{path}: not the normalisation statistics (mean, var, count, clip, "
                f"epsilon as plain arrays): {exc}"
            ) from None
        mean, var = arrays["mean"], arrays["var"]
        n = mean.shape[0] if mean.ndim == 1 else -1
        if mean.shape != var.shape or mean.ndim != 1 or (size is not None and n != size):
            raise AgentFileError(
                f"{path}: statistics of shape {mean.shape} / {var.shape}, the policy observes {size} values"
            )
        if not all(np.isfinite(a).all() for a in arrays.values()) or (var < 0).any():
            raise AgentFileError(f"{path}: non-finite or negative statistics")
        return cls(mean, var, float(arrays["count"]), float(arrays["clip"]), float(arrays["epsilon"]))


def policy_spec(policy: Any, algo: str) -> dict[str, Any]:
    """The architecture of an SB3 ``MlpPolicy`` module as JSON (what :func:`build_policy` reads)."""
    params = dict(policy._get_constructor_parameters())
    obs_space, act_space = params.pop("observation_space"), params.pop("action_space")
    if not (
        isinstance(obs_space, gym.spaces.Box)
        and isinstance(act_space, gym.spaces.Box)
        and len(obs_space.shape) == 1
        and len(act_space.shape) == 1
    ):
        raise ValueError("only flat Box observations and actions are supported")
    extractor = params.get("features_extractor_class")
    if getattr(extractor, "__name__", None) != "FlattenExtractor" or params.get("features_extractor_kwargs"):
        raise ValueError(f"only the flatten features extractor is supported, not {extractor}")
    activation = params["activation_fn"].__name__
    if activation not in ACTIVATIONS:
        raise ValueError(f"activation {activation} not supported; available: {', '.join(ACTIVATIONS)}")
    cls = type(policy).__name__
    if algo not in POLICY_CLASSES or POLICY_CLASSES[algo][1] != cls:
        raise ValueError(f"{algo} with a {cls}: not an MlpPolicy of {', '.join(POLICY_CLASSES)}")
    return {
        "algo": algo,
        "class": cls,
        "net_arch": params["net_arch"],
        "activation": activation,
        "obs_dim": int(obs_space.shape[0]),
        "obs_dtype": str(obs_space.dtype),
        "action_dim": int(act_space.shape[0]),
        "action_dtype": str(act_space.dtype),
        "action_low": act_space.low.tolist(),
        "action_high": act_space.high.tolist(),
        "kwargs": {k: params[k] for k in POLICY_KWARGS if params.get(k) is not None},
    }


def _net_arch_ok(arch: Any) -> bool:
    def layers(x: Any) -> bool:
        return isinstance(x, list) and all(type(n) is int and n > 0 for n in x)

    if isinstance(arch, dict):
        return all(isinstance(k, str) and layers(v) for k, v in arch.items())
    return layers(arch)


def _check_spec(spec: Any, where: Path) -> None:
    if not isinstance(spec, dict):
        raise AgentFileError(f"{where}: 'policy' must be an object")
    algo = spec.get("algo")
    if algo not in POLICY_CLASSES or spec.get("class") != POLICY_CLASSES[algo][1]:
        raise AgentFileError(
            f"{where}: unknown algorithm / policy class {algo!r} / {spec.get('class')!r}; "
            f"available: {', '.join(f'{a} ({c})' for a, (_, c) in POLICY_CLASSES.items())}"
        )
    if spec.get("activation") not in ACTIVATIONS or not _net_arch_ok(spec.get("net_arch")):
        raise AgentFileError(
            f"{where}: bad activation {spec.get('activation')!r} or net_arch {spec.get('net_arch')!r}"
        )
    dims = [spec.get("obs_dim"), spec.get("action_dim")]
    if not all(isinstance(d, int) and d > 0 for d in dims) or {
        spec.get("obs_dtype"),
        spec.get("action_dtype"),
    } - set(_DTYPES):
        raise AgentFileError(f"{where}: bad observation / action sizes or dtypes")
    bounds = [spec.get("action_low"), spec.get("action_high")]
    if not all(
        isinstance(b, list) and len(b) == dims[1] and all(isinstance(v, (int, float)) for v in b)
        for b in bounds
    ):
        raise AgentFileError(f"{where}: action bounds must be {dims[1]} numbers each")
    kwargs = spec.get("kwargs", {})
    if (
        not isinstance(kwargs, dict)
        or set(kwargs) - set(POLICY_KWARGS)
        or not all(isinstance(v, (bool, int, float)) for v in kwargs.values())
    ):
        raise AgentFileError(
            f"{where}: policy kwargs {kwargs!r}; allowed (numbers, booleans): {', '.join(POLICY_KWARGS)}"
        )


def build_policy(spec: dict[str, Any], where: str | Path = AGENT_FILE) -> Any:
    """A fresh SB3 policy module from a :func:`policy_spec` dict (checked; no weights loaded)."""
    import torch

    _check_spec(spec, Path(where))
    module, name = POLICY_CLASSES[spec["algo"]]
    cls = getattr(importlib.import_module(module), name)
    obs_space = gym.spaces.Box(-np.inf, np.inf, (spec["obs_dim"],), dtype=spec["obs_dtype"])
    dtype = np.dtype(spec["action_dtype"])
    act_space = gym.spaces.Box(
        np.array(spec["action_low"], dtype), np.array(spec["action_high"], dtype), dtype=dtype
    )
    try:
        policy = cls(
            obs_space,
            act_space,
            lambda _progress: 0.0,
            net_arch=spec["net_arch"],
            activation_fn=getattr(torch.nn, spec["activation"]),
            **spec.get("kwargs", {}),
        )
    except (TypeError, ValueError, AssertionError) as exc:
        raise AgentFileError(f"{where}: cannot build the {name}: {exc}") from exc
    return policy.to("cpu")


def _sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def write_agent(
    folder: str | Path,
    policy: Any,
    config: TrainConfig,
    obs_stats: ObsStats | None,
    extra: dict[str, Any] | None = None,
) -> Path:
    """Write the agent's folder (``policy.pth``, ``obs_stats.npz``, then ``agent.json`` last, each
    atomically) from an SB3 policy module; ``extra`` (final metrics ...) goes into ``agent.json``."""
    import torch

    folder = Path(folder)
    if config.normalize_obs != (obs_stats is not None):
        raise ValueError(f"normalize_obs={config.normalize_obs} but obs_stats is {type(obs_stats).__name__}")
    spec = policy_spec(policy, config.algo)
    buf = io.BytesIO()
    torch.save({k: v.detach().cpu() for k, v in policy.state_dict().items()}, buf)
    files = {POLICY_FILE: buf.getvalue()}
    if obs_stats is not None:
        files[STATS_FILE] = obs_stats.to_bytes()
    for name, data in files.items():
        atomic_write_bytes(folder / name, data)
    if obs_stats is None:
        (folder / STATS_FILE).unlink(missing_ok=True)
    meta = {
        "format": AGENT_FORMAT,
        "config": asdict(config),
        "run_id": config.run_id,
        "policy": spec,
        "files": {name: _sha256(data) for name, data in files.items()},
        **(extra or {}),
    }
    write_json(folder / AGENT_FILE, meta)
    return folder / AGENT_FILE


def read_agent(path: str | Path) -> tuple[TrainConfig, dict[str, Any]]:
    """The config and the ``agent.json`` of an agent folder, checked (format, config, files listed,
    ``config.json`` agreeing); no weights are read."""
    path = Path(path)
    where = path / AGENT_FILE
    if not where.is_file():
        hint = (
            " (training did not finish: nsmooth train --resume continues it)"
            if (path / "config.json").exists()
            else ""
        )
        raise AgentFileError(f"{where}: missing; not a trained agent's folder{hint}")
    try:
        meta = json.loads(where.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise AgentFileError(f"{where}: not readable JSON: {exc}") from None
    if not isinstance(meta, dict) or meta.get("format") != AGENT_FORMAT:
        old = any((path / f).exists() for f in ("model.zip", "vecnormalize.pkl"))
        raise AgentFileError(
            f"{where}: not an {AGENT_FORMAT} agent"
            + (
                " but the old pickle format (model.zip, vecnormalize.pkl), which is never loaded since "
                "unpickling runs code; convert a folder you trust with benchmarks/convert_agents.py"
                if old
                else ""
            )
        )
    config = TrainConfig.from_dict(meta.get("config"), where=f"{where} config")
    files = meta.get("files")
    expected = {POLICY_FILE, STATS_FILE} if config.normalize_obs else {POLICY_FILE}
    if not isinstance(files, dict) or set(files) != expected:
        listed = sorted(files) if isinstance(files, dict) else files
        raise AgentFileError(
            f"{where}: lists files {listed}, expected {sorted(expected)} "
            f"(normalize_obs={config.normalize_obs})"
        )
    saved = path / "config.json"
    if saved.exists():
        try:
            other = json.loads(saved.read_text())
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise AgentFileError(f"{saved}: not readable JSON: {exc}") from None
        differing = config.differences(other) if isinstance(other, dict) else ["everything"]
        if differing:  # timesteps may differ: a resumed run stopped before its export
            raise AgentFileError(
                f"{saved} and {where} describe different runs (differing: {', '.join(differing)})"
            )
    return config, meta


def read_checked(path: Path, digest: str) -> bytes:
    """The bytes of ``path``, refused (:class:`AgentFileError`) unless their SHA-256 is ``digest``."""
    if not path.is_file():
        raise AgentFileError(f"{path}: missing (listed in {AGENT_FILE})")
    data = path.read_bytes()
    if _sha256(data) != digest:
        raise AgentFileError(
            f"{path}: does not match {AGENT_FILE} (SHA-256 differs: altered, or from another run)"
        )
    return data


def load_weights(policy: Any, path: Path, data: bytes) -> None:
    """Load the tensors-only ``state_dict`` in ``data`` (``path``'s bytes) into ``policy``; a file that
    is not one, or does not fit the architecture, raises :class:`AgentFileError`."""
    import pickle

    import torch

    try:
        state = torch.load(io.BytesIO(data), map_location="cpu", weights_only=True)
    except (pickle.UnpicklingError, RuntimeError, ValueError, EOFError) as exc:
        raise AgentFileError(f"{path}: not a tensors-only state dict: {exc}") from None
    if not isinstance(state, dict) or not all(isinstance(v, torch.Tensor) for v in state.values()):
        raise AgentFileError(f"{path}: not a state dict of tensors")
    try:
        policy.load_state_dict(state, strict=True)
    except RuntimeError as exc:
        raise AgentFileError(f"{path}: does not fit the architecture in {AGENT_FILE}: {exc}") from None
