"""The compiled closed loop of trained agents (:mod:`nsmooth.agents.rl.loop`) as a
:class:`~nsmooth_envs.closed_loop.Fused`: what ``TrainedAgent.closed_loop`` and
``SeedGroup.closed_loop`` return, and what a failure in it raises or fails.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from nsmooth.agents.rl.actor import Actor
from nsmooth.agents.rl.loop import agent_classical_loop, agent_dsc_loop, agent_loop
from nsmooth.controllers.classical_loop import classical_loop
from nsmooth.controllers.dsc.loop import dsc_loop
from nsmooth_envs.closed_loop import Fused

__all__ = ["agent_fused", "Failure"]


class Failure:
    """What the loop's failure handler reads when the loop stops on a fault: the torques, the base
    controller's torques and loop, the rows refused, the observations and the active rows then."""

    def __init__(self, u: np.ndarray, base_u: np.ndarray | None, base: Any, check: tuple) -> None:
        self.u, self.base_u, self.base = u, base_u, base
        self.refused, self.obs, self.active = check[0], check[1], check[2]

    def base_faults(self, rows: Any) -> np.ndarray | None:
        """The DSC base's fault codes of ``rows`` (``nsmooth.controllers.dsc.FAULTS``), or ``None``
        for another base."""
        if self.base is None or self.base.loop is not dsc_loop:
            return None
        return self.base.state.fault[rows]

    def base_error(self, rows: Any, name: str) -> str | None:
        """The message of the ``FloatingPointError`` a classical base's own ``predict`` raises on
        ``rows`` (a torque not finite), or ``None``."""
        if self.base is None or self.base.loop is not classical_loop:
            return None
        bad = np.flatnonzero(~np.isfinite(self.base_u[rows]).all(axis=1)).tolist()
        return f"{name}: non-finite torque in env(s) {bad} (state unchanged)" if bad else None


def agent_fused(
    head: Any,
    actor: Actor | None,
    seed_of: np.ndarray,
    state: Any,
    group: Callable[[Failure], np.ndarray] | None = None,
) -> Fused | None:
    """The compiled loop of the agents ``head`` stands for (one agent, or a group's seeds alike
    but for their weights) on ``state``'s rows (``state.action``, ``state.count``, ``state.fault``),
    row ``b`` acting by ``actor``'s seed ``seed_of[b]``; ``None`` where there is none (no compiled
    actor, or a base controller without a compiled loop of its kind).

    :param group: a group's failure rule (given the :class:`Failure`: fail the seeds it must,
        return the rows to fail); ``None``: one agent, whose failure raises what its ``predict``
        raises
    """
    if not isinstance(actor, Actor):
        return None
    n = seed_of.shape[0]
    if actor.obs_dim != len(head.plant.obs_names) or actor.action_dim != 2:
        raise ValueError(
            f"{head.name}: an actor of {actor.obs_dim} → {actor.action_dim} values for this plant"
        )
    u, fault = np.zeros((n, 2)), np.zeros(n, dtype=np.int64)
    live = np.ones(n, dtype=np.bool_)
    edges = np.flatnonzero(np.r_[True, seed_of[1:] != seed_of[:-1], True]).astype(np.int64)
    ag = head.kernel_args(state, actor, seed_of)
    base = head.residual
    low, high = head._obs_low, head._obs_high
    base_fused, base_u = None, None
    if base is None:
        loop, ctrl = agent_loop, (ag, u, fault, live, np.zeros((n, 2)))
    else:
        base_fused = base.closed_loop(n) if hasattr(base, "closed_loop") else None
        if base_fused is None:
            return None
        if base_fused.loop is classical_loop:
            loop, base_u = agent_classical_loop, base_fused.args[6]
        elif base_fused.loop is dsc_loop:
            loop, base_u = agent_dsc_loop, base_fused.args[3][0]
        else:
            return None
        ctrl = (ag, u, fault, live, base_fused.args)
        if loop is agent_dsc_loop:
            ctrl = (*ctrl, edges)
        # the base's observation range too (the DSC's funnel), as the base's predict checks it
        low, high = np.maximum(low, base._obs_low), np.minimum(high, base._obs_high)
    dim = len(head.plant.obs_names)
    extra = (np.zeros(n, dtype=np.bool_), np.zeros((n, dim)), np.zeros(n, dtype=np.bool_), group is not None)
    failed = Failure(u, base_u, base_fused, extra[:3])

    def one_agent() -> np.ndarray:  # what the agent's predict raises, or the rows its base zeroed
        rows = np.zeros(n, dtype=bool)
        if base_fused is not None:
            message = failed.base_error(slice(None), base.name)
            if message is not None:
                raise FloatingPointError(message)
            if base_fused.loop is dsc_loop:
                rows = np.asarray(base_fused.failure(), dtype=bool)  # raises as the DSC's predict
                state.fault[:] = base_fused.state.fault
        bad = np.flatnonzero(~np.isfinite(u).all(axis=1)).tolist()
        if bad:
            raise FloatingPointError(f"{head.name}: non-finite torque in env(s) {bad}")
        return rows

    def of_group() -> np.ndarray:
        rows = np.asarray(group(failed), dtype=bool)
        left = failed.active & ~rows & ~np.isfinite(u).all(axis=1)
        if left.any():  # never stepped on silently: the rule must fail every such row
            raise FloatingPointError(
                f"{head.name}: non-finite torque in env(s) {np.flatnonzero(left).tolist()}"
            )
        live[rows] = False
        u[rows] = 0.0
        return rows

    return Fused(
        loop, ctrl, state, u, low, high, 0.5 * head.plant.dt, one_agent if group is None else of_group, extra
    )
