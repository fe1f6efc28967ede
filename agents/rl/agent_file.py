"""The trained-agent folder formats, written by :func:`write_agent` / :func:`write_actor` and read
by :func:`read_agent` / :func:`nsmooth.agents.rl.trained.load_agent` (docs/rl.md, "The agent
folder"):

* ``agent.json``: ``"format"`` (``AGENT_FORMAT`` or ``ACTOR_FORMAT``), the
  :class:`~nsmooth.agents.rl.config.TrainConfig`, the policy's architecture (algorithm, SB3 policy
  class, ``net_arch``, activation, observation and action sizes, dtypes and bounds), the SHA-256
  of each file below, the final metrics;
* ``nsmooth-agent/1`` (what training writes): ``policy.pth``, the whole SB3 policy's
  ``state_dict`` (actor, critics, target networks), tensors only, read with
  ``torch.load(weights_only=True)`` into the policy module built from ``agent.json``;
* ``nsmooth-agent/2`` (what is shipped, :func:`write_actor`): ``actor.npz``, only the tensors
  ``predict`` uses (:func:`actor_keys`: the actor, without critics, target networks or value
  head), plain arrays read with ``np.load(allow_pickle=False)``; a fifth of a SAC agent's bytes;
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
    "ACTOR_FORMAT",
    "AGENT_FILE",
    "POLICY_FILE",
    "ACTOR_FILE",
    "STATS_FILE",
    "POLICY_CLASSES",
    "POLICY_KWARGS",
    "AgentFileError",
    "ObsStats",
    "read_agent",
    "write_agent",
    "policy_spec",
    "check_spec",
    "build_policy",
    "read_checked",
    "load_weights",
    "actor_keys",
    "actor_arrays",
    "npz_bytes",
    "write_actor",
    "load_actor",
    "load_policy",
]

AGENT_FORMAT, ACTOR_FORMAT = "nsmooth-agent/1", "nsmooth-agent/2"
AGENT_FILE, POLICY_FILE, STATS_FILE, ACTOR_FILE = "agent.json", "policy.pth", "obs_stats.npz", "actor.npz"
_WEIGHTS = {AGENT_FORMAT: POLICY_FILE, ACTOR_FORMAT: ACTOR_FILE}
_ACTOR_PREFIXES = {"PPO": ("log_std", "mlp_extractor.policy_net.", "action_net.")}
"""The ``state_dict`` keys of the tensors ``predict`` uses, by prefix: PPO's policy network, action
head and log-std (its value network and head only train); the off-policy algorithms' ``actor.``
(not ``actor_target.``, the critics or their targets)."""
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


def check_spec(spec: Any, where: Path) -> None:
    """Refuse (:class:`AgentFileError`) a policy spec :func:`build_policy` cannot build."""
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

    check_spec(spec, Path(where))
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
    if not isinstance(meta, dict) or meta.get("format") not in _WEIGHTS:
        old = any((path / f).exists() for f in ("model.zip", "vecnormalize.pkl"))
        raise AgentFileError(
            f"{where}: not an {AGENT_FORMAT} or {ACTOR_FORMAT} agent"
            + (
                " but the old pickle format (model.zip, vecnormalize.pkl), which is never loaded since "
                "unpickling runs code; convert a folder you trust with benchmarks/convert_agents.py"
                if old
                else ""
            )
        )
    config = TrainConfig.from_dict(meta.get("config"), where=f"{where} config")
    files = meta.get("files")
    weights = _WEIGHTS[meta["format"]]
    expected = {weights, STATS_FILE} if config.normalize_obs else {weights}
    if not isinstance(files, dict) or set(files) != expected:
        listed = sorted(files) if isinstance(files, dict) else files
        raise AgentFileError(
            f"{where}: lists files {listed}, expected {sorted(expected)} "
            f"({meta['format']}, normalize_obs={config.normalize_obs})"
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


def actor_keys(algo: str, keys: Any) -> list[str]:
    """The ``state_dict`` keys among ``keys`` of the tensors a policy of ``algo`` uses to act
    (``predict``, deterministic or not): what :func:`write_actor` keeps."""
    prefixes = _ACTOR_PREFIXES.get(algo, ("actor.",))
    return [k for k in keys if k.startswith(prefixes)]


def actor_arrays(policy: Any, algo: str) -> dict[str, np.ndarray]:
    """The actor's tensors of an SB3 policy module as plain arrays (copies), by ``state_dict`` key."""
    state = policy.state_dict()
    return {k: state[k].detach().cpu().numpy().copy() for k in actor_keys(algo, state)}


