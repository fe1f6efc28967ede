"""Classical controllers: the naive baselines and what a control engineer would field.

* The **naive baselines** know nothing of the funnel and nothing of the nonsmooth actuator:
  :class:`ZeroTorque`, :class:`PD`, :class:`PID` and :class:`ComputedTorquePD` (``"zero"``,
  ``"PD"``, ``"PID"``, ``"CT-PD"``). At their default gains they cannot cross the pendulum's
  20 N·m deadzone with less than ~50 mrad of error, where the funnel's narrow side is 1.75 mrad;
  they are kept as they are, as the floor of the benchmark.
* The **fielded** ones use the nominal plant the way an engineer would: :class:`PIDDeadzone`
  (``"PID-DZ"``: PID + holding torques + deadzone inverse) and :class:`ComputedTorqueFF`
  (``"CT-FF"``: computed torque + nominal friction feedforward + deadzone inverse); the LQR is in
  :mod:`nsmooth.controllers.lqr`. Their default gains per plant come from ``benchmarks/tune_classical.py``
  (the search and its result are in ``results/tuning/<plant>/``), tuned on the benchmark's tuning
  scenario only (docs/benchmark/index.md#tuning).

All share the policy protocol of :mod:`nsmooth.controllers.base` (batched, per-env state where they have
one) and read only the observation and the :class:`~nsmooth.controllers.base.NominalPlant`.

Sampling and latency: the fielded controllers run at the nominal plant's ``dt`` (at 100 Hz
through an action-repeat wrapper, build them on ``dataclasses.replace(plant, dt=0.01)``). Their
default gains were tuned at the plant's default period with the loop's bandwidth ω kept to
``ω dt ≤ 0.2`` (:data:`BANDWIDTH_PER_SAMPLE`); at a longer period where the tuned ω would break
that rule, the defaults are scaled to ``ω = 0.2 / dt`` at the same damping and the same integral
corner relative to ω (``kp ∝ s²``, ``kd ∝ s``, ``ki ∝ s³`` for ``ω → s ω``). Gains passed
explicitly are used as given. With an ``action_delay`` of ``d`` periods, PID-DZ and CT-FF act on the tracking
error predicted ``d`` periods ahead at the measured rate, ``e + d h ė`` (:func:`predict_error`;
docs/controllers.md#latency).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from nsmooth_envs.closed_loop import Fused
from nsmooth_envs.params import flatten
from nsmooth_envs.plants import get_plant, per_plant

from .base import ArrayState, NominalPlant, StatefulPolicy
from .classical_loop import COLUMNS, ZERO, classical_commit, classical_loop, classical_rows
from .classical_loop import CT_FF as CT_FF_LAW
from .classical_loop import CT_PD as CT_PD_LAW
from .classical_loop import PD as PD_LAW
from .classical_loop import PID as PID_LAW
from .classical_loop import PID_DZ as PID_DZ_LAW
from .nominal import NominalModel

__all__ = [
    "ClassicalPolicy",
    "predict_error",
    "ZeroTorque",
    "PD",
    "PID",
    "ComputedTorquePD",
    "PIDDeadzone",
    "ComputedTorqueFF",
    "BANDWIDTH_PER_SAMPLE",
]

BANDWIDTH_PER_SAMPLE = 0.2
"""rad: the largest ``ω dt`` of a default loop (sampling at least ~30× its bandwidth, ``2π/30``),
the cap the tuning search also keeps (ω ≤ 200 rad/s at 1 kHz)."""


class _EmptyState(ArrayState):
    ARRAYS = ("started",)

    def __init__(self, n: int) -> None:
        self.started = np.zeros(n)


class _IntegralState(ArrayState):
    ARRAYS = ("integral",)

    def __init__(self, n: int) -> None:
        self.integral = np.zeros((n, 2))


class _PredictorState(ArrayState):
    ARRAYS = ("e_dot_prev",)

    def __init__(self, n: int) -> None:
        self.e_dot_prev = np.zeros((n, 2))


class _IntegralPredictorState(ArrayState):
    ARRAYS = ("integral", "e_dot_prev")

    def __init__(self, n: int) -> None:
        self.integral = np.zeros((n, 2))
        self.e_dot_prev = np.zeros((n, 2))


class ClassicalPolicy(StatefulPolicy):
    """Base of the classical controllers: per-joint gains broadcast to ``(2,)`` and validated
    ``>= 0``, named options with defaults, observation columns looked up once.

    ``predict`` and the closed loop run the compiled law named by ``_LAW``
    (:mod:`nsmooth.controllers.classical_loop`); ``_torque`` is the same law in numpy (the tested
    reference), so a subclass that changes the law overrides ``_torque`` and sets ``_LAW = None``
    (``predict`` then runs its ``_torque``, and ``rollout`` steps through ``predict``).

    A subclass names its gains (``_gains``), their defaults per plant (``_default_gains``, read
    through :func:`~nsmooth_envs.plants.per_plant`: a plant without an entry is refused by name),
    its options with their defaults (``_options``) and, where the defaults are capped to the
    control period, the loop's bandwidth (``_bandwidth``) and how each gain scales with it
    (``_period_exponents``: gain ∝ ω^p).
    """

    _gains: tuple[str, ...] = ()
    _default_gains: dict[str, dict[str, Any]] = {}
    _period_exponents: dict[str, int] = {}
    _options: dict[str, Any] = {}

    def __init__(self, plant: NominalPlant, name: str | None = None, **settings: Any) -> None:
        super().__init__(plant, name or type(self).__name__)
        unknown = set(settings) - set(self._gains) - set(self._options)
        if unknown:
            raise TypeError(
                f"{self.name}: unknown gain(s) or option(s) {sorted(unknown)}; gains: "
                f"{list(self._gains)}, options: {list(self._options)}"
            )
        defaults = self._defaults() if any(settings.get(g) is None for g in self._gains) else {}
        for g in self._gains:
            value = settings.get(g)
            arr = np.broadcast_to(np.asarray(defaults[g] if value is None else value, float), (2,)).copy()
            if not np.all(np.isfinite(arr)) or np.any(arr < 0):
                raise ValueError(f"{self.name}: gain {g} must be finite and >= 0, got {arr}")
            setattr(self, g, arr)
        for option, default in self._options.items():
            setattr(self, option, settings[option] if settings.get(option) is not None else default)
        names = plant.obs_names
        self._cols = {
            f: [names.index(f"{f}_{i}") for i in range(2)]
            for f in ("q", "qdot", "yd_dot", "yd_ddot", "e", "e_dot")
        }

    def _defaults(self) -> dict[str, Any]:
        """This plant's default gains; where their loop would be too fast for the control period
        (``ω dt`` above :data:`BANDWIDTH_PER_SAMPLE`), scaled to ``ω = BANDWIDTH_PER_SAMPLE / dt``."""
        defaults = dict(
            per_plant(self._default_gains, self.plant.name, f"default gains of {type(self).__name__}")
        )
        if self._period_exponents:
            ratio = BANDWIDTH_PER_SAMPLE / (self._bandwidth(defaults) * self.plant.dt)
            if ratio < 1.0 - 1e-3:  # (the tuned gains are rounded: at the cap they stay as they are)
                for g in set(self._period_exponents) & set(defaults):
                    defaults[g] = np.asarray(defaults[g], float) * ratio ** self._period_exponents[g]
        return defaults

    def _bandwidth(self, gains: dict[str, Any]) -> float:
        """The natural frequency of the loop these gains close on the nominal plant, rad/s."""
        raise NotImplementedError

    def initial_state(self, n: int) -> ArrayState:
        """No state: a marker array per env (the protocol needs one)."""
        return _EmptyState(n)

    def _field(self, obs: np.ndarray, f: str) -> np.ndarray:
        return obs[:, self._cols[f]]

    _ROLLBACK = True  # a few numbers per env: a refused call restores them

    def _compute(self, obs: np.ndarray, state: Any, reset: np.ndarray) -> np.ndarray:
        # the observation is checked (finite, within OBS_LIMIT) by StatefulPolicy.predict
        if self._LAW is None:  # a law of numpy only (a subclass of a user's)
            u_max = self.plant.torque_limit
            return np.clip(self._torque(obs, state, reset), -u_max, u_max)
        n = obs.shape[0]
        args = self._kernel_args(n, state, np.empty((n, 2)))
        classical_rows(0, n, obs, reset, args)  # the compiled law, as the closed loop runs it
        classical_commit(args)  # (a torque that is not finite: predict restores the state)
        return args[6]

    def _torque(self, obs: np.ndarray, state: Any, reset: np.ndarray) -> np.ndarray:
        """The law in numpy: what the compiled law (:mod:`nsmooth.controllers.classical_loop`) is
        tested against, and ``predict``'s law for a subclass without one (``_LAW = None``)."""
        raise NotImplementedError

    _LAW: int | None = None
    """The compiled law (:mod:`nsmooth.controllers.classical_loop`), None for a controller without one."""

    def _kernel_args(self, n: int, state: Any, u: np.ndarray) -> tuple:
        """The ``ctrl`` group of :func:`~nsmooth.controllers.classical_loop.classical_rows` on
        ``state``'s arrays, the torques written into ``u``."""
        if self._static is None:
            velocity = getattr(self, "_velocity_field", "yd_dot")  # CT-FF's friction velocity
            fields = [velocity if f == "velocity" else f for f in COLUMNS]
            cols = np.array([[self._cols[f][j] for f in fields] for j in range(2)], dtype=np.int64)
            limits = (float(self.plant.torque_limit), float(self.plant.dt))
            self._static = (self._LAW, cols, limits, self._model_constants())
        law, cols, limits, constants = self._static
        gains = np.array([getattr(self, g, np.zeros(2)) for g in ("kp", "ki", "kd")])  # as they are now
        integral = getattr(state, "integral", None)
        integral = np.zeros((n, 2)) if integral is None else integral
        e_dot_prev = getattr(state, "e_dot_prev", None)
        e_dot_prev = np.zeros((n, 2)) if e_dot_prev is None else e_dot_prev
        flight = getattr(state, "in_flight", None)
        flight = np.zeros((n, 0, 2)) if flight is None else flight
        plant_id, p_flat, delay, deadzone, eps, friction, gain = constants
        model = (plant_id, p_flat, delay, deadzone, eps, e_dot_prev, friction, gain, flight)
        model += (e_dot_prev.copy(), flight.copy())  # where the step's next values go
        return (law, cols, gains, limits, integral, integral.copy(), u, np.zeros(n, dtype=np.int64), model)

    _static: tuple | None = None

    def _model_constants(self) -> tuple:
        """The fixed part of the ``model`` group: the nominal plant (``plant_id``, flat parameters,
        delay), the deadzone ``(4, 2)`` and its ε, the friction table and εv, the LQR gain (a
        model-free law reads none of them: neutral placeholders of the same types)."""
        model = getattr(self, "model", None)
        if model is not None:
            deadzone = np.array([model.dr, model.dl, model.mr, model.ml], dtype=np.float64).reshape(4, 2)
            table = np.array([model.vs, model.Ts, model.Tc, model.Tv], dtype=np.float64).reshape(4, 2)
            friction = (table, float(model.friction_eps))
            eps = float(model.deadzone_eps)
        else:
            deadzone, friction, eps = np.ones((4, 2)), (np.ones((4, 2)), 1.0), 1.0
        design = getattr(self, "design", None)
        gain = np.zeros((2, 4)) if design is None else np.array(design.K, dtype=np.float64)  # writable
        plant_id = get_plant(self.plant.name).plant_id
        return (
            plant_id,
            flatten(self.plant.params),
            int(self.plant.action_delay),
            deadzone,
            eps,
            friction,
            gain,
        )

    def closed_loop(self, n: int) -> Fused | None:
        """The compiled loop of this controller and an env for ``n`` envs
        (:mod:`nsmooth.controllers.classical_loop`), on the state ``predict(obs)`` would use; None
        for a controller without one (``rollout`` then steps through ``predict``)."""
        if self._LAW is None:
            return None
        state = self.state if self.state is not None and self.state.n == n else self._new_state(n)
        self.state = state
        u = np.zeros((n, 2))
        args = self._kernel_args(n, state, u)

        def failure() -> None:  # what predict raises on a torque that is not finite
            bad = np.flatnonzero(~np.isfinite(u).all(axis=1)).tolist()
            raise FloatingPointError(f"{self.name}: non-finite torque in env(s) {bad} (state unchanged)")

        return Fused(
            classical_loop, args, state, u, self._obs_low, self._obs_high, 0.5 * self.plant.dt, failure
        )

    def _config_dict(self) -> dict[str, Any]:
        gains = {g: getattr(self, g).tolist() for g in self._gains}
        return {**gains, **{option: getattr(self, option) for option in self._options}}


