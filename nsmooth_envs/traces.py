"""The per-step traces :func:`nsmooth_envs.evaluation.rollout` keeps with ``record=True``."""

from __future__ import annotations

import numpy as np

__all__ = ["TRACE_FIELDS", "new_traces", "record_step", "finish_traces"]

TRACE_FIELDS = ("t", "q", "yd", "e", "upper", "lower", "xi", "u", "applied", "friction", "violation")
"""Per-step traces ``rollout(..., record=True)`` keeps, each ``(T, n, 2)`` (``t``: ``(T,)``)."""


def new_traces(total: int, n: int) -> dict[str, np.ndarray]:
    """Zeroed traces of ``total`` steps of ``n`` episodes (:data:`TRACE_FIELDS`)."""
    traces = {
        f: np.zeros((total, n, 2), dtype=bool if f == "violation" else np.float64)
        for f in TRACE_FIELDS
        if f != "t"
    }
    traces["t"] = np.zeros(total)
    return traces


_INFO_TRACES = (
    ("e", "tracking_error"),
    ("upper", "funnel_upper"),
    ("lower", "funnel_lower"),
    ("xi", "xi"),
    ("u", "commanded_torque"),
    ("applied", "applied_torque"),
    ("friction", "friction_torque"),
    ("violation", "violation"),
)


def record_step(traces, k, info, obs, q_cols, yd_cols, dt) -> None:
    """Step ``k``'s values of every trace, from the step's ``info`` and observation."""
    traces["t"][k] = (k + 1) * dt
    traces["q"][k] = obs[:, q_cols]
    traces["yd"][k] = obs[:, yd_cols]
    for name, key in _INFO_TRACES:
        traces[name][k] = np.asarray(info[key]).reshape(-1, 2)


def finish_traces(traces: dict[str, np.ndarray], steps: np.ndarray) -> None:
    """Cut the traces at the longest episode; shorter ones repeat their last values, and an
    episode that failed before its first step (no values of its own: what the env did after is
    not the policy's) is zeros, as the compiled loop leaves it."""
    longest = int(steps.max()) if steps.size else 0
    for name in list(traces):
        traces[name] = traces[name][:longest]
    for b, s in enumerate(steps):
        if 0 <= s < longest:
            for name, arr in traces.items():
                if name != "t":
                    arr[s:, b] = arr[s - 1, b] if s > 0 else 0
