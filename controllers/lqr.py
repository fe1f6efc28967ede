"""LQR on the nominal plant, designed with python-control at make time (``"LQR"``; extra ``control``).

Design (:func:`lqr_design`, cached per plant, parameters, period, weights and delay):

1. The nominal plant as a ``control.NonlinearIOSystem`` (:func:`rigid_system`): the four rigid
   states ``x = [q1, q2, q̇1, q̇2]`` of the plant's own ``derivatives``, with the deadzone removed
   (the controller inverts it), the nominal holding torques added to the input (so that every
   resting pose is an equilibrium: the scorbot needs ≈ 17 N·m at ``q = 0``) and the LuGre bristle
   states held at zero (they are not observed; the linearisation sees their damping ``σ1 + Tv``).
2. ``control.linearize`` at ``q = q̇ = 0`` (the centre of both plants' references), then
   ``control.c2d`` with a zero-order hold at the controller's period ``dt``: the env holds each
   torque over one period, which the discrete model takes exactly, at any ``dt``.
3. With a nominal ``action_delay`` of ``d`` periods the discrete model is augmented with the
   ``d`` commands still in flight (``[x, v[k−d], …, v[k−1]]``), so the design knows the latency.
4. ``control.lqr`` on that discrete system (python-control hands a discrete system to ``dlqr``)
   with Bryson's weights ``Q = diag(1/angle_tol², 1/rate_tol²)`` per joint, ``R =
   diag(1/torque_tol²)``, zero weight on the commands in flight.

Law: ``ud = G(q) + M(q) ÿd − K [e; ė; v in flight]``, ``u = D̂⁻¹(ud)`` (the nominal holding and
inertial feedforward and the nominal deadzone inverse of
:class:`~nsmooth.controllers.nominal.NominalModel`).
The commands in flight are remembered as the torques the actuator will apply (``ud`` clipped to
what the saturated actuator can deliver, zero before the first command [A16]); the model's input
``v`` is that torque less the present feedforward. Remembering the unsaturated wish instead
made the pendulum fall at two periods of delay (the initial transient saturates).
"""

from __future__ import annotations

import dataclasses
import functools
from dataclasses import dataclass
from typing import Any

import numpy as np

from nsmooth_envs.nonsmooth import DeadzoneParams
from nsmooth_envs.params import flatten, unflatten
from nsmooth_envs.plants import get_plant

from .base import ArrayState, NominalPlant
from .classical import ClassicalPolicy
from .classical_loop import LQR as LQR_LAW
from .nominal import NominalModel

__all__ = ["LQR", "LQRDesign", "lqr_design", "rigid_system", "require_control", "CONTROL_EXTRA"]

CONTROL_EXTRA = "control"
"""The optional extra that installs python-control."""


def require_control() -> Any:
    """The ``control`` module; a clear ImportError naming the extra when it is missing."""
    try:
        import control
    except ImportError as exc:
        raise ImportError(
            f"the LQR controller is designed with python-control, which is not installed: "
            f"pip install 'nsmooth-envs[{CONTROL_EXTRA}]' (or pip install control)"
        ) from exc
    return control


@dataclass(frozen=True)
class LQRDesign:
    """One LQR design.

    :ivar A: continuous linearisation, ``(4, 4)`` (``B``: ``(4, 2)``)
    :ivar Ad: the zero-order-hold discretisation at ``dt``, with the commands in flight,
        ``(4 + 2d, 4 + 2d)`` (``Bd``: ``(4 + 2d, 2)``)
    :ivar K: the gain, ``(2, 4 + 2d)``: ``v = −K [e; ė; v[k−d] … v[k−1]]``
    :ivar Q: state weight (``R``: input weight)
    :ivar poles: eigenvalues of ``Ad − Bd K`` (inside the unit circle: stable)
    """

    A: np.ndarray
    B: np.ndarray
    Ad: np.ndarray
    Bd: np.ndarray
    K: np.ndarray
    Q: np.ndarray
    R: np.ndarray
    poles: np.ndarray
    dt: float
    delay: int


