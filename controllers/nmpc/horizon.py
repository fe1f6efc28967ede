"""What the NMPC sees over its horizon: the funnel's bounds and the reference (numpy only).

* **Funnel**: ``ψ(t) = (ψ0 − ψss) e^(−a t) + ψss`` on a fixed branch, so each bound ``β(t)``
  (upper or lower) satisfies ``β(t + τ) = β(t) + β̇(t) (1 − e^(−a τ)) / a``: the observed bound
  and its observed slope (``upper_i``, ``upper_dot_i``, ... of the observation) and the funnel's
  rate ``a`` give the bounds over the horizon exactly, on whichever branch the episode is.
* **Reference**: the controller is an *oracle* for it: a fixed reference family (the paper's
  sines, and every benchmark scenario that keeps them) is previewed exactly from its
  coefficients, which the controller was given with the env; a random family's per-episode
  coefficients are not public, so its preview is the observed ``(yd, ẏd, ÿd)`` extrapolated at
  constant acceleration. A preview whose value at ``t`` does not match the observed ``yd`` (to
  :data:`PREVIEW_TOLERANCE`) is replaced by the extrapolation too, and counted.
"""

from __future__ import annotations

import numpy as np

from nsmooth_envs.references import Reference

__all__ = ["funnel_horizon", "extrapolated_reference", "ReferencePreview", "PREVIEW_TOLERANCE"]

PREVIEW_TOLERANCE = 1e-9
"""rad: how closely a previewed ``yd(t)`` must match the observed one to be trusted."""


def funnel_horizon(bound: np.ndarray, bound_dot: np.ndarray, a: float, tau: np.ndarray) -> np.ndarray:
    """A funnel bound ``τ`` seconds ahead from its value and slope now (the module docstring).

    :param bound: ``(n, 2)`` observed bound (upper or lower), rad
    :param bound_dot: ``(n, 2)`` its observed slope, rad/s
    :param a: the funnel's convergence rate, 1/s (``a = 0``: a constant funnel)
    :param tau: ``(N,)`` times ahead, s
    :return: ``(n, N, 2)``
    """
    tau = np.asarray(tau, dtype=np.float64)
    ramp = tau if a == 0 else -np.expm1(-a * tau) / a
    return bound[:, None, :] + bound_dot[:, None, :] * ramp[None, :, None]


def extrapolated_reference(
    yd: np.ndarray, yd_dot: np.ndarray, yd_ddot: np.ndarray, tau: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """``(yd, ẏd)`` ``τ`` ahead at constant acceleration, each ``(n, N, 2)``."""
    tau = np.asarray(tau, dtype=np.float64)[None, :, None]
    y, v, a = yd[:, None, :], yd_dot[:, None, :], yd_ddot[:, None, :]
    return y + v * tau + 0.5 * a * tau * tau, v + a * tau


class ReferencePreview:
    """The reference over the horizon (the module docstring): exact for a fixed family,
    extrapolated otherwise.

    :param family: the env's reference family (``env.unwrapped.reference``), or None (always
        extrapolate)
    """

    def __init__(self, family: Reference | None) -> None:
        self.family = family
        self.coefficients = (
            None
            if family is None or family.random
            else np.asarray(family.sample(np.random.default_rng(0), 0.0), dtype=np.float64)
        )
        self.extrapolated = 0
        """Rows × solves whose preview was extrapolated (a random family, or a mismatch)."""

    @property
    def exact(self) -> bool:
        """Whether the preview is the reference itself (a fixed family)."""
        return self.coefficients is not None

    def __call__(
        self, t: np.ndarray, observed: tuple[np.ndarray, np.ndarray, np.ndarray], tau: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """``(yd, ẏd)``, each ``(n, N, 2)``, at ``t + τ`` for rows at times ``t (n,)``.

        :param observed: the observed ``(yd, ẏd, ÿd)``, each ``(n, 2)``
        """
        n = len(t)
        fallback = extrapolated_reference(*observed, tau)
        if not self.exact:
            self.extrapolated += n
            return fallback
        times = (np.asarray(t, dtype=np.float64)[:, None] + np.concatenate([[0.0], tau])[None, :]).ravel()
        y, v, _ = self.family.evaluate(times, self.coefficients)
        y, v = y.reshape(n, -1, 2), v.reshape(n, -1, 2)
        bad = np.any(np.abs(y[:, 0] - observed[0]) > PREVIEW_TOLERANCE, axis=1)
        if bad.any():
            self.extrapolated += int(bad.sum())
            y[bad, 1:], v[bad, 1:] = fallback[0][bad], fallback[1][bad]
        return y[:, 1:], v[:, 1:]