def predict_error(
    e: np.ndarray, e_dot: np.ndarray, state: Any, reset: np.ndarray, h: float, periods: int
) -> tuple[np.ndarray, np.ndarray]:
    """``(e, ė)`` predicted ``periods`` control periods ahead at the measured rate: ``e + d h ė``
    and ``ė`` (``state.e_dot_prev`` keeps the last ``ė``). With ``periods = 0`` the measured values
    are returned as they are.

    Not at a constant acceleration differenced from two successive ``ė``: at the fielded gains
    that extrapolation doubled the derivative's high-frequency gain and the loop chattered out of
    the pendulum's funnel under one period of latency (docs/controllers.md#latency)."""
    state.e_dot_prev[...] = e_dot
    if periods == 0:
        return e, e_dot
    return e + (periods * h) * e_dot, e_dot


class ZeroTorque(ClassicalPolicy):
    """Always zero torque: the open-loop plant."""

    _LAW = ZERO

    def _torque(self, obs: np.ndarray, state: Any, reset: np.ndarray) -> np.ndarray:
        return np.zeros((obs.shape[0], 2))


class PD(ClassicalPolicy):
    """``u = −kp e − kd ė`` per joint, N·m (a naive baseline: no model, no funnel knowledge).

    :param kp: N·m/rad (default per plant, stiff enough to beat gravity and the deadzone)
    :param kd: N·m·s/rad
    """

    _gains = ("kp", "kd")
    _default_gains = {"pendulum": {"kp": 400.0, "kd": 40.0}, "scorbot": {"kp": 300.0, "kd": 20.0}}
    _LAW = PD_LAW

    def _torque(self, obs: np.ndarray, state: Any, reset: np.ndarray) -> np.ndarray:
        return -self.kp * self._field(obs, "e") - self.kd * self._field(obs, "e_dot")