def rigid_system(plant: str, params: Any) -> Any:
    """The rigid part of the nominal plant as a ``control.NonlinearIOSystem``: states
    ``[q1, q2, q̇1, q̇2]``, inputs the two joint torques *after* the deadzone (removed here) on top
    of the holding torques ``G(q)``, the bristle states held at zero; outputs the states."""
    control = require_control()
    spec = get_plant(plant)
    linear_actuator = DeadzoneParams(dr=(0.0, 0.0), dl=(0.0, 0.0), mr=(1.0, 1.0), ml=(1.0, 1.0))
    no_deadzone = dataclasses.replace(params, deadzone=linear_actuator)

    def update(t: float, x: np.ndarray, u: np.ndarray, _: Any) -> np.ndarray:
        state = np.concatenate([x, np.zeros(2)])
        torque = np.asarray(u, float) + spec.holding_torques(np.asarray(x[:2], float), params)
        return spec.derivatives(state, torque, no_deadzone)[:4]

    return control.NonlinearIOSystem(update, None, inputs=2, outputs=4, states=4, name=f"{plant}-rigid")


def _with_commands_in_flight(ad: np.ndarray, bd: np.ndarray, delay: int) -> tuple[np.ndarray, np.ndarray]:
    """``x[k+1] = Ad x[k] + Bd v[k−d]`` as a delay-free system in ``[x, v[k−d], …, v[k−1]]``."""
    n, m = bd.shape
    size = n + m * delay
    a, b = np.zeros((size, size)), np.zeros((size, m))
    a[:n, :n] = ad
    a[:n, n : n + m] = bd
    for j in range(delay - 1):  # each command moves one slot closer to the actuator
        a[n + j * m : n + (j + 1) * m, n + (j + 1) * m : n + (j + 2) * m] = np.eye(m)
    b[size - m :] = np.eye(m)
    return a, b


@functools.lru_cache(maxsize=64)
def _cached_design(
    plant: str, flat_params: tuple[float, ...], dt: float, tolerances: tuple[float, ...], delay: int
) -> LQRDesign:
    control = require_control()
    params = unflatten(get_plant(plant).params_cls, np.asarray(flat_params))
    linear = control.linearize(rigid_system(plant, params), np.zeros(4), np.zeros(2))
    discrete = control.c2d(control.ss(linear.A, linear.B, np.eye(4), np.zeros((4, 2))), dt, method="zoh")
    angle, rate, torque = np.asarray(tolerances, float).reshape(3, 2)
    ad, bd = _with_commands_in_flight(discrete.A, discrete.B, delay) if delay else (discrete.A, discrete.B)
    q = np.zeros((len(ad), len(ad)))
    q[:4, :4] = np.diag(np.concatenate([angle, rate]) ** -2.0)
    r = np.diag(torque**-2.0)
    system = control.ss(ad, bd, np.eye(len(ad)), np.zeros((len(ad), 2)), dt)
    gain, _, poles = control.lqr(system, q, r)
    design = LQRDesign(
        np.asarray(linear.A),
        np.asarray(linear.B),
        ad,
        bd,
        np.asarray(gain),
        q,
        r,
        np.asarray(poles),
        dt,
        delay,
    )
    for array in (design.A, design.B, design.Ad, design.Bd, design.K, design.Q, design.R, design.poles):
        array.flags.writeable = False  # shared by every controller of the cache
    return design


