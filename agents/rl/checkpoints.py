"""A training run's checkpoints: taken at SB3's rollout boundaries, each a complete folder
(written under a temporary name and renamed), the newest ``keep_checkpoints`` kept; a plain-RL
checkpoint also holds ``resume_state.npz`` / ``.json`` (the training envs' state and every random
generator, no pickle), so that a resumed run is bitwise the uninterrupted one; ``curve.csv``
(:class:`Curve`), cut back to the checkpoint's step on resume; and the checks of a run folder
before a run starts (never overwritten silently, ``--resume`` only continues the same run, and a
run killed before its first checkpoint starts again from step 0: :func:`unstarted_run`)."""

from __future__ import annotations

import csv
import io
import json
import os
import random
import secrets
import shutil
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from nsmooth.agents.rl.agent_file import ObsStats
from nsmooth.agents.rl.config import TrainConfig
from nsmooth_envs.files import atomic_path, atomic_write_bytes, atomic_write_text, fsync_dir, write_json

__all__ = [
    "RunState",
    "checkpoints",
    "latest_checkpoint",
    "read_run",
    "check_out",
    "unstarted_run",
    "Curve",
    "CURVE_HEADER",
    "save_checkpoint",
    "prune_checkpoints",
    "tracking_venv",
    "resume_state",
    "restore_resume_state",
    "RUN_FILES",
]


RUN_FILES = (
    "config.json",
    "agent.json",
    "curve.csv",
    "policy.pth",
    "obs_stats.npz",
    "checkpoints",
    "tb",
    "model.zip",
    "vecnormalize.pkl",
)
"""What a run writes (and the older format's files): a folder holding any of them holds a run."""


CURVE_HEADER = (
    "timesteps,wall_s,violation_fraction,violation_fraction_ss,inside_fraction_ss,rms_e_ss_1,"
    "rms_e_ss_2,failed,penalty"
)


class Curve:
    """``curve.csv``: the evaluations, rewritten atomically on every row.

    :param upto: resuming at this step: keep the rows up to it (a fresh run: ``None``, no rows)
    """

    def __init__(self, path: Path, upto: int | None = None) -> None:
        self.path, self.lines = path, [CURVE_HEADER]
        if upto is not None and path.exists():
            old = path.read_text().splitlines()
            if old and old[0] != CURVE_HEADER:
                raise ValueError(f"{path}: not a curve of this trainer (header {old[0]!r})")
            try:
                self.lines += [line for line in old[1:] if line and int(line.split(",")[0]) <= upto]
            except ValueError:
                raise ValueError(f"{path}: a row without an integer step") from None
        self._write()

    def add(self, row: Sequence[Any]) -> None:
        """Append one evaluation row."""
        buf = io.StringIO()
        csv.writer(buf, lineterminator="").writerow(row)
        self.lines.append(buf.getvalue())
        self._write()

    def steps(self) -> list[int]:
        """The step of each row."""
        return [int(line.split(",")[0]) for line in self.lines[1:]]

    def _write(self) -> None:
        atomic_write_text(self.path, "\n".join(self.lines) + "\n")


@dataclass
class RunState:
    """Where a run is: agent steps done, the cost-penalty multiplier, wall seconds trained so far."""

    step: int = 0
    lam: float = 0.0
    wall_s: float = 0.0


def checkpoints(out: Path) -> list[Path]:
    """The complete checkpoints of the run in ``out`` (``out/checkpoints/step_<n>``), oldest first."""
    found = [p for p in (out / "checkpoints").glob("step_*") if p.is_dir() and p.name[5:].isdigit()]
    return sorted(found, key=lambda p: int(p.name[5:]))


def latest_checkpoint(out: str | Path) -> Path | None:
    """The newest complete checkpoint folder under ``out/checkpoints`` (``None``: there is none)."""
    found = checkpoints(Path(out))
    return found[-1] if found else None


def read_run(checkpoint: Path) -> dict[str, Any]:
    """A checkpoint's ``run.json`` (run id, step, config), checked; ``ValueError`` naming the file
    if it is unreadable or not a run record."""
    path = checkpoint / "run.json"
    try:
        run = json.loads(path.read_text())
        ok = isinstance(run, dict) and isinstance(run.get("step"), int) and isinstance(run.get("run_id"), str)
    except (OSError, UnicodeDecodeError, ValueError) as exc:
        raise ValueError(f"{path}: not readable ({type(exc).__name__}: {exc})") from None
    if not ok or not isinstance(run.get("config"), dict):
        raise ValueError(f"{path}: not a checkpoint's run record (run_id, step, config)")
    return run


UNSTARTED_FILES = ("config.json", "curve.csv", "checkpoints", "tb")
"""What a run killed before its first checkpoint leaves: its config, the evaluations and the
TensorBoard logs of the steps it lost, no complete checkpoint."""