class PID(ClassicalPolicy):
    """``u = −kp e − ki ∫e dt − kd ė`` per joint, N·m; the integral (rectangle rule at the env's
    ``dt``) is clamped so that ``ki |∫e| ≤ u_max`` (anti-windup). State: the integral per env.
    A naive baseline: no model, no deadzone inverse, untuned gains.

    :param kp: N·m/rad
    :param ki: N·m/(rad·s)
    :param kd: N·m·s/rad
    """

    _gains = ("kp", "ki", "kd")
    _default_gains = {
        "pendulum": {"kp": 400.0, "ki": 400.0, "kd": 40.0},
        "scorbot": {"kp": 300.0, "ki": 300.0, "kd": 20.0},
    }
    _LAW = PID_LAW

    def initial_state(self, n: int) -> ArrayState:
        """The error integral per env and joint, zero."""
        return _IntegralState(n)

    def _torque(self, obs: np.ndarray, state: Any, reset: np.ndarray) -> np.ndarray:
        e = self._field(obs, "e")
        state.integral[reset] = 0.0
        state.integral += e * self.plant.dt
        bound = np.where(self.ki > 0, self.plant.torque_limit / np.maximum(self.ki, 1e-300), np.inf)
        np.clip(state.integral, -bound, bound, out=state.integral)
        return -self.kp * e - self.ki * state.integral - self.kd * self._field(obs, "e_dot")


