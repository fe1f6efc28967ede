"""The sensor side as a reusable part: a Kalman state and disturbance estimator with a delay
predictor, and :class:`Estimated`, which puts it in front of any contender (docs/controllers.md#estimation).

The estimator (:class:`KalmanEstimator`) runs, per joint ``i``, a steady-state Kalman filter on
the nominal model with an extended (disturbance) state, the "extended state observer" of Han's
active disturbance rejection control (J. Han, IEEE TIE 56(3), 2009) written as a Kalman filter
(Kalman, J. Basic Eng. 1960):

```text
x = [q, v, w],   q̈ = a(q, τ) + w,   a(q, τ) = M̂(q)⁻¹ (τ − Ĝ(q))        (nominal model)
x[k+1] = A x[k] + B a_k,   A = [[1, h, h²/2], [0, 1, h], [0, 0, 1]],   B = [h²/2, h, 0]
y[k]   = q[k] (+ v[k] where the env measures q̇ directly)
```

``w`` is the total disturbance (the acceleration the nominal model misses: a ±30 % plant,
friction, the deadzone's true width, the coupling the model gets wrong), driven by a random walk
of std ``disturbance_std · √h`` per step. ``τ`` is the torque the actuator applies over the
period, known to the controller: the command it issued ``action_delay`` periods earlier, through
the saturation and the **nominal** deadzone ``D̂`` (docs/model.md#deadzone); what the true
deadzone does otherwise ends in ``w``. The measurement noise of q is the encoder's
quantisation, std ``δ/√12`` (Widrow's model of a fine quantiser), and the sensor's white noise
``σn`` the plant states (``NominalPlant.obs_noise``: its data sheet), independent:
``σq = √(δ²/12 + σn²)``, or ``q_noise`` if larger; q̇'s is the stated one, or ``v_noise`` if
larger. Under an encoder the env's q̇ is the difference of two readings (no information beyond
q) and is not used.
``M̂``, ``Ĝ``: the nominal mass matrix and holding torques (docs/model.md#pendulum, #scorbot).

The gain ``L`` is the steady-state one of the filter's discrete Riccati equation
(``scipy.linalg.solve_discrete_are``) with ``Q = σw² h G Gᵀ``, ``G = [h³/6, h²/2, h]`` and
``R = diag(σq², σv²)``; per step: ``x̂ ← x̂⁻ + L (y − C x̂⁻)`` (measurement update), then the
delay predictor ``x̂(k+d) = (A·+B a)^d x̂`` over the ``d`` commands still in flight (a Smith
predictor's model half, O. J. M. Smith, 1957), then the time update ``x̂⁻ ← A x̂ + B a`` with
the torque that acts over the coming period.

Batched: the state is per env (:class:`EstimatorState`), reset where ``episode_start`` (the
first estimate is the measured q, ``v`` the measured q̇ or 0, ``w = 0``). Non-finite input is
refused by the policy (docs/design.md#policy-contract) before any state moves.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np
from scipy.linalg import solve_discrete_are

from nsmooth_envs.closed_loop import Fused
from nsmooth_envs.nonsmooth import deadzone

from .base import ArrayState, NominalPlant, StatefulPolicy
from .classical import ClassicalPolicy
from .estimation_loop import EST_COLUMNS, INNER, advance_rows, estimate_rows, estimated_loop
from .nominal import NominalModel

__all__ = [
    "KalmanEstimator",
    "EstimatorState",
    "Estimated",
    "ESTIMATORS",
    "kalman_gain",
    "blind_plant",
    "placeholder_law",
    "estimated_fused",
    "non_finite_failure",
]

ESTIMATORS = ("kalman",)
"""Names :class:`Estimated` and ``controllers.make(..., estimator=...)`` take."""


def kalman_gain(h: float, disturbance_std: float, q_std: float, v_std: float | None) -> np.ndarray:
    """The steady-state measurement-update gain ``L (3, m)`` of the module docstring's filter.

    :param h: period, s
    :param disturbance_std: σw, rad/s³ per √Hz (the random walk of the disturbance)
    :param q_std: σq, rad
    :param v_std: σv, rad/s (``None``: q̇ not measured, ``m = 1``)
    """
    a = np.array([[1.0, h, h * h / 2], [0.0, 1.0, h], [0.0, 0.0, 1.0]])
    c = np.eye(3)[:1] if v_std is None else np.eye(3)[:2]
    g = np.array([[h**3 / 6], [h * h / 2], [h]])
    q = disturbance_std**2 * h * (g @ g.T) + 1e-18 * np.eye(3)  # (a floor keeps the DARE regular)
    r = np.diag([q_std**2] if v_std is None else [q_std**2, v_std**2])
    p = solve_discrete_are(a.T, c.T, q, r)  # the prior covariance
    return p @ c.T @ np.linalg.inv(c @ p @ c.T + r)


class EstimatorState(ArrayState):
    """Per env: the estimate ``x (n, 2, 3)`` = ``[q, v, w]`` per joint (after the last time
    update, i.e. the prior of the next measurement), the last ``d + 1`` applied torques
    ``pending (n, d+1, 2)`` (oldest first: between calls, ``pending[:, 0]`` is the one that acted
    over the period just ended, ``pending[:, 1:]`` the ``d`` still in flight), and ``started (n,)``."""

    ARRAYS = ("x", "pending", "started")

    def __init__(self, n: int, delay: int) -> None:
        self.x = np.zeros((n, 2, 3))
        self.pending = np.zeros((n, delay + 1, 2))
        self.started = np.zeros(n)


class KalmanEstimator:
    """The estimator of the module docstring for one :class:`NominalPlant`.

    :param plant: the nominal plant (its ``dt``, ``encoder_resolution``, ``action_delay`` and model)
    :param disturbance_std: σw, rad/s³/√Hz: how fast the disturbance may move (larger: a faster,
        noisier estimate)
    :param q_noise: std of the q measurement beyond the encoder's quantisation, rad
    :param v_noise: std of a directly measured q̇, rad/s (used without an encoder)
    """

    def __init__(
        self, plant: NominalPlant, disturbance_std: float = 3e3, q_noise: float = 0.0, v_noise: float = 1e-3
    ) -> None:
        for name, value in (("disturbance_std", disturbance_std), ("q_noise", q_noise), ("v_noise", v_noise)):
            if not (np.isfinite(value) and value >= 0):
                raise ValueError(f"KalmanEstimator: {name} must be finite and >= 0, got {value}")
        if disturbance_std <= 0:
            raise ValueError("KalmanEstimator: disturbance_std must be > 0")
        self.plant, self.h, self.delay = plant, float(plant.dt), int(plant.action_delay)
        self.disturbance_std, self.q_noise, self.v_noise = (
            float(disturbance_std),
            float(q_noise),
            float(v_noise),
        )
        self.uses_velocity = plant.encoder_resolution == 0.0
        q_sensor, v_sensor = plant.obs_noise  # the data sheet's white noise (0: none stated)
        q_std = max(float(np.hypot(plant.encoder_resolution / np.sqrt(12.0), q_sensor)), self.q_noise, 1e-7)
        v_std = max(self.v_noise, v_sensor, 1e-6)
        self.gain = kalman_gain(self.h, self.disturbance_std, q_std, v_std if self.uses_velocity else None)
        self.model = NominalModel(plant)
        names = plant.obs_names
        self._q = [names.index(f"q_{i}") for i in range(2)]
        self._v = [names.index(f"qdot_{i}") for i in range(2)]

    def initial_state(self, n: int) -> EstimatorState:
        """A fresh state for ``n`` envs (filled at the first measurement)."""
        return EstimatorState(n, self.delay)

    def arguments(self, n: int, state: EstimatorState) -> tuple:
        """The ``est`` group of the compiled estimator (:mod:`nsmooth.controllers.estimation_loop`)
        on ``state``'s arrays, with fresh scratch for ``n`` envs."""
        if self._static is None:
            gain = np.zeros((3, 2))
            gain[:, : self.gain.shape[1]] = self.gain
            m = self.model
            names = self.plant.obs_names
            cols = np.array(
                [[names.index(f"{f}_{j}") for f in EST_COLUMNS] for j in range(2)], dtype=np.int64
            )
            dz = np.array([m.dr, m.dl, m.mr, m.ml], dtype=np.float64).reshape(4, 2)
            self._static = (
                gain,
                self.h,
                self.delay,
                m.spec.plant_id,
                m.flat_params,
                dz,
                float(self.plant.torque_limit),
                self.uses_velocity,
                cols,
            )
        scratch = (np.zeros((n, 2, 3)), np.zeros(n, dtype=np.bool_), np.zeros((n, 2, 3)))
        return self._static + (state.x, state.pending, state.started) + scratch

    _static: tuple | None = None

    def acceleration(self, q: np.ndarray, torque: np.ndarray) -> np.ndarray:
        """``a = M̂(q)⁻¹ (τ − Ĝ(q))`` for ``q``, ``τ`` of shape ``(n, 2)``, rad/s²."""
        return np.linalg.solve(
            self.model.spec.mass_matrix(q, self.model.params), (torque - self.model.holding(q))[..., None]
        )[..., 0]

    def _step(self, x: np.ndarray, torque: np.ndarray) -> np.ndarray:
        """One period of the model from ``x (n, 2, 3)`` under ``torque (n, 2)``."""
        h = self.h
        a = self.acceleration(x[..., 0], torque) + x[..., 2]
        out = x.copy()
        out[..., 0] += h * x[..., 1] + 0.5 * h * h * a
        out[..., 1] += h * a
        return out

    def applied(self, command: np.ndarray) -> np.ndarray:
        """The torque a command ``(n, 2)`` applies through the saturation and the nominal deadzone."""
        m, u_max = self.model, self.plant.torque_limit
        return deadzone(np.clip(command, -u_max, u_max), m.dr, m.dl, m.mr, m.ml)

    def update(self, obs: np.ndarray, state: EstimatorState, reset: np.ndarray) -> np.ndarray:
        """Take the measurement in ``obs (n, obs_dim)``: returns the estimate predicted over the
        commands in flight, ``(n, 2, 3)`` = ``[q, v, w]`` at the time the next command acts."""
        q = obs[:, self._q]
        fresh = reset | (state.started == 0)
        if fresh.any():
            state.x[fresh] = 0.0
            state.x[fresh, :, 0] = q[fresh]
            state.x[fresh, :, 1] = obs[fresh][:, self._v] if self.uses_velocity else 0.0
            state.pending[fresh] = 0.0  # the env applies zero torque before the first command [A16]
            state.started[fresh] = 1.0
        innovation = q - state.x[..., 0]
        if self.uses_velocity:
            innovation = np.stack([innovation, obs[:, self._v] - state.x[..., 1]], axis=-1)
        else:
            innovation = innovation[..., None]
        state.x += np.einsum("sm,njm->njs", self.gain, innovation)
        ahead = state.x
        for j in range(1, self.delay + 1):  # the commands in flight
            ahead = self._step(ahead, state.pending[:, j])
        return ahead

    def advance(self, state: EstimatorState, command: np.ndarray) -> None:
        """Record the command just issued ``(n, 2)`` and run the time update with the torque
        that acts over the coming period (the oldest pending one after the shift: the command
        issued ``d`` periods ago, the one just issued without a delay)."""
        state.pending[:, :-1] = state.pending[:, 1:]
        state.pending[:, -1] = self.applied(command)
        state.x[...] = self._step(state.x, state.pending[:, 0])


