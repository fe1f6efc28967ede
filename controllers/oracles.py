"""Controllers that are told more than a real one may know, behind :func:`make_oracle`.

``NMPC`` (:mod:`nsmooth.controllers.nmpc`, extra ``mpc``): the funnel-constrained nonlinear MPC. It is an
*oracle*: it knows the nominal plant model exactly (friction, deadzone, inertias), previews
the env's reference over its horizon (exact for a fixed reference family), extends the funnel
with the env's funnel rate, and the env waits for every solve (no computation latency). Not the
true plant under ``param_spread`` and not the hidden bristle states: those it observes. Its
numbers bound what a model-based controller could reach, they are not a real-time result.
"""

from __future__ import annotations

from dataclasses import fields
from typing import Any

from .base import NominalPlant, StatefulPolicy

__all__ = ["ORACLES", "make_oracle"]

ORACLES: dict[str, str] = {"NMPC": "funnel-constrained nonlinear MPC on CasADi (extra 'mpc')"}
"""Oracle name → what it is."""


def _task_of(env: Any) -> tuple[Any, Any]:
    """The env's funnel and reference family (public attributes of the nsmooth envs), or
    ``(None, None)`` for a bare :class:`~nsmooth.controllers.base.NominalPlant`."""
    inner = getattr(env, "unwrapped", None)
    if not hasattr(inner, "funnel") and hasattr(env, "envs"):  # SB3 DummyVecEnv
        inner = env.envs[0].unwrapped
    return getattr(inner, "funnel", None), getattr(inner, "reference", None)


def make_oracle(name: str, env: Any, **overrides: Any) -> StatefulPolicy:
    """Oracle ``name`` for ``env`` (an nsmooth env, vector env, SB3 VecEnv or
    :class:`~nsmooth.controllers.base.NominalPlant`).

    :param overrides: for ``NMPC``, any :class:`~nsmooth.controllers.nmpc.NMPCConfig` field
        (``horizon=20``, ``solver="ipopt"``)
    :raises ImportError: ``casadi`` is not installed (the message names the ``mpc`` extra)
    """
    if name not in ORACLES:
        raise ValueError(f"unknown oracle {name!r}; available: {', '.join(ORACLES)}")
    try:
        from .nmpc import NMPC, NMPCConfig
    except ImportError as exc:
        raise ImportError(
            f"{name} needs CasADi: pip install 'nsmooth-envs[mpc]' (the 'mpc' extra); {exc}"
        ) from exc
    known = {f.name for f in fields(NMPCConfig)}
    if set(overrides) - known:
        raise TypeError(
            f"unknown override(s) {sorted(set(overrides) - known)} for {name}; "
            f"NMPCConfig fields: {sorted(known)}"
        )
    funnel, reference = _task_of(env)
    return NMPC(NominalPlant.from_env(env), name, NMPCConfig(**overrides), funnel=funnel, reference=reference)