class ComputedTorquePD(ClassicalPolicy):
    """Computed torque with the nominal rigid-body model, no friction or deadzone model:
    ``u = M(q) (ÿd − kd ė − kp e) + G(q)`` where ``G`` holds the torques that keep the plant
    still (pendulum: gravity and spring at rest; arm: gravity). Coriolis terms are left out (at
    the paper's speeds, ≤ 0.3 rad/s on the arm, they are below 0.1 N·m). A naive baseline: its
    gains are untuned and the deadzone eats the small corrections.

    :param kp: 1/s² (acceleration gain)
    :param kd: 1/s
    """

    _gains = ("kp", "kd")
    # acceleration gains: natural frequency 20 rad/s, damping 1
    _default_gains = {"pendulum": {"kp": 400.0, "kd": 40.0}, "scorbot": {"kp": 400.0, "kd": 40.0}}
    _LAW = CT_PD_LAW

    def _torque(self, obs: np.ndarray, state: Any, reset: np.ndarray) -> np.ndarray:
        q = self._field(obs, "q")
        e, e_dot = self._field(obs, "e"), self._field(obs, "e_dot")
        v = self._field(obs, "yd_ddot") - self.kd * e_dot - self.kp * e
        spec, p = get_plant(self.plant.name), self.plant.params
        return np.einsum("nij,nj->ni", spec.mass_matrix(q, p), v) + spec.holding_torques(q, p)


