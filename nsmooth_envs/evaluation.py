"""Roll any ``predict()`` policy out on an nsmooth env and compute the episode metrics from ``info``.

``rollout(policy, env)`` runs controllers, stable-baselines3 models and plain callables alike,
on a single env or on a vector env (then one episode per sub-env, all in one batch: the way to
run a Monte-Carlo study). Metrics are defined once, in :class:`MetricAccumulator`, which
consumes one step of ``info`` at a time (so a 1000-episode batch needs no traces in memory) and
is also what :func:`episode_metrics` feeds a recorded trace through.

Metric definitions (per episode; ``j`` = output/joint; steps are the env steps taken, ``t_k = k dt``
for ``k = 1 … T``, i.e. the states after each action; the reset state is not counted):

* ``rms_e[j]`` — ``sqrt(mean_k e_j(t_k)²)``, rad, over the whole episode;
* ``rms_e_ss[j]`` — the same over steps with ``t_k > transient`` (default 2 s; NaN if none);
* ``max_abs_e_ss[j]`` — ``max |e_j|`` over those steps, rad;
* ``max_xi[j]`` — ``max ξ_j`` (``info["xi"]``; ≥ 1 means outside the funnel);
* ``violation_steps`` — steps in which any output violates the funnel (``info["violation"]``);
  ``violation_fraction`` = ``violation_steps / T``; ``violation_fraction_ss`` — the same over the
  steady-state steps (NaN if none); ``first_exit_s`` — ``t_k`` of the first such step (NaN if
  none);
* ``failed`` — the episode terminated on a physical failure (``termination_reason`` of
  ``nonfinite_state`` or ``joint_limit``) or the policy raised;
* ``rms_u[j]`` — RMS of the commanded torque (``info["commanded_torque"]``, after saturation), N·m;
* ``tv_u[j]`` — total variation ``Σ_k |u_j(t_k) − u_j(t_{k−1})|`` of the commanded torque, N·m
  (chattering: a smooth torque has a small TV, a relay a huge one);
* ``peak_u[j]`` — ``max |u_j|``, N·m;
* ``saturated_fraction`` — the share of steps in which some joint's commanded torque is at its
  bound ``|u_j| = u_max`` (the env's action bound; NaN when the accumulator is not told
  ``u_max``): with ``tv_u``, what tells a smooth loop from a bang-bang one that also keeps the
  error small;
* ``steps``, ``seconds`` — episode length; ``termination_reason`` — ``""`` if truncated.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from . import closed_loop
from .closed_loop import Fused, accumulate
from .task import TERMINATION_REASONS
from .traces import TRACE_FIELDS, finish_traces, new_traces, record_step

__all__ = [
    "rollout",
    "Rollout",
    "MetricAccumulator",
    "episode_metrics",
    "FunctionPolicy",
    "violating",
    "rms_over_joints",
    "METRICS",
    "TRACE_FIELDS",
]

METRICS = (
    "rms_e",
    "rms_e_ss",
    "max_abs_e_ss",
    "max_xi",
    "violation_steps",
    "violation_fraction",
    "violation_fraction_ss",
    "first_exit_s",
    "failed",
    "rms_u",
    "tv_u",
    "peak_u",
    "saturated_fraction",
    "steps",
    "seconds",
)
"""Names of the episode metrics (see the module docstring for each definition)."""


_FAILURES = ("nonfinite_state", "joint_limit")


class FunctionPolicy:
    """Wrap ``fn(obs) -> action`` (batched or not) as a ``predict`` policy."""

    def __init__(self, fn: Callable[[np.ndarray], Any]) -> None:
        self.fn = fn

    def predict(
        self, observation: Any, state: Any = None, episode_start: Any = None, deterministic: bool = True
    ) -> tuple[np.ndarray, Any]:
        """``(fn(observation), state)``: the wrapped function's action as float64; ``state``
        is passed through, ``episode_start`` and ``deterministic`` are ignored."""
        return np.asarray(self.fn(observation), dtype=np.float64), state


class MetricAccumulator:
    """Streaming episode metrics for ``n`` episodes run side by side; the one definition.

    :param n: episodes (rows)
    :param dt: control period, s
    :param transient: steady state is ``t > transient``, s
    :param u_max: the torque bound (the env's action bound), N·m: steps at it count as saturated
        (``None``: ``saturated_fraction`` is NaN)
    """

    def __init__(self, n: int, dt: float, transient: float = 2.0, u_max: float | None = None) -> None:
        if not transient >= 0:
            raise ValueError(f"transient must be >= 0 s, got {transient}")
        if u_max is not None and not (math.isfinite(u_max) and u_max > 0):
            raise ValueError(f"u_max must be a positive number of N·m, got {u_max}")
        self.n, self.dt, self.transient = n, float(dt), float(transient)
        self.u_max = None if u_max is None else float(u_max)
        # the bound a saturated step reaches (the env clips to exactly ±u_max; a rounding's margin)
        self._u_bound = math.inf if u_max is None else float(u_max) * (1.0 - 1e-12)
        self.saturated_steps = np.zeros(n, dtype=np.int64)
        self.steps = np.zeros(n, dtype=np.int64)
        self.steps_ss = np.zeros(n, dtype=np.int64)
        self.sum_e2 = np.zeros((n, 2))
        self.sum_e2_ss = np.zeros((n, 2))
        self.max_abs_e_ss = np.zeros((n, 2))
        self.max_xi = np.zeros((n, 2))
        self.violation_steps = np.zeros(n, dtype=np.int64)
        self.violation_steps_ss = np.zeros(n, dtype=np.int64)
        self.first_exit = np.full(n, np.nan)
        self.failed = np.zeros(n, dtype=bool)
        self.reason = np.full(n, "", dtype=object)
        self.sum_u2 = np.zeros((n, 2))
        self.tv_u = np.zeros((n, 2))
        self.peak_u = np.zeros((n, 2))
        self._u_prev = np.zeros((n, 2))  # the reset torque: the first step's variation counts from 0
        self.active = np.ones(n, dtype=bool)
        self.sums = (
            self.steps,
            self.steps_ss,
            self.sum_e2,
            self.sum_e2_ss,
            self.max_abs_e_ss,
            self.max_xi,
            self.violation_steps,
            self.violation_steps_ss,
            self.first_exit,
            self.sum_u2,
            self.tv_u,
            self.peak_u,
            self._u_prev,
            self.saturated_steps,
        )
        """The running sums and extremes, in the order the compiled update takes them."""

    @property
    def u_bound(self) -> float:
        """The torque magnitude from which a step counts as saturated (``u_max`` less a rounding's
        margin; inf without ``u_max``)."""
        return self._u_bound

    def restart(self, rows: Any) -> None:
        """Start new episodes in ``rows`` (their metrics count from zero again)."""
        for arr in self.sums:
            arr[rows] = np.nan if arr is self.first_exit else 0
        self.failed[rows], self.reason[rows], self.active[rows] = False, "", True

    def update(self, info: dict[str, Any], terminated: np.ndarray, truncated: np.ndarray) -> np.ndarray:
        """Count one env step of every active row; rows whose episode ended become inactive.

        :return: the rows that ended at this step
        """
        terminated = np.asarray(terminated, dtype=bool).reshape(-1)
        truncated = np.asarray(truncated, dtype=bool).reshape(-1)
        ended = self.active & (terminated | truncated)
        failed_now = self.active & terminated
        accumulate(
            0,
            self.n,
            np.asarray(info["tracking_error"], dtype=np.float64).reshape(-1, 2),
            np.asarray(info["xi"], dtype=np.float64).reshape(-1, 2),
            np.asarray(info["violation"], dtype=bool).reshape(-1, 2),
            np.asarray(info["commanded_torque"], dtype=np.float64).reshape(-1, 2),
            self.active,
            self.dt,
            self.transient,
            self._u_bound,
            self.sums,
        )
        if failed_now.any():
            reasons = np.asarray(info.get("termination_reason", np.full(self.n, "")), dtype=object)
            reasons = reasons.reshape(-1)
            for b in np.flatnonzero(failed_now):
                self.reason[b] = str(reasons[b])
                self.failed[b] |= self.reason[b] in _FAILURES
        self.active &= ~ended
        return ended

    def ended_with(self, status: np.ndarray) -> None:
        """The episodes that terminated with these status codes (0: not terminated, as a compiled
        loop records them): their ``termination_reason``, failed on a physical failure."""
        for b in np.flatnonzero(status):
            self.reason[b] = TERMINATION_REASONS[int(status[b])]
            self.failed[b] |= self.reason[b] in _FAILURES

    def mark_failed(self, rows: Any, reason: str) -> None:
        """The policy raised: these rows failed with ``reason`` and stop counting."""
        self.failed[rows] = True
        self.reason[rows] = reason
        self.active[rows] = False

    def result(self) -> dict[str, np.ndarray]:
        """``{metric: (n, ...)}`` (:data:`METRICS` plus ``termination_reason``)."""
        steps = np.maximum(self.steps, 1)[:, None]
        with np.errstate(invalid="ignore", divide="ignore"):
            rms_ss = np.where(
                self.steps_ss[:, None] > 0,
                np.sqrt(self.sum_e2_ss / np.maximum(self.steps_ss, 1)[:, None]),
                np.nan,
            )
        out = {
            "rms_e": np.sqrt(self.sum_e2 / steps),
            "rms_e_ss": rms_ss,
            "max_abs_e_ss": np.where(self.steps_ss[:, None] > 0, self.max_abs_e_ss, np.nan),
            "max_xi": self.max_xi.copy(),
            "violation_steps": self.violation_steps.copy(),
            "violation_fraction": self.violation_steps / np.maximum(self.steps, 1),
            "violation_fraction_ss": np.where(
                self.steps_ss > 0, self.violation_steps_ss / np.maximum(self.steps_ss, 1), np.nan
            ),
            "first_exit_s": self.first_exit.copy(),
            "failed": self.failed.copy(),
            "rms_u": np.sqrt(self.sum_u2 / steps),
            "tv_u": self.tv_u.copy(),
            "peak_u": self.peak_u.copy(),
            "saturated_fraction": (
                self.saturated_steps / np.maximum(self.steps, 1)
                if self.u_max is not None
                else np.full(self.n, np.nan)
            ),
            "steps": self.steps.copy(),
            "seconds": self.steps * self.dt,
            "termination_reason": self.reason.copy(),
        }
        empty = self.steps == 0  # e.g. the policy raised on its first call: nothing measured
        if empty.any():
            for key in (
                "rms_e",
                "rms_e_ss",
                "max_abs_e_ss",
                "max_xi",
                "violation_fraction",
                "violation_fraction_ss",
                "rms_u",
                "tv_u",
                "peak_u",
                "saturated_fraction",
            ):
                out[key] = out[key].astype(np.float64)
                out[key][empty] = np.nan
        return out


def episode_metrics(
    trace: dict[str, np.ndarray],
    dt: float,
    transient: float = 2.0,
    termination_reason: str = "",
    u_max: float | None = None,
) -> dict[str, Any]:
    """Metrics of one recorded episode ``{"e", "xi", "violation", "u": (T, 2)}`` (steps 1…T),
    through the same :class:`MetricAccumulator` the rollouts use (``u_max``: the torque bound)."""
    acc = MetricAccumulator(1, dt, transient, u_max)
    steps = len(trace["e"])
    for k in range(steps):
        last = k == steps - 1
        info = {
            "tracking_error": trace["e"][k][None],
            "xi": trace["xi"][k][None],
            "violation": trace["violation"][k][None],
            "commanded_torque": trace["u"][k][None],
            "termination_reason": np.array([termination_reason]),
        }
        acc.update(info, np.array([last and bool(termination_reason)]), np.array([last]))
    return {k: v[0] for k, v in acc.result().items()}


def violating(metrics: dict[str, Any]) -> np.ndarray:
    """Per episode, whether it left the funnel: a violating step, or a failed episode (a failure
    violates). The one rule every report counts by (the comparison's table, the benchmark's
    cells, the Monte-Carlo figure, the sweeps)."""
    failed = np.asarray(metrics["failed"], dtype=bool)
    return (np.asarray(metrics["violation_steps"]) > 0) | failed


def rms_over_joints(rms_per_joint: Any) -> np.ndarray:
    """The RMS over both joints of per-joint RMS values ``(..., 2)``: the square root of the mean
    of their squares (NaN where a joint's is NaN), the one a report quotes for "RMS error"."""
    with np.errstate(invalid="ignore"):
        return np.sqrt(np.mean(np.asarray(rms_per_joint, dtype=np.float64) ** 2, axis=-1))


@dataclass
class Rollout:
    """What :func:`rollout` returns.

    :ivar metrics: ``{metric: (n_episodes, ...)}``
    :ivar traces: ``{field: (T, n_episodes, 2)}`` if recorded (steps after an episode ended hold
        its last values; ``metrics["steps"]`` says where each ends), else empty
    :ivar errors: ``{episode: message}`` for episodes whose policy raised
    """

    metrics: dict[str, np.ndarray]
    traces: dict[str, np.ndarray] = field(default_factory=dict)
    errors: dict[int, str] = field(default_factory=dict)
    dt: float = 0.0


def _is_vector(env: Any) -> bool:
    return hasattr(env, "num_envs") and hasattr(env, "single_action_space")


def rollout(
    policy: Any,
    env: Any,
    *,
    seed: int | None = 0,
    options: dict | None = None,
    transient: float = 2.0,
    record: bool = False,
    max_steps: int | None = None,
    deterministic: bool = True,
    progress: Callable[[int, int], None] | None = None,
) -> Rollout:
    """Run one episode per env (``num_envs`` at once for a vector env) and measure it.

    :param policy: anything with ``predict(obs, state, episode_start, deterministic)`` (a
        controller, an SB3 model) or a callable ``fn(obs) -> action``
    :param env: an nsmooth env (``gymnasium.make``) or vector env (``gymnasium.make_vec``)
    :param seed: reset seed (vector env: env ``k`` gets ``seed + k``)
    :param options: reset options
    :param transient: the steady state starts after this many seconds
    :param record: keep per-step traces (:data:`TRACE_FIELDS`); costs memory ``~ 90 B`` per
        step and env
    :param max_steps: stop after this many steps (default: the episode length)
    :param progress: ``progress(step, total)`` called every 100 steps
    :return: :class:`Rollout`; a policy that raises ends its episodes as ``failed`` with the
        error in ``errors`` (the rollout itself does not raise)
    """
    if not hasattr(policy, "predict"):
        if not callable(policy):
            raise TypeError(f"policy must have predict() or be callable, got {type(policy).__name__}")
        policy = FunctionPolicy(policy)
    vector = _is_vector(env)
    n = env.num_envs if vector else 1
    inner = env.unwrapped
    dt = float(inner.dt)
    total = inner.episode_steps if max_steps is None else int(max_steps)
    obs, _ = env.reset(seed=seed, options=options)
    space = env.single_action_space if vector else env.action_space
    acc = MetricAccumulator(n, dt, transient, u_max=float(np.max(np.abs(space.high))))
    core = closed_loop.core_of(env)
    fused = None if core is None or not hasattr(policy, "closed_loop") else policy.closed_loop(n)
    if fused is not None:  # the policy's compiled loop: no Python per step
        how = {"vector": vector, "shape": env.action_space.shape, "progress": progress, "record": record}
        return _rollout_compiled(fused, core, policy, obs, acc, total, how)
    traces = new_traces(total, n) if record else {}
    errors: dict[int, str] = {}
    state, episode_start = None, np.ones(n, dtype=bool)
    names = inner.obs_names
    q_cols = [names.index("q_0"), names.index("q_1")]
    yd_cols = [names.index("yd_0"), names.index("yd_1")]
    for k in range(total):
        action, state = _act(
            policy,
            obs,
            state,
            episode_start if vector else episode_start[0],
            deterministic,
            env.action_space.shape,
            acc,
            errors,
        )
        if action is None:
            break
        episode_start = np.zeros(n, dtype=bool)
        obs, _, terminated, truncated, info = env.step(action)
        infos_b = _batched(info, vector)
        if record:
            record_step(traces, k, infos_b, np.atleast_2d(obs), q_cols, yd_cols, dt)
        acc.update(infos_b, np.atleast_1d(terminated), np.atleast_1d(truncated) | (k == total - 1))
        if progress is not None and (k % 100 == 99 or k == total - 1):
            progress(k + 1, total)
        if not acc.active.any():
            break
    metrics = acc.result()
    if record:
        finish_traces(traces, metrics["steps"])
    return Rollout(metrics, traces, errors, dt)


def _act(
    policy: Any,
    obs: Any,
    state: Any,
    episode_start: Any,
    deterministic: bool,
    shape: tuple,
    acc: MetricAccumulator,
    errors: dict[int, str],
) -> tuple[np.ndarray | None, Any]:
    """One call of the policy in :func:`rollout`: ``(action, state)``, or ``(None, state)`` when it
    raised or returned a non-finite action (every active episode then fails with the error). Rows
    a controller in safe mode flags in ``state.fault`` fail as "controller fault"."""
    try:
        action, state = policy.predict(
            obs, state=state, episode_start=episode_start, deterministic=deterministic
        )
        action = np.asarray(action, dtype=np.float64).reshape(shape)
        if not np.all(np.isfinite(action)):
            raise ValueError(f"policy returned a non-finite action {action.tolist()}")
    except Exception as exc:  # a policy that raises fails its episodes, the run goes on
        _fail_active(acc, errors, exc)
        return None, state
    fault = getattr(state, "fault", None)  # a controller in safe mode flags rows it zeroed
    if fault is not None:
        _fail_faulted(acc, errors, np.asarray(fault).reshape(-1) != 0)
    return action, state


def _fail_active(acc: MetricAccumulator, errors: dict[int, str], exc: BaseException) -> None:
    """The policy raised ``exc``: every active episode fails with it."""
    message = f"{type(exc).__name__}: {exc}"
    for b in np.flatnonzero(acc.active):
        errors[int(b)] = message
    acc.mark_failed(acc.active.copy(), message)


def _fail_faulted(acc: MetricAccumulator, errors: dict[int, str], faulted: np.ndarray) -> None:
    """A controller in safe mode zeroed the ``faulted`` rows: their active episodes fail."""
    rows = acc.active & faulted
    if rows.any():
        for b in np.flatnonzero(rows):
            errors[int(b)] = "controller fault (non-finite internal state)"
        acc.mark_failed(rows, "controller fault")


def _rollout_compiled(
    fused: Fused, core: Any, policy: Any, obs: Any, acc: MetricAccumulator, total: int, how: dict
) -> Rollout:
    """:func:`rollout` through the policy's compiled loop (:mod:`nsmooth_envs.closed_loop`): the
    same metrics, traces (``how["record"]``) and failures as the loop through ``predict``."""
    errors: dict[int, str] = {}
    traces = closed_loop.new_traces(total, core.n, how["record"])
    rows = np.array(obs, dtype=np.float64, ndmin=2, order="C")  # the loop steps it in place

    def refused(seen: np.ndarray) -> None:  # predict raises on it, as the loop through it would
        action, _ = _act(
            policy, seen if how["vector"] else seen[0], fused.state, False, True, how["shape"], acc, errors
        )
        if action is not None:  # the compiled check and predict's disagree: never silent
            _fail_active(acc, errors, ValueError("observation outside the policy's range"))

    end_code = closed_loop.run(
        fused,
        core,
        rows,
        acc,
        total,
        {
            "progress": how["progress"],
            "refused": refused,
            "failed": lambda exc: _fail_active(acc, errors, exc),
            "faulted": lambda faulted: _fail_faulted(acc, errors, faulted),
        },
        traces,
    )
    acc.ended_with(end_code)
    metrics = acc.result()
    kept = closed_loop.traces_of(traces) if how["record"] else {}
    if kept:
        finish_traces(kept, metrics["steps"])
    return Rollout(metrics, kept, errors, acc.dt)


def _batched(info: dict[str, Any], vector: bool) -> dict[str, Any]:
    """A single env's ``info`` with a leading batch axis of one (a vector env's as it is)."""
    if vector:
        return info
    return {k: np.asarray(v)[None] for k, v in info.items() if not k.startswith("_")}
