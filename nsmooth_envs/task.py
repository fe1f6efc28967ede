"""The task, per lane: what the agent observes, what it is paid, when its episode ends.

Pure functions on scalars (compiled and inlined into :mod:`nsmooth_envs.kernel`, callable from
Python too) and the two tables from which every offset is generated:

* :data:`OBS_NAMES`: the observation, per joint :data:`OBS_PER_JOINT`, then ``t``;
  :data:`OBS` holds each per-joint field's index for joint 0 (joint ``i`` adds
  ``i * OBS.per_joint``), ``OBS.t`` and ``OBS.size``.
* :data:`INFO_FIELDS`: the per-step info block the kernel writes, fields first ``(fields, n)``;
  ``INFO`` holds each field's first row, ``INFO_SLICES`` its rows. The fields the
  observation writes come first (``INFO.observed`` of them), then the ones the step writes
  (reward, status); a table that mixes them is refused at import.

Reward (the env card, ``## Rewards``), one of :data:`REWARD_TYPES`, minus
``EFFORT_WEIGHT · mean((u/u_max)²)`` in both:

* ``"funnel"`` (the default): per joint ``1 − ξ²`` inside the funnel and ``−VIOLATION_PENALTY``
  on or outside it: outside, no signal of how far out.
* ``"shaped"``: per joint ``1 + ln(1 − ξ²) / BARRIER_SPAN`` inside, floored at 0 (the barrier
  Lyapunov function's ``ln(1 − ξ²)``: 1 at the centre, falling steeply towards the edge, 0 from
  ``ξ ≈ 0.974``), and ``−1 − min(ξ − 1, DISTANCE_SPAN) / DISTANCE_SPAN`` outside (−1 on the bound,
  down to −2 at ``ξ = 1 + DISTANCE_SPAN``): how far out the joint is.

Inside always beats outside whatever the torque. A terminating step is charged the worst step
reward of its type (:func:`worst_step_reward`) for every step left (discounted by the env's
``charge_discount``, :func:`terminal_charge`), so ending an episode early (falling, or violating
with ``terminate_on_violation``) never pays.
"""

from __future__ import annotations

import math
from collections import namedtuple

import numpy as np

from .compiled import jit_inline

__all__ = [
    "OBS_PER_JOINT",
    "OBS_NAMES",
    "OBS",
    "INFO_FIELDS",
    "INFO",
    "INFO_SLICES",
    "SENSOR",
    "STATUS",
    "TERMINATION_REASONS",
    "VIOLATION_PENALTY",
    "EFFORT_WEIGHT",
    "WORST_STEP_REWARD",
    "REWARD_TYPES",
    "BARRIER_SPAN",
    "DISTANCE_SPAN",
    "reward_kind",
    "worst_step_reward",
    "joint_reward",
    "reward",
    "physical_status",
    "episode_status",
    "terminal_charge",
    "quantise",
    "write_observation",
    "write_info",
    "write_time",
]

# --- the tables ---------------------------------------------------------------------------------

OBS_PER_JOINT = (
    "q",
    "qdot",
    "yd",
    "yd_dot",
    "yd_ddot",
    "e",
    "e_dot",
    "upper",
    "lower",
    "upper_dot",
    "lower_dot",
)
OBS_NAMES: tuple[str, ...] = tuple(f"{f}_{i}" for i in range(2) for f in OBS_PER_JOINT) + ("t",)
OBS = namedtuple("ObsOffsets", [*OBS_PER_JOINT, "per_joint", "t", "size"])(
    *range(len(OBS_PER_JOINT)), len(OBS_PER_JOINT), len(OBS_NAMES) - 1, len(OBS_NAMES)
)
"""Indices of the observation fields (joint 0; joint ``i`` adds ``i * OBS.per_joint``)."""

INFO_FIELDS: tuple[tuple[str, int, str], ...] = (
    # name, rows (2: one per joint), who writes it: the observation or the step
    ("tracking_error", 2, "observe"),
    ("funnel_upper", 2, "observe"),
    ("funnel_lower", 2, "observe"),
    ("xi", 2, "observe"),
    ("violation", 2, "observe"),
    ("cost", 1, "observe"),
    ("commanded_torque", 2, "observe"),
    ("applied_torque", 2, "observe"),
    ("friction_torque", 2, "observe"),
    ("reward", 1, "step"),
    ("status", 1, "step"),
)
"""The info block's fields, fields first: the vector env reads a field of every env as one
contiguous row (a column of a row-major block touched a cache line per env)."""


