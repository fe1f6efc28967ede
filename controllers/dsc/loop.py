"""The DSC's closed loop compiled with the env's step (:mod:`nsmooth_envs.closed_loop`): what
:func:`nsmooth_envs.evaluation.rollout` runs for a :class:`~nsmooth.controllers.dsc.DSC`, with no
Python per step, bitwise the loop through ``predict``."""

from __future__ import annotations

from nsmooth_envs.closed_loop import ENDED, FAULT, FIRST_ROW, OK, before_control, control_ok, step_and_measure
from nsmooth_envs.compiled import jit

from .kernel import dsc_rows

__all__ = ["dsc_loop"]


@jit
def dsc_loop(k0, k1, last, skip, env, acc, check, ctrl):
    """Steps ``[k0, k1)`` of the DSC and the env together; returns ``(k, code)``
    (:mod:`nsmooth_envs.closed_loop`). ``ctrl = (law, nets, state, out)``: :func:`dsc_rows`'
    groups."""
    obs, reset = check[0], check[1]
    law, nets, state, out = ctrl
    u, fault = out[0], out[2]
    for k in range(k0, k1):
        if not (skip and k == k0):
            code = before_control(env, acc, check)
            if code != OK:
                return k, code
            dsc_rows(FIRST_ROW, obs.shape[0], obs, reset, law, nets, state, out)
            if not control_ok(acc[1], u, fault):
                return k, FAULT
        if step_and_measure(env, u, k, last, acc) == 0:
            return k + 1, ENDED
    return k1, OK
