"""What a step hands out: one env's ``info`` from the kernel's info block
(:func:`info_from_block`) and a step's ``(reward, terminated, truncated, status)``
(:func:`step_outcome`), the same for the single env, the vector env and
``nsmooth.agents.rl.vec_env`` (docs/design.md#env-contract)."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

from .task import INFO, INFO_SLICES, STATUS

if TYPE_CHECKING:
    from .core import TrackingCore

__all__ = ["info_from_block", "step_outcome", "folded_periods", "INFO_ARRAY_KEYS"]

# --- the env kwargs' ranges (checked at construction, never per step) ---------------------------

INFO_ARRAY_KEYS = (
    "tracking_error",
    "funnel_upper",
    "funnel_lower",
    "xi",
    "commanded_torque",
    "applied_torque",
    "friction_torque",
)
"""The ``info`` entries that are float arrays ``(2,)`` per env (``violation`` is bool, ``cost`` a
float)."""
_ARRAY_SLICES = tuple((key, INFO_SLICES[key]) for key in INFO_ARRAY_KEYS)
_STATUS, _REWARD, _COST, _OK = INFO.status, INFO.reward, INFO.cost, STATUS.ok  # read per step
_VIOLATION = INFO_SLICES["violation"]


def info_from_block(column: np.ndarray) -> dict[str, Any]:
    """One env's ``info`` from its column ``block[:, k]`` of the kernel's info block: every key of
    the env card's ``## Info`` but ``termination_reason`` (see :func:`step_outcome`)."""
    info: dict[str, Any] = {key: column[where] for key, where in _ARRAY_SLICES}
    info["violation"] = column[_VIOLATION].astype(bool)  # exactly 0.0 or 1.0
    info["cost"] = column[_COST]  # np.float64, like every other entry
    return info


def folded_periods(taken: int, terminated: bool, repeat: int, left: int) -> int:
    """The periods an action repeat's step folds its rewards over: the ``taken`` ones, and where
    the episode terminated also the ``left`` ones the terminal charge stands for, at most
    ``repeat`` (an agent step's reward stays the mean of the periods it spans). Scalars; the vector
    form is :func:`step_outcome`'s."""
    return min(repeat, taken + max(left, 0)) if terminated else taken


def step_outcome(
    core: TrackingCore,
    block: np.ndarray,
    held: np.ndarray | None = None,
    k: int | None = None,
    repeat: int = 1,
) -> tuple[Any, Any, Any, Any]:
    """What a step's info block means: ``(reward, terminated, truncated, status)``.

    :param held: control periods each env took in the step (action repeat): the reward is then
        the mean over them, as ``nsmooth.agents.rl.wrappers.ActionRepeat`` folds it
        (:func:`folded_periods`)
    :param k: one env's index: Python scalars for that env (numpy on one-element arrays costs
        microseconds, a third of a single env's step); ``None``: arrays ``(n,)`` of every env
    :param repeat: the periods an action was held for
    """
    if k is not None:  # one env's column, as Python scalars (ndarray.item: no NumPy scalar made)
        status, reward = int(block.item(_STATUS, k)), block.item(_REWARD, k)
        steps = core.steps.item(k)
        if held is not None:
            reward = reward / folded_periods(held.item(k), status != _OK, repeat, core.n_steps - steps)
        return reward, status != _OK, steps >= core.n_steps, status
    status, reward = block[_STATUS].astype(np.int64), block[_REWARD]
    if held is not None:
        charged = np.minimum(repeat, held + np.maximum(core.n_steps - core.steps, 0))  # folded_periods
        reward = reward / np.where(status != _OK, charged, held)
    return reward, status != _OK, core.steps >= core.n_steps, status