# Tuned by benchmarks/tune_classical.py on each plant's nominal paper scenario (results/tuning/).
_PID_DZ_GAINS = {
    "pendulum": {"kp": (17790.0, 22240.0), "ki": (988100.0, 1235000.0), "kd": (376.7, 470.8)},
    "scorbot": {"kp": (9524.0, 3639.0), "ki": (200500.0, 76630.0), "kd": (328.4, 125.5)},
}
_CT_FF_GAINS = {"pendulum": {"kp": 37840.0, "kd": 775.2}, "scorbot": {"kp": 13910.0, "kd": 440.9}}
_RATE_SCALING = {"kp": 2, "ki": 3, "kd": 1}  # ω → s ω at the same damping and integral corner Ti ω


class PIDDeadzone(ClassicalPolicy):
    """PID with the nominal holding torques and the nominal deadzone inverse (``"PID-DZ"``):

    ``ud = G(q) − kp ẽ − ki ∫e dt − kd ẽ'``, ``u = D̂⁻¹(ud)`` (:meth:`NominalModel.through_deadzone`),

    with ``G(q)`` the torques that hold the plant still at the measured ``q``, ``(ẽ, ẽ')`` the
    tracking error predicted over the nominal ``action_delay`` (:func:`predict_error`; the
    measured one without delay) and the integral by the rectangle rule at ``dt``. Anti-windup by
    conditional integration: the integral holds while ``|ud|`` exceeds the torque bound (the
    initial transient saturates). State: the integral and the previous ``ė`` per env.

    :param kp: N·m/rad (default: tuned per plant and joint)
    :param ki: N·m/(rad·s)
    :param kd: N·m·s/rad
    :param deadzone_eps: smoothing ε of the deadzone inverse, N·m (0.5, docs/model.md#nonsmooth)
    """

    _gains = ("kp", "ki", "kd")
    _default_gains = _PID_DZ_GAINS
    _period_exponents = _RATE_SCALING
    _options = {"deadzone_eps": 0.5}

    def __init__(self, plant: NominalPlant, name: str | None = None, **settings: Any) -> None:
        super().__init__(plant, name, **settings)
        self.model = NominalModel(plant, self.deadzone_eps)

    def initial_state(self, n: int) -> ArrayState:
        """The error integral and the torques in flight per env, zero."""
        return _IntegralPredictorState(n)

    _LAW = PID_DZ_LAW

    def _bandwidth(self, gains: dict[str, Any]) -> float:
        return float(np.sqrt(np.max(np.asarray(gains["kp"], float) / np.asarray(self.plant.inertia))))

    def _torque(self, obs: np.ndarray, state: Any, reset: np.ndarray) -> np.ndarray:
        h = self.plant.dt
        e = self._field(obs, "e")
        e_ahead, e_dot_ahead = predict_error(
            e, self._field(obs, "e_dot"), state, reset, h, self.plant.action_delay
        )
        state.integral[reset] = 0.0
        held = self.model.holding(self._field(obs, "q")) - self.kp * e_ahead - self.kd * e_dot_ahead
        integral = state.integral + e * h
        free = np.abs(held - self.ki * integral) < self.plant.torque_limit
        state.integral[free] = integral[free]
        return self.model.through_deadzone(held - self.ki * state.integral)