def unstarted_run(config: TrainConfig) -> bool:
    """Whether ``config.out`` holds this very run (``config.json`` of the same
    :attr:`TrainConfig.run_id`) killed before its first checkpoint: nothing of it can be continued,
    so it starts again from step 0 (:func:`check_out` lets it; the trainer clears what it left)."""
    out = Path(config.out)
    present = [name for name in RUN_FILES if (out / name).exists()]
    if "config.json" not in present or set(present) - set(UNSTARTED_FILES) or latest_checkpoint(out):
        return False
    try:
        saved = TrainConfig.from_dict(json.loads((out / "config.json").read_text()), str(out / "config.json"))
    except (OSError, UnicodeDecodeError, ValueError):
        return False
    return saved.run_id == config.run_id


def _other_run(config: TrainConfig) -> str:
    """What the folder of a run that is not ``config``'s holds, in words."""
    path = Path(config.out) / "config.json"
    try:
        saved = json.loads(path.read_text())
        differing = ", ".join(config.differences(saved)) if isinstance(saved, dict) else ""
    except (OSError, UnicodeDecodeError, ValueError):
        return "a run whose config.json is missing or unreadable"
    return f"another run (differing: {differing or 'its config.json'})"


def check_out(config: TrainConfig, resume: bool = False, overwrite: bool = False) -> Path | None:
    """Check that training ``config`` into ``config.out`` is allowed; writes nothing.

    A folder holding this same run killed before its first checkpoint (:func:`unstarted_run`) is
    allowed with or without ``resume``: the run starts again from step 0, as it would have.

    :return: the checkpoint to resume (``resume``), else ``None``
    :raises FileExistsError: the folder holds a run and neither ``resume`` nor ``overwrite``
    :raises FileNotFoundError: ``resume`` without a checkpoint (nor an unstarted run)
    :raises ValueError: ``resume`` from another run's checkpoint, or past ``timesteps``
    """
    out = Path(config.out)
    if resume and overwrite:
        raise ValueError("resume and overwrite exclude each other")
    if overwrite or unstarted_run(config):
        return None
    present = [name for name in RUN_FILES if (out / name).exists()]
    if not resume:
        if present:
            raise FileExistsError(
                f"{out} holds a run ({', '.join(present)}): resume it, overwrite it "
                "(--resume / --overwrite) or train into another folder"
            )
        return None
    checkpoint = latest_checkpoint(out)
    if checkpoint is None:
        if not present:
            raise FileNotFoundError(
                f"{out / 'checkpoints'}: no checkpoint to resume and no run there; train without --resume"
            )
        raise FileNotFoundError(
            f"{out / 'checkpoints'}: no checkpoint to resume, and {out} holds {_other_run(config)} "
            f"({', '.join(present)}): --overwrite to replace it, or another folder"
        )
    run = read_run(checkpoint)
    if run["run_id"] != config.run_id:
        differing = ", ".join(config.differences(run["config"])) or "hyperparameter settings"
        raise ValueError(
            f"{checkpoint / 'run.json'}: a checkpoint of another run (differing: {differing}); "
            "resume with that run's settings, or --overwrite / another folder"
        )
    if int(run["step"]) > config.timesteps:
        raise ValueError(f"{checkpoint}: the run is at step {run['step']}, past timesteps={config.timesteps}")
    return checkpoint


def save_checkpoint(model: Any, out: str | Path, config: TrainConfig, state: RunState) -> Path:
    """Write ``out/checkpoints/step_<N>/`` (a temporary folder renamed into place complete)."""
    root = Path(out) / "checkpoints"
    root.mkdir(parents=True, exist_ok=True)
    final = root / f"step_{state.step}"
    if final.is_dir():  # this step is saved already (the last periodic checkpoint, then the end)
        return final
    tmp = root / f".partial-step_{state.step}-{secrets.token_hex(4)}"
    tmp.mkdir()  # (mkdtemp would make it 0700)
    try:
        with atomic_path(tmp / "model.zip") as path:
            model.save(path)
        if getattr(model, "replay_buffer", None) is not None:
            with atomic_path(tmp / "replay_buffer.pkl") as path:
                model.save_replay_buffer(path)
        venv = model.get_vec_normalize_env()
        if venv is not None:
            atomic_write_bytes(tmp / "obs_stats.npz", ObsStats.from_vec_normalize(venv).to_bytes())
        exact = resume_state(model)
        if exact is not None:
            arrays, meta = exact
            buf = io.BytesIO()
            np.savez(buf, **arrays)
            atomic_write_bytes(tmp / "resume_state.npz", buf.getvalue())
            write_json(tmp / "resume_state.json", meta)
        write_json(
            tmp / "run.json",
            {
                "run_id": config.run_id,
                "step": state.step,
                "lam": state.lam,
                "wall_s": state.wall_s,
                "exact": exact is not None,
                "config": asdict(config),
            },
        )
        os.replace(tmp, final)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    fsync_dir(root)
    prune_checkpoints(Path(out), config.keep_checkpoints)
    return final