def _offsets(fields: tuple[tuple[str, int, str], ...]) -> tuple[tuple, dict[str, slice]]:
    writers = [writer for _, _, writer in fields]
    if writers != sorted(writers, key=("observe", "step").index):
        raise ImportError("INFO_FIELDS: the observation's fields must all come before the step's")
    starts, slices, pos = [], {}, 0
    for name, width, _ in fields:
        starts.append(pos)
        slices[name] = slice(pos, pos + width)
        pos += width
    observed = sum(width for _, width, writer in fields if writer == "observe")
    table = namedtuple("InfoOffsets", [name for name, _, _ in fields] + ["observed", "size"])
    return table(*starts, observed, pos), slices


INFO, INFO_SLICES = _offsets(INFO_FIELDS)

SENSOR = namedtuple("SensorOffsets", "std_q std_qdot resolution size")(0, 1, 2, 3)
"""The measurement model's entries (``TrackingCore.sensor``): noise stds of q (rad) and q̇
(rad/s), the encoder's resolution (rad per count; 0: no encoder, q and q̇ measured directly)."""

STATUS = namedtuple("Status", "ok nonfinite_state joint_limit funnel_violation")(0, 1, 2, 3)
"""Status codes the kernel writes into ``info`` (0: the episode goes on)."""
TERMINATION_REASONS = ("", "nonfinite_state", "joint_limit", "funnel_violation")
"""``info["termination_reason"]`` by status code."""

VIOLATION_PENALTY = 1.0
EFFORT_WEIGHT = 0.01
WORST_STEP_REWARD = -(2 * VIOLATION_PENALTY + EFFORT_WEIGHT)
"""The worst reward one step of the ``"funnel"`` reward can give."""
REWARD_TYPES = ("funnel", "shaped")
"""The env's ``reward_type`` values; the kernel takes the index."""
BARRIER_SPAN = 3.0
"""``"shaped"``: ``ln(1 − ξ²)`` from 0 to ``−BARRIER_SPAN`` maps a joint's reward from 1 to 0."""
DISTANCE_SPAN = 4.0
"""``"shaped"``: ``ξ − 1`` from 0 to ``DISTANCE_SPAN`` maps a joint's reward from −1 to −2."""


def reward_kind(reward_type: str) -> int:
    """The kernel's index of ``reward_type`` (one of :data:`REWARD_TYPES`)."""
    if reward_type not in REWARD_TYPES:
        raise ValueError(
            f"reward_type must be one of {', '.join(map(repr, REWARD_TYPES))}, got {reward_type!r}"
        )
    return REWARD_TYPES.index(reward_type)


# --- reward and episode end -------------------------------------------------------------------


@jit_inline
def worst_step_reward(kind):
    """The worst reward one step of reward type ``kind`` can give (every joint at its floor,
    full torque)."""
    if kind == 1:
        return -(4.0 * VIOLATION_PENALTY + EFFORT_WEIGHT)
    return WORST_STEP_REWARD


@jit_inline
def joint_reward(kind, xi, violation):
    """One joint's share of the reward (``violation`` is 1.0 or 0.0; ``xi ≥ 0``)."""
    if kind == 1:
        if violation > 0.0:
            return -VIOLATION_PENALTY * (1.0 + min(xi - 1.0, DISTANCE_SPAN) / DISTANCE_SPAN)
        return max(1.0 + math.log(max(1.0 - xi * xi, 1e-300)) / BARRIER_SPAN, 0.0)
    return -VIOLATION_PENALTY if violation > 0.0 else 1.0 - xi * xi


@jit_inline
def reward(kind, xi1, xi2, violation1, violation2, u1, u2, u_max):
    """One step's reward of reward type ``kind``: the joints' shares (:func:`joint_reward`) minus
    ``EFFORT_WEIGHT · mean((u/u_max)²)``."""
    r = -EFFORT_WEIGHT * 0.5 * ((u1 / u_max) ** 2 + (u2 / u_max) ** 2)
    return r + joint_reward(kind, xi1, violation1) + joint_reward(kind, xi2, violation2)