class ComputedTorqueFF(ClassicalPolicy):
    """Computed torque with nominal friction feedforward and the deadzone inverse (``"CT-FF"``):

    ``ud = M(q) (ÿd − kd ẽ' − kp ẽ) + G(q) + F̂(v)``, ``u = D̂⁻¹(ud)``,

    with the nominal ``M`` and ``G`` at the measured ``q`` (Coriolis left out, as in
    :class:`ComputedTorquePD`), ``(ẽ, ẽ')`` as in :class:`PIDDeadzone`, and ``F̂`` the nominal
    LuGre friction's steady state (Coulomb + Stribeck + viscous, :meth:`NominalModel.friction`;
    the bristle dynamics are not modelled) at the **desired** velocity ``ẏd`` by default: a
    feedforward, free of the measurement noise and of the chatter a model at the measured
    velocity feeds back around a reversal (``friction_velocity="measured"`` offers that one).
    State: the previous ``ė`` per env.

    :param kp: 1/s² (acceleration gain; default tuned per plant)
    :param kd: 1/s
    :param deadzone_eps: smoothing ε of the deadzone inverse, N·m (0.5)
    :param friction_eps: εv of the smoothed sign in ``F̂``, rad/s (0.01, as the *-WF variants)
    :param friction_velocity: ``"desired"`` (``ẏd``) or ``"measured"`` (``q̇``)
    """

    _gains = ("kp", "kd")
    _default_gains = _CT_FF_GAINS
    _period_exponents = _RATE_SCALING
    _options = {"deadzone_eps": 0.5, "friction_eps": 0.01, "friction_velocity": "desired"}
    _LAW = CT_FF_LAW

    def __init__(self, plant: NominalPlant, name: str | None = None, **settings: Any) -> None:
        super().__init__(plant, name, **settings)
        if self.friction_velocity not in ("desired", "measured"):
            raise ValueError(
                f"{self.name}: friction_velocity must be 'desired' or 'measured', got "
                f"{self.friction_velocity!r}"
            )
        self.model = NominalModel(plant, self.deadzone_eps, self.friction_eps)
        self._velocity_field = "yd_dot" if self.friction_velocity == "desired" else "qdot"

    def initial_state(self, n: int) -> ArrayState:
        """The torques in flight per env (under an action delay), zero."""
        return _PredictorState(n)

    def _bandwidth(self, gains: dict[str, Any]) -> float:
        return float(np.sqrt(np.max(gains["kp"])))

    def _torque(self, obs: np.ndarray, state: Any, reset: np.ndarray) -> np.ndarray:
        q = self._field(obs, "q")
        e, e_dot = predict_error(
            self._field(obs, "e"),
            self._field(obs, "e_dot"),
            state,
            reset,
            self.plant.dt,
            self.plant.action_delay,
        )
        acceleration = self._field(obs, "yd_ddot") - self.kd * e_dot - self.kp * e
        desired = (
            self.model.inertial(q, acceleration)
            + self.model.holding(q)
            + self.model.friction(self._field(obs, self._velocity_field))
        )
        return self.model.through_deadzone(desired)