def lqr_design(plant: NominalPlant, angle_tol: Any, rate_tol: Any, torque_tol: Any) -> LQRDesign:
    """The LQR of the module docstring for ``plant`` (its name, nominal parameters, ``dt`` and
    ``action_delay``), cached: a second controller with the same key does not redesign.

    :param angle_tol: Bryson's acceptable angle error per joint, rad
    :param rate_tol: acceptable velocity error per joint, rad/s
    :param torque_tol: acceptable feedback torque per joint, N·m
    :raises ImportError: python-control is not installed (the message names the extra)
    """
    require_control()  # before the cache: a design cached earlier must not hide a missing package
    tolerances = tuple(
        float(x)
        for tol in (angle_tol, rate_tol, torque_tol)
        for x in np.broadcast_to(np.asarray(tol, float), (2,))
    )
    return _cached_design(
        plant.name,
        tuple(flatten(plant.params).tolist()),
        float(plant.dt),
        tolerances,
        int(plant.action_delay),
    )


class _LQRState(ArrayState):
    ARRAYS = ("in_flight",)

    def __init__(self, n: int, delay: int) -> None:
        self.in_flight = np.zeros((n, delay, 2))


# Bryson tolerances tuned by benchmarks/tune_classical.py on the benchmark's tuning scenario.
_LQR_TOLERANCES = {
    "pendulum": {"angle_tol": 0.0001846, "rate_tol": 0.01389, "torque_tol": 50.0},
    "scorbot": {"angle_tol": 9.555e-05, "rate_tol": 0.00292, "torque_tol": 4.0},
}


class LQR(ClassicalPolicy):
    """Discrete LQR on the nominal plant's linearisation, with holding and inertial feedforward
    and the deadzone inverse (``"LQR"``; the module docstring has the design and the law).
    Needs python-control (extra ``control``). State: the torques in flight per env (none
    without an ``action_delay``).

    :param angle_tol: Bryson's acceptable angle error, rad (default: tuned per plant)
    :param rate_tol: acceptable velocity error, rad/s
    :param torque_tol: acceptable feedback torque, N·m
    :param deadzone_eps: smoothing ε of the deadzone inverse, N·m (0.5)
    :raises ImportError: python-control is not installed
    """

    _gains = ("angle_tol", "rate_tol", "torque_tol")
    _default_gains = _LQR_TOLERANCES
    _options = {"deadzone_eps": 0.5}
    _LAW = LQR_LAW

    def __init__(self, plant: NominalPlant, name: str | None = None, **settings: Any) -> None:
        super().__init__(plant, name, **settings)
        for g in self._gains:
            if np.any(getattr(self, g) <= 0):
                raise ValueError(f"{self.name}: {g} must be > 0, got {getattr(self, g)}")
        self.design = lqr_design(plant, self.angle_tol, self.rate_tol, self.torque_tol)
        self.model = NominalModel(plant, self.deadzone_eps)

    def initial_state(self, n: int) -> ArrayState:
        """The commands in flight per env (``action_delay`` of them), zero."""
        return _LQRState(n, self.plant.action_delay)

    def _torque(self, obs: np.ndarray, state: Any, reset: np.ndarray) -> np.ndarray:
        q = self._field(obs, "q")
        feedforward = self.model.holding(q) + self.model.inertial(q, self._field(obs, "yd_ddot"))
        state.in_flight[reset] = 0.0  # the env applies zero torque before the first command [A16]
        # the commands in flight as the linear model's input: applied torque less today's feedforward
        in_flight = (state.in_flight - feedforward[:, None, :]).reshape(len(obs), -1)
        x = np.concatenate([self._field(obs, "e"), self._field(obs, "e_dot"), in_flight], axis=1)
        # K x as a product and a sum over the state (the same order for every row): a matrix
        # product may block a batch differently from one row, and a row must not depend on its batch
        desired = feedforward - (x[:, None, :] * self.design.K[None, :, :]).sum(axis=2)
        if self.plant.action_delay:  # remember what the actuator will apply (saturated), not the wish
            state.in_flight[:, :-1] = state.in_flight[:, 1:]
            state.in_flight[:, -1] = self.model.saturated(desired)
        return self.model.through_deadzone(desired)