def prune_checkpoints(out: Path, keep: int) -> None:
    """Remove all but the newest ``keep`` checkpoints (``0``: keep all). Each old folder is first
    renamed out of the ``step_*`` names (atomic), then deleted: a kill mid-way leaves a
    ``.stale-*`` folder, never a half-deleted folder that looks like a checkpoint."""
    if keep <= 0:
        return
    root = out / "checkpoints"
    for old in checkpoints(out)[:-keep]:
        stale = root / f".stale-{old.name}-{secrets.token_hex(4)}"
        os.replace(old, stale)
        shutil.rmtree(stale, ignore_errors=True)


def tracking_venv(env: Any) -> Any:
    """The :class:`nsmooth.agents.rl.vec_env.TrackingVecEnv` under a vec env's wrappers (``None``: a
    wrapper stack of single envs, which has no snapshot)."""
    from nsmooth.agents.rl.vec_env import TrackingVecEnv

    while env is not None and not isinstance(env, TrackingVecEnv):
        env = getattr(env, "venv", None)
    return env


def resume_state(model: Any) -> tuple[dict[str, np.ndarray], dict[str, Any]] | None:
    """What continues a run bitwise beyond SB3's own files, taken at a rollout boundary: the
    training envs' state (``TrackingVecEnv.get_state``) and every random generator training
    draws from (numpy's global one: replay sampling, minibatch order, TD3's action noise;
    torch's: SAC's and PPO's action sampling; Python's; the action space's: the warm-up's random
    actions). Arrays for an ``.npz`` (no pickle) and plain values for a JSON file; ``None`` when
    the envs are a wrapper stack (residual, cost penalty), which has no snapshot."""
    import torch

    venv = tracking_venv(model.get_env())
    if venv is None:
        return None
    env = venv.get_state()
    np_state = np.random.get_state(legacy=False)  # noqa: NPY002 (the generator SB3 draws from)
    arrays = {f"env.{name}": value for name, value in env["core"]["arrays"].items()}
    arrays["numpy.key"] = np.asarray(np_state["state"]["key"])
    arrays["torch"] = torch.get_rng_state().numpy()
    version, internal, gauss = random.getstate()
    meta = {
        "env": {k: v for k, v in env["core"].items() if k != "arrays"} | {"returns": env["returns"]},
        "numpy": {
            "pos": int(np_state["state"]["pos"]),
            "has_gauss": int(np_state["has_gauss"]),
            "gauss": float(np_state["gauss"]),
        },
        "python": [version, list(internal), gauss],
        "action_space": model.action_space.np_random.bit_generator.state,
    }
    return arrays, meta


def restore_resume_state(model: Any, checkpoint: str | Path) -> None:
    """Put the model's training envs and the random generators where :func:`resume_state` found
    them (the checkpoint's ``resume_state.npz`` / ``.json``; the arrays read without pickle).

    :raises ValueError: unreadable files, or a state of other envs
    """
    import torch

    checkpoint = Path(checkpoint)
    try:
        with np.load(checkpoint / "resume_state.npz", allow_pickle=False) as data:
            arrays = {name: data[name] for name in data.files}
        meta = json.loads((checkpoint / "resume_state.json").read_text())
        env, nps = meta["env"], meta["numpy"]
        core = {k: v for k, v in env.items() if k != "returns"}
        core["arrays"] = {name[4:]: value for name, value in arrays.items() if name.startswith("env.")}
        venv = tracking_venv(model.get_env())
        if venv is None:
            raise ValueError("the run's envs are not a TrackingVecEnv")
        venv.set_state({"core": core, "returns": env["returns"]})
        legacy = {"key": arrays["numpy.key"], "pos": nps["pos"]}
        legacy_state = {
            "bit_generator": "MT19937",
            "state": legacy,
            "has_gauss": nps["has_gauss"],
            "gauss": nps["gauss"],
        }
        np.random.set_state(legacy_state)  # noqa: NPY002 (SB3 draws from the legacy generator)
        torch.set_rng_state(torch.from_numpy(arrays["torch"].copy()))
        version, internal, gauss = meta["python"]
        random.setstate((version, tuple(internal), gauss))
        model.action_space.np_random.bit_generator.state = meta["action_space"]
    except (OSError, KeyError, TypeError, ValueError, RuntimeError) as exc:
        raise ValueError(
            f"{checkpoint}: its resume state does not apply ({type(exc).__name__}: {exc})"
        ) from None