def npz_bytes(arrays: dict[str, np.ndarray]) -> bytes:
    """An ``.npz`` of plain arrays whose bytes depend on the arrays alone (``np.savez`` stamps each
    member with the time it is written): the same actor, the same file and SHA-256."""
    import zipfile

    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", compression=zipfile.ZIP_DEFLATED) as zf:
        for key in sorted(arrays):
            member = io.BytesIO()
            np.lib.format.write_array(member, np.ascontiguousarray(arrays[key]), allow_pickle=False)
            info = zipfile.ZipInfo(f"{key}.npy", date_time=(1980, 1, 1, 0, 0, 0))
            info.compress_type = zipfile.ZIP_DEFLATED
            zf.writestr(info, member.getvalue())
    return buf.getvalue()


def write_actor(folder: str | Path, policy: Any, meta: dict[str, Any], stats: bytes | None) -> Path:
    """Write an actor-only agent folder (``ACTOR_FORMAT``: ``actor.npz``, ``obs_stats.npz``, then
    ``agent.json`` last, each atomically) from a loaded policy module and the ``agent.json`` of the
    folder it came from (its config, architecture and metrics kept; its ``files`` replaced, the
    full policy's SHA-256 kept as ``trained_policy_sha256``); ``stats``: the ``obs_stats.npz``
    bytes of that folder, copied as they are. Files already holding these bytes are not rewritten."""
    folder = Path(folder)
    arrays = actor_arrays(policy, meta["policy"]["algo"])
    files = {ACTOR_FILE: npz_bytes(arrays)}
    if stats is not None:
        files[STATS_FILE] = stats
    for name, data in files.items():
        if not (folder / name).is_file() or (folder / name).read_bytes() != data:
            atomic_write_bytes(folder / name, data)
    if stats is None:
        (folder / STATS_FILE).unlink(missing_ok=True)
    (folder / POLICY_FILE).unlink(missing_ok=True)  # a whole policy shipped before: replaced
    out = {**meta, "format": ACTOR_FORMAT, "files": {n: _sha256(d) for n, d in files.items()}}
    if POLICY_FILE in meta.get("files", {}):
        out["trained_policy_sha256"] = meta["files"][POLICY_FILE]
    write_json(folder / AGENT_FILE, out)
    return folder / AGENT_FILE


def load_actor(policy: Any, algo: str, path: Path, data: bytes) -> None:
    """Load an ``actor.npz`` (``path``'s bytes in ``data``) into ``policy``: every actor tensor of the
    architecture (:func:`actor_keys`) and nothing else, each of its shape and dtype; the critics stay
    as built (``predict`` never reads them). Anything else raises :class:`AgentFileError`."""
    import torch

    try:
        with np.load(io.BytesIO(data), allow_pickle=False) as npz:
            arrays = {k: np.array(npz[k]) for k in npz.files}
    except (OSError, ValueError, EOFError) as exc:  # also a pickled object array: refused
        raise AgentFileError(f"{path}: not an npz of plain arrays: {exc}") from None
    own = policy.state_dict()
    wanted = actor_keys(algo, own)
    if sorted(arrays) != sorted(wanted):
        extra, missing = sorted(set(arrays) - set(wanted)), sorted(set(wanted) - set(arrays))
        raise AgentFileError(
            f"{path}: does not fit the architecture in {AGENT_FILE} (unexpected {extra}, missing {missing})"
        )
    state = {}
    for key in wanted:
        have, like = arrays[key], own[key]
        dtype = str(like.dtype).removeprefix("torch.")
        if tuple(have.shape) != tuple(like.shape) or str(have.dtype) != dtype:
            raise AgentFileError(
                f"{path}: {key} is {have.dtype}{list(have.shape)}, "
                f"the architecture's {dtype}{list(like.shape)}"
            )
        if have.dtype.kind == "f" and not np.isfinite(have).all():
            raise AgentFileError(f"{path}: {key} holds non-finite values")
        state[key] = torch.from_numpy(have)
    policy.load_state_dict(state, strict=False)  # every actor key is in state (checked above)


def load_policy(path: str | Path, meta: dict[str, Any]) -> Any:
    """The policy module of the agent folder ``path`` (its :func:`read_agent` ``meta``), built and
    its weights loaded, whichever of the two formats it is in; every file checked against its
    SHA-256 in ``agent.json``.

    :raises AgentFileError: a missing, altered or mismatched file"""
    path = Path(path)
    spec = meta.get("policy")
    policy = build_policy(spec, path / AGENT_FILE)
    weights = _WEIGHTS[meta["format"]]
    data = read_checked(path / weights, meta["files"][weights])
    if weights == ACTOR_FILE:
        load_actor(policy, spec["algo"], path / weights, data)
    else:
        load_weights(policy, path / weights, data)
    return policy
