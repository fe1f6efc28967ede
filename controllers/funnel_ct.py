"""``FUNNEL-CT-KF``: this project's own contender, computed torque on the Kalman estimator that
aims at a point inside the funnel instead of at ``e = 0`` (docs/controllers.md#funnel-ct-kf).

Per joint, at the time ``t⁺ = t + d h`` the command acts (``d`` = the nominal ``action_delay``):

```text
ρ(t)  = ½ + (ρ0 − ½) exp(−λ t),    ρ0 = clip((e(0) − lower(0)) / (upper(0) − lower(0)), ρmin, 1 − ρmin)
e*    = lower + ρ (upper − lower)                       the aim: a fixed place in the funnel, moving
ė*    = lower' + ρ (upper' − lower') + ρ' (upper − lower)      to its centre at rate λ
r     = yd(t⁺) + e*,   ṙ = ẏd(t⁺) + ė*,   r̈ = ÿd + ë*  (ë* from ė* differenced over h)
a*    = r̈ − kp (q̂ − r) − kd (v̂ − ṙ) − ŵ                 kp = ω², kd = 2 ζ ω
ud    = Ĝ(q̂) + M̂(q̂) a*,   u = D̂⁻¹(sat(ud))
```

``q̂, v̂, ŵ``: position, velocity and total disturbance from
:class:`~nsmooth.controllers.estimation.KalmanEstimator`, predicted over the commands in flight.
The sources: computed torque with the nominal ``M̂``, ``Ĝ`` (holding torques, gravity and spring:
docs/model.md#pendulum, #scorbot) and the nominal smooth deadzone inverse ``D̂⁻¹``
(docs/model.md#deadzone-inverse) as in ``CT-FF``; the disturbance cancellation ``−ŵ`` of active
disturbance rejection control (J. Han, IEEE TIE 56(3), 2009), which is also the integral action:
the estimator is fed the saturated, applied torque, so nothing winds up (anti-windup by
construction); the aim ``e*`` is ours: the paper's funnel is asymmetric (``M = 0.2`` on the
pendulum, docs/model.md#funnel), so the funnel's centre has ``(1 + M)/(2M)`` = 3 times the margin
of ``e = 0`` on the narrow side, and keeping the initial error's place ``ρ0`` and moving it to the
centre at rate ``λ`` asks no transient of the loop the funnel does not already ask.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from nsmooth_envs.closed_loop import Fused

from .base import ArrayState, NominalPlant, StatefulPolicy
from .classical import BANDWIDTH_PER_SAMPLE, ZeroTorque
from .dsc.policy import MIN_FUNNEL
from .estimation import EstimatorState, KalmanEstimator, estimated_fused
from .estimation_loop import FUNNEL, FUNNEL_COLUMNS, advance_rows, estimate_rows, funnel_commit, funnel_rows
from .nominal import NominalModel

__all__ = ["FunnelComputedTorque", "FUNNEL_CT_GAINS"]

# Tuned by benchmarks/tune_ours.py on tuning seeds only (results/tuning/<plant>/FUNNEL-CT-KF.json).
FUNNEL_CT_GAINS: dict[str, dict[str, float]] = {
    "pendulum": {"omega": 70.77, "zeta": 1.244, "disturbance_std": 6431.0, "centre_rate": 3.732},
    "scorbot": {"omega": 53.05, "zeta": 1.181, "disturbance_std": 2055.0, "centre_rate": 13.42},
}


class _FunnelState(EstimatorState):
    ARRAYS = ("x", "pending", "started", "rho0", "aim_dot_prev")

    def __init__(self, n: int, delay: int) -> None:
        super().__init__(n, delay)
        self.rho0 = np.full((n, 2), 0.5)
        self.aim_dot_prev = np.zeros((n, 2))


class FunnelComputedTorque(StatefulPolicy):
    """The law of the module docstring (``"FUNNEL-CT-KF"``).

    :param plant: the nominal plant (its delay and encoder are the estimator's)
    :param omega: loop bandwidth ω, rad/s (default: tuned per plant, capped at
        ``BANDWIDTH_PER_SAMPLE / dt``, 40 rad/s at 5 ms, as the classical controllers' defaults)
    :param zeta: damping ζ
    :param disturbance_std: the estimator's σw, rad/s³/√Hz
    :param centre_rate: λ, 1/s: how fast the aim moves from the initial error's place to the centre
    :param rho_min: the aim's smallest distance from a bound, as a fraction of the funnel's width
    :param q_noise: the estimator's q noise std beyond the encoder, rad
    :param v_noise: the estimator's std of a directly measured q̇ (no encoder), rad/s
    :param deadzone_eps: ε of the smooth deadzone inverse, N·m
    """

    _ROLLBACK = True
    _options = (
        "omega",
        "zeta",
        "disturbance_std",
        "centre_rate",
        "rho_min",
        "q_noise",
        "v_noise",
        "deadzone_eps",
    )

    def __init__(
        self,
        plant: NominalPlant,
        name: str | None = None,
        *,
        omega: float | None = None,
        zeta: float | None = None,
        disturbance_std: float | None = None,
        centre_rate: float | None = None,
        rho_min: float = 0.1,
        q_noise: float = 0.0,
        v_noise: float = 1e-3,
        deadzone_eps: float = 0.5,
    ) -> None:
        plant = NominalPlant.from_env(plant)
        super().__init__(plant, name or "FUNNEL-CT-KF")
        if plant.name not in FUNNEL_CT_GAINS:
            raise ValueError(
                f"{self.name}: no tuned gains for plant {plant.name!r}; known: {sorted(FUNNEL_CT_GAINS)}"
            )
        given = {"omega": omega, "zeta": zeta, "disturbance_std": disturbance_std, "centre_rate": centre_rate}
        for key, value in given.items():
            value = FUNNEL_CT_GAINS[plant.name][key] if value is None else value
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"{self.name}: {key} must be finite and > 0, got {value}")
            setattr(self, key, float(value))
        if not 0.0 <= rho_min < 0.5:
            raise ValueError(f"{self.name}: rho_min must be in [0, 0.5), got {rho_min}")
        self.rho_min, self.deadzone_eps = float(rho_min), float(deadzone_eps)
        self.q_noise, self.v_noise = float(q_noise), float(v_noise)
        if omega is None:  # the default loop keeps ω h ≤ 0.2 at a longer period, as the classical ones
            self.omega = min(self.omega, BANDWIDTH_PER_SAMPLE / plant.dt)
        self.kp, self.kd = self.omega**2, 2.0 * self.zeta * self.omega
        self.estimator = KalmanEstimator(
            plant, self.disturbance_std, q_noise=self.q_noise, v_noise=self.v_noise
        )
        self.model = NominalModel(plant, self.deadzone_eps)
        names = plant.obs_names
        self._cols = {f: [names.index(f"{f}_{i}") for i in range(2)] for f in FUNNEL_COLUMNS}
        for i in range(2):  # the funnel contract, as the DSC's: lower < 0 < upper (docs/model.md#funnel)
            self._obs_low[names.index(f"upper_{i}")] = MIN_FUNNEL
            self._obs_high[names.index(f"lower_{i}")] = -MIN_FUNNEL
        self._law_static = (
            np.array([[self._cols[f][j] for f in FUNNEL_COLUMNS] for j in range(2)], dtype=np.int64),
            self._t_col,
            (self.kp, self.kd, self.centre_rate, self.rho_min, self.deadzone_eps),
        )

    def initial_state(self, n: int) -> ArrayState:
        """The estimator's state, the aim's initial place ``ρ0`` and the previous ``ė*`` per env."""
        return _FunnelState(n, self.plant.action_delay)

    def _f(self, obs: np.ndarray, f: str) -> np.ndarray:
        return obs[:, self._cols[f]]

    def _law_args(self, state: Any) -> tuple:
        """The ``law`` group of :func:`~nsmooth.controllers.estimation_loop.funnel_rows` on ``state``."""
        return self._law_static + (
            state.rho0,
            state.aim_dot_prev,
            state.rho0.copy(),
            state.aim_dot_prev.copy(),
        )

    def _compute(self, obs: np.ndarray, state: Any, reset: np.ndarray) -> np.ndarray:
        # the funnel (lower < 0 < upper) is checked by StatefulPolicy.predict, as every entry
        n = obs.shape[0]
        est, u = self.estimator.arguments(n, state), np.empty((n, 2))
        estimate_rows(0, n, obs, reset, est, np.empty_like(obs))
        law = self._law_args(state)
        funnel_rows(0, n, obs, est, law, u)  # the compiled law
        funnel_commit(law)
        advance_rows(0, n, est, u)  # (a torque that is not finite: predict restores the state)
        return u

    def reference_torque(self, obs: np.ndarray, state: Any, reset: np.ndarray) -> np.ndarray:
        """The law as the module docstring writes it, in numpy on the numpy estimator: what the
        compiled law ``predict`` runs is tested against (tests/test_estimation.py)."""
        fresh = reset | (state.started == 0)
        if fresh.any():
            upper, lower = self._f(obs, "upper"), self._f(obs, "lower")
            place = (self._f(obs, "e")[fresh] - lower[fresh]) / (upper[fresh] - lower[fresh])
            state.rho0[fresh] = np.clip(place, self.rho_min, 1.0 - self.rho_min)
        x = self.estimator.update(obs, state, reset)
        u = self.law(obs, x, state, fresh)
        self.estimator.advance(state, u)
        return u

    def closed_loop(self, n: int) -> Fused:
        """The compiled loop of the estimator, the law and an env for ``n`` envs
        (:func:`~nsmooth.controllers.estimation_loop.estimated_loop`)."""
        state = self.state if self.state is not None and self.state.n == n else self._new_state(n)
        self.state = state
        u = np.zeros((n, 2))
        zero = ZeroTorque(self.plant)  # the loop's inner-law slot, unused: of the same types
        inner = zero._kernel_args(n, zero.initial_state(n), u)
        return estimated_fused(self, FUNNEL, n, state, inner, self._law_args(state), u)

    def aim(self, obs: np.ndarray, rho0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(e*, ė*)`` of the module docstring at the observation's time, ``(n, 2)`` each."""
        t = obs[:, self._t_col][:, None]
        upper, lower = self._f(obs, "upper"), self._f(obs, "lower")
        width, width_dot = upper - lower, self._f(obs, "upper_dot") - self._f(obs, "lower_dot")
        decay = np.exp(-self.centre_rate * t)
        rho = 0.5 + (rho0 - 0.5) * decay
        rho_dot = -self.centre_rate * (rho0 - 0.5) * decay
        return lower + rho * width, self._f(obs, "lower_dot") + rho * width_dot + rho_dot * width

    def law(self, obs: np.ndarray, x: np.ndarray, state: Any, fresh: np.ndarray) -> np.ndarray:
        """The torque command ``u (n, 2)`` from the predicted estimate ``x (n, 2, 3)``."""
        h = self.plant.dt
        ahead = self.estimator.delay * h
        aim, aim_dot = self.aim(obs, state.rho0)
        previous = np.where(fresh[:, None], aim_dot, state.aim_dot_prev)
        aim_ddot = (aim_dot - previous) / h
        state.aim_dot_prev[...] = aim_dot
        acc = self._f(obs, "yd_ddot")
        r = (
            self._f(obs, "yd")
            + ahead * self._f(obs, "yd_dot")
            + 0.5 * ahead * ahead * acc
            + aim
            + ahead * aim_dot
        )
        r_dot = self._f(obs, "yd_dot") + ahead * acc + aim_dot
        q_hat, v_hat, w_hat = x[..., 0], x[..., 1], x[..., 2]
        a_star = acc + aim_ddot - self.kp * (q_hat - r) - self.kd * (v_hat - r_dot) - w_hat
        desired = self.model.holding(q_hat) + self.model.inertial(q_hat, a_star)
        return self.model.through_deadzone(self.model.saturated(desired))

    def _config_dict(self) -> dict[str, Any]:
        return {k: getattr(self, k) for k in self._options}