def blind_plant(plant: NominalPlant) -> NominalPlant:
    """The plant an estimated controller's inner policy is built for: no delay, no encoder
    (the estimator has predicted over the one and filtered the other)."""
    return dataclasses.replace(plant, action_delay=0, encoder_resolution=0.0)


class _EstimatedState(ArrayState):
    ARRAYS = ("x", "pending", "started", "inner")

    def __init__(self, est: EstimatorState, inner: ArrayState) -> None:
        self.x, self.pending, self.started = est.x, est.pending, est.started
        self.inner_state = inner
        self.inner = np.zeros(est.x.shape[0])

    def copy(self) -> _EstimatedState:
        new = super().copy()
        new.inner_state = self.inner_state.copy()
        return new


class Estimated(StatefulPolicy):
    """Any contender behind the estimator: ``Estimated(make_inner, plant)`` builds the inner policy
    with ``make_inner`` on :func:`blind_plant` and feeds it the observation with ``q``, ``q̇``,
    ``e``, ``ė`` replaced by the estimates predicted to the time its command acts, and ``yd``,
    ``ẏd`` extrapolated to that time (constant ``ÿd``).

    :param make_inner: ``NominalPlant -> StatefulPolicy``
    :param plant: the nominal plant (with the env's delay and encoder)
    :param estimator_options: :class:`KalmanEstimator` keywords
    """

    def __init__(
        self, make_inner: Any, plant: NominalPlant, name: str | None = None, **estimator_options: Any
    ) -> None:
        plant = NominalPlant.from_env(plant)
        self.inner = make_inner(blind_plant(plant))
        super().__init__(plant, name or f"{self.inner.name}+KF")
        self.estimator = KalmanEstimator(plant, **estimator_options)
        names = plant.obs_names
        self._cols = {
            f: [names.index(f"{f}_{i}") for i in range(2)]
            for f in ("q", "qdot", "yd", "yd_dot", "yd_ddot", "e", "e_dot")
        }

    def initial_state(self, n: int) -> ArrayState:
        """The estimator's state and the inner policy's."""
        return _EstimatedState(self.estimator.initial_state(n), self.inner._new_state(n))

    def _compute(self, obs: np.ndarray, state: Any, reset: np.ndarray) -> np.ndarray:
        n = obs.shape[0]
        est, seen = self.estimator.arguments(n, state), np.empty_like(obs)
        estimate_rows(0, n, obs, reset, est, seen)  # the estimator's state is only read here
        inner_before = state.inner_state.copy()
        try:
            u, state.inner_state = self.inner.predict(seen, state.inner_state, reset)
        except Exception:
            state.inner_state = inner_before
            raise
        if not np.isfinite(u).all():  # predict raises; nothing moved
            state.inner_state = inner_before
            return u
        advance_rows(0, n, est, u)
        return u

    def closed_loop(self, n: int) -> Fused | None:
        """The compiled loop of the estimator, the inner controller and an env for ``n`` envs
        (:func:`~nsmooth.controllers.estimation_loop.estimated_loop`) when the inner controller is
        a compiled classical law; None otherwise (``rollout`` then steps through ``predict``)."""
        if not isinstance(self.inner, ClassicalPolicy) or self.inner._LAW is None:
            return None
        state = self.state if self.state is not None and self.state.n == n else self._new_state(n)
        self.state = state
        u = np.zeros((n, 2))
        inner = self.inner._kernel_args(n, state.inner_state, u)
        return estimated_fused(self, INNER, n, state, inner, placeholder_law(n), u)