@jit_inline
def physical_status(finite, q1, q2, joint_limit):
    """Status after a control period: ``nonfinite_state`` if the state is not finite, else
    ``joint_limit`` if a joint is past ``joint_limit`` (rad), else ``ok``."""
    if not finite:
        return STATUS.nonfinite_state
    if abs(q1) > joint_limit or abs(q2) > joint_limit:
        return STATUS.joint_limit
    return STATUS.ok


@jit_inline
def episode_status(physical, cost, terminate_on_violation):
    """The step's status: the physical one, or ``funnel_violation`` if the episode ends on a
    violation (``terminate_on_violation``) and ``cost > 0``."""
    if physical == STATUS.ok and terminate_on_violation and cost > 0.0:
        return STATUS.funnel_violation
    return physical


@jit_inline
def terminal_charge(status, steps_left, kind, discount):
    """What a terminating step is charged on top of its reward (0 while the episode goes on): the
    worst step reward of reward type ``kind`` for each of the ``n`` steps left, discounted by
    ``discount`` per step from the next one, ``r_worst Σ_{i=1..n} γ^i``: every step left in
    full at ``γ = 1`` (the default), nothing at ``γ = 0``, and in between what staying at the floor
    to the episode's end is worth to an agent that discounts at ``γ`` (an undiscounted charge sets
    a critic's targets far outside the range of its returns: docs/rl.md#diagnosis)."""
    if status == STATUS.ok:
        return 0.0
    n = max(steps_left, 0)
    if discount == 1.0:
        return worst_step_reward(kind) * n
    return worst_step_reward(kind) * discount * (1.0 - discount**n) / (1.0 - discount)


# --- observation and info, written into fields-first lane blocks ------------------------------


@jit_inline
def quantise(q, resolution):
    """An encoder's reading of the angle ``q``: the nearest multiple of ``resolution`` (rad per
    count) [A17]."""
    return resolution * np.floor(q / resolution + 0.5)


@jit_inline
def write_observation(ob, stride, j, i, measured, reference, funnel):
    """Joint ``i``'s observation fields of lane ``j`` into the fields-first block ``ob``
    (field ``k`` at ``ob[k * stride + j]``).

    :param measured: ``(q, qdot)`` as measured (with noise), rad, rad/s
    :param reference: ``(yd, yd_dot, yd_ddot)``
    :param funnel: ``(upper, lower, upper_dot, lower_dot)``
    """
    q, v = measured
    yd, yd_dot, yd_ddot = reference
    upper, lower, upper_dot, lower_dot = funnel
    o = i * OBS.per_joint
    ob[(o + OBS.q) * stride + j], ob[(o + OBS.qdot) * stride + j] = q, v
    ob[(o + OBS.yd) * stride + j], ob[(o + OBS.yd_dot) * stride + j] = yd, yd_dot
    ob[(o + OBS.yd_ddot) * stride + j] = yd_ddot
    ob[(o + OBS.e) * stride + j], ob[(o + OBS.e_dot) * stride + j] = q - yd, v - yd_dot
    ob[(o + OBS.upper) * stride + j], ob[(o + OBS.lower) * stride + j] = upper, lower
    ob[(o + OBS.upper_dot) * stride + j], ob[(o + OBS.lower_dot) * stride + j] = upper_dot, lower_dot


@jit_inline
def write_time(ob, stride, j, t):
    """Lane ``j``'s time ``t`` (s) into the observation block."""
    ob[OBS.t * stride + j] = t


@jit_inline
def write_info(ib, stride, j, i, e, bounds, xi, torques):
    """Joint ``i``'s info fields of lane ``j`` (true values, not the measurements) into the
    fields-first block ``ib``; ``violation`` is written as exactly 1.0 or 0.0.

    :param e: tracking error, rad
    :param bounds: ``(upper, lower)``, rad
    :param xi: the normalised error
    :param torques: ``(commanded, applied, friction)``, N·m
    """
    upper, lower = bounds
    commanded, applied, friction = torques
    ib[(INFO.tracking_error + i) * stride + j], ib[(INFO.funnel_upper + i) * stride + j] = e, upper
    ib[(INFO.funnel_lower + i) * stride + j], ib[(INFO.xi + i) * stride + j] = lower, xi
    ib[(INFO.violation + i) * stride + j] = 1.0 if xi >= 1.0 else 0.0
    ib[(INFO.commanded_torque + i) * stride + j] = commanded
    ib[(INFO.applied_torque + i) * stride + j] = applied
    ib[(INFO.friction_torque + i) * stride + j] = friction