def estimated_fused(
    policy: Any, kind: int, n: int, state: Any, inner: tuple, law: tuple, u: np.ndarray
) -> Fused:
    """The compiled loop (:func:`~nsmooth.controllers.estimation_loop.estimated_loop`) of a policy
    with a :class:`KalmanEstimator` (``policy.estimator``) for ``n`` envs on ``state``: ``kind``
    and the law groups as the loop takes them, the torques written into ``u``."""
    est, seen = policy.estimator.arguments(n, state), np.zeros((n, policy._obs_dim))
    ctrl = (kind, est, seen, inner, law, u, inner[7])
    low, high, half = policy._obs_low, policy._obs_high, 0.5 * policy.plant.dt
    return Fused(estimated_loop, ctrl, state, u, low, high, half, non_finite_failure(policy, u))


def placeholder_law(n: int) -> tuple:
    """A ``FUNNEL-CT-KF`` law group of the compiled loop's types for ``n`` envs, for a loop that
    runs another law."""
    arrays = tuple(np.zeros((n, 2)) for _ in range(4))  # rho0, aim_dot_prev and where they go
    return (np.zeros((2, 8), dtype=np.int64), 0, (0.0, 0.0, 0.0, 0.0, 1.0), *arrays)


def non_finite_failure(policy: StatefulPolicy, u: np.ndarray) -> Any:
    """What a compiled loop's driver calls on a torque that is not finite: raise as ``predict``
    (the loop has committed nothing of the step: the state is the one before it)."""
    unchanged = " (state unchanged)" if policy._ROLLBACK else ""

    def failure() -> None:
        bad = np.flatnonzero(~np.isfinite(u).all(axis=1)).tolist()
        raise FloatingPointError(f"{policy.name}: non-finite torque in env(s) {bad}{unchanged}")

    return failure


def predicted_observation(
    obs: np.ndarray, x: np.ndarray, cols: dict[str, list[int]], ahead: float
) -> np.ndarray:
    """``obs`` with the measured joint fields replaced by the estimate ``x (n, 2, 3)`` at
    ``t + ahead`` and the reference extrapolated there at constant acceleration."""
    seen = obs.copy()
    acc = obs[:, cols["yd_ddot"]]
    yd = obs[:, cols["yd"]] + ahead * obs[:, cols["yd_dot"]] + 0.5 * ahead * ahead * acc
    yd_dot = obs[:, cols["yd_dot"]] + ahead * acc
    seen[:, cols["q"]], seen[:, cols["qdot"]] = x[..., 0], x[..., 1]
    seen[:, cols["yd"]], seen[:, cols["yd_dot"]] = yd, yd_dot
    seen[:, cols["e"]], seen[:, cols["e_dot"]] = x[..., 0] - yd, x[..., 1] - yd_dot
    return seen
