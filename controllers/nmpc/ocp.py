"""The NMPC's optimal control problem: multiple shooting over the funnel (CasADi: SQP, IPOPT).

Over ``N`` control intervals of ``h = hold · dt`` (the applied torque ``w_k`` held over each):

* states ``x_0 … x_N`` (with the LuGre bristle states), ``x_0 = x̂`` (measured ``q, q̇``, observed
  ``ẑ``), ``x_{k+1} = F(x_k, w_k + d̂)`` by RK4 (:class:`~nsmooth.controllers.nmpc.model.PredictionModel`),
  ``d̂`` the disturbance torque the policy estimates (offset-free MPC; 0 on the nominal plant);
* funnel, softly, at every node ``k = 1 … N`` and joint ``i`` (``η_ik = (upper − lower)/2``, the
  funnel's half width):
  ``(e_ik − β upper_ik)/η_ik ≤ s_ik``, ``(β lower_ik − e_ik)/η_ik ≤ s_ik``, ``s_ik ≥ 0``, with
  ``β = 1 − margin``: the slack makes every problem feasible (an infeasible funnel costs, it does
  not fail the solve);
* cost ``Σ_k Σ_i [q_e (e_ik/η_ik)² + q_v (ė_ik τ_v/η_ik)² + ρ1 s_ik + ρ2 s_ik²]
  + Σ_k [r ‖w_k‖² + r_Δ ‖w_k − w_{k−1}‖²]`` (torques in N·m): the error normalised by the
  funnel's width (loose early, tight late), an exact L1 penalty on the slack plus a quadratic
  one. The torque-rate weight sets how hard the plan acts on a small error. Measured on the
  pendulum's robust episode 2 (±20 % plant): at ~4e-9 (N·m)⁻² the plan is deadbeat at the
  interval, which the nominal plant tolerates; the ±20 % plant chattered at the torque bound
  from 2.8 s on, with or without the disturbance observer (a deadzone break point off by 20 %
  is a ±4 N·m relay at every sign change of ``w``). At 1e-2 without the observer it drifted out
  at 4.8 s; with it, 1e-2 and 1e-3 (the default) both held the first 5 robust episodes of both
  plants, 1e-3 with the smaller error (pendulum: max ξ 0.72 against 0.88, RMS 0.17–0.30 against
  0.5–1.1 mrad);
* ``|w| ≤ w_max`` per joint: the applied torque a command within the bound can give through the
  nominal deadzone.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import casadi as ca
import numpy as np

from nsmooth_envs.plants import NX

from .model import PredictionModel, joint_params

__all__ = ["NMPCConfig", "FunnelOCP", "Plan", "SOLVERS", "STALLED", "applied_torque_bound"]

SOLVERS = ("sqp", "ipopt")
"""The NLP solvers :class:`NMPCConfig` offers (both ship in the casadi wheel)."""
STALLED = ("Search_Direction_Becomes_Too_Small",)
"""SQP statuses whose iterate is kept if it satisfies the dynamics (to ``tol``): the step became
too small to move it, the slack and the cost are where they are (42 of 1000 solves on the
paper pendulum; IPOPT from there takes 100× longer for the same plan)."""


@dataclass(frozen=True)
class NMPCConfig:
    """The NMPC's settings.

    :param horizon: control intervals ``N`` in the horizon
    :param hold: env steps per interval (10 at ``dt = 1 ms``: a 100 Hz MPC)
    :param rk4_steps: RK4 steps per interval in the prediction
    :param smoothing: ``ε`` of LuGre's ``|v| ≈ sqrt(v² + ε²)`` in the prediction, rad/s
    :param margin: the constraints hold at ``(1 − margin)`` of the funnel
    :param error_weight: ``q_e``
    :param velocity_weight: ``q_v``
    :param velocity_time: ``τ_v``, s
    :param effort_weight: ``r``, 1/(N·m)²
    :param rate_weight: ``r_Δ``, 1/(N·m)²
    :param slack_l1: ``ρ1``
    :param slack_l2: ``ρ2``
    :param disturbance_gain: ``L`` of the disturbance observer, per env step (0: off; the
        estimate follows a constant disturbance with the factor ``1 − L`` per step)
    :param disturbance_limit: ``|d̂| ≤`` this fraction of the torque bound
    :param solver: ``"sqp"`` (CasADi's SQP method with its active-set QP solver qrqp, exact
        Hessian: one or two iterations from a warm start, ~3× faster than IPOPT here; a solve it
        does not finish in ``max_iter`` is handed to IPOPT from the same start, one that stalls
        (:data:`STALLED`) on the model's trajectory is kept) or ``"ipopt"``
    :param max_iter: the SQP's iteration limit per solve (each a QP of at most ``qp_max_iter``
        active-set iterations: unbounded, one indefinite QP took 17 s)
    :param qp_max_iter: qrqp's iteration limit per QP
    :param ipopt_max_iter: IPOPT's iteration limit per solve
    :param tol: tolerance (primal and dual)
    :param compiled: the first solver on compiled code (:mod:`~nsmooth.controllers.nmpc.compiled`:
        the same plans, bitwise, about twice as fast, after a build of ~25 s per problem, cached;
        what the full benchmark suite runs); without a C compiler it runs interpreted, with a warning
    """

    horizon: int = 15
    hold: int = 10
    rk4_steps: int = 2
    smoothing: float = 1e-3
    margin: float = 0.1
    error_weight: float = 1.0
    velocity_weight: float = 0.0
    velocity_time: float = 0.02
    effort_weight: float = 0.0
    rate_weight: float = 1e-3
    slack_l1: float = 1e3
    slack_l2: float = 1e4
    disturbance_gain: float = 0.1
    disturbance_limit: float = 0.25
    solver: str = "sqp"
    max_iter: int = 15
    qp_max_iter: int = 200
    ipopt_max_iter: int = 30
    tol: float = 1e-6
    compiled: bool = False

    def __post_init__(self) -> None:
        for name in ("horizon", "hold", "rk4_steps", "max_iter", "qp_max_iter", "ipopt_max_iter"):
            if int(getattr(self, name)) != getattr(self, name) or getattr(self, name) < 1:
                raise ValueError(
                    f"NMPCConfig.{name} must be a whole number >= 1, got {getattr(self, name)!r}"
                )
        if not isinstance(self.compiled, bool):
            raise ValueError(f"NMPCConfig.compiled must be True or False, got {self.compiled!r}")
        if self.solver not in SOLVERS:
            raise ValueError(f"NMPCConfig.solver must be one of {SOLVERS}, got {self.solver!r}")
        for name in ("margin", "disturbance_gain", "disturbance_limit"):
            if not 0 <= getattr(self, name) < 1:
                raise ValueError(f"NMPCConfig.{name} must be in [0, 1), got {getattr(self, name)!r}")
        weights = {k: v for k, v in asdict(self).items() if isinstance(v, float)}
        bad = {k: v for k, v in weights.items() if not (np.isfinite(v) and v >= 0)}
        if bad:
            raise ValueError(f"NMPCConfig: {bad} must be finite and >= 0")


@dataclass
class Plan:
    """One solve's result for one env: the applied torques ``w (N, 2)``, whether the solver
    succeeded, its status text (``"<solver>: <status>"``, the last solver tried) and the
    primal/dual solution (for the next warm start)."""

    w: np.ndarray
    ok: bool
    status: str
    primal: np.ndarray
    dual_g: np.ndarray
    dual_x: np.ndarray


def applied_torque_bound(p: np.ndarray, friction_at: int, deadzone_at: int, u_max: float) -> np.ndarray:
    """``w_max (2, 2)``: rows joint, columns (lowest, highest) applied torque a command
    ``|u| ≤ u_max`` gives through the nominal deadzone ``(mr (u_max − dr), ml (−u_max − dl))``."""
    out = np.empty((2, 2))
    for j in range(2):
        J = joint_params(p, friction_at, deadzone_at, j)
        out[j] = J.ml * (-u_max - J.dl), J.mr * (u_max - J.dr)
    return out


class FunnelOCP:
    """The problem of the module docstring, built once per plant, nominal parameters, ``dt`` and
    configuration; :meth:`solve` solves it for one env.

    :param plant: plant name
    :param params: nominal flat parameters (constants of the model)
    :param dt: the env's control period, s
    :param w_bounds: ``(2, 2)`` applied-torque bounds (:func:`applied_torque_bound`)
    :param config: the settings
    """

    def __init__(
        self, plant: str, params: np.ndarray, dt: float, w_bounds: np.ndarray, config: NMPCConfig
    ) -> None:
        self.config, self.N = config, config.horizon
        self.interval = config.hold * dt
        model = PredictionModel(plant, self.interval, config.rk4_steps, config.smoothing)
        F = model.step_function(len(params))
        sample = PredictionModel(plant, dt, 1, 0.0).step_function(len(params))
        xs, ws = ca.SX.sym("x", NX), ca.SX.sym("w", 2)
        self.sample_step = ca.Function("sample", [xs, ws], [sample(xs, ws, ca.DM(params))])
        """``x⁺ = sample_step(x, w)``: one env step of the nominal plant under the applied torque
        ``w`` (what the disturbance observer compares the measurement with)."""
        self.w_bounds = np.asarray(w_bounds, dtype=np.float64)
        N = self.N
        X, W, S = ca.SX.sym("X", NX, N + 1), ca.SX.sym("W", 2, N), ca.SX.sym("S", 2, N)
        # parameters: x0, w_prev, d, then per node (yd, yd_dot, upper, lower) for both joints
        x0, w_prev, d = ca.SX.sym("x0", NX), ca.SX.sym("w_prev", 2), ca.SX.sym("d", 2)
        ref = ca.SX.sym("ref", 8, N)
        p = ca.DM(params)
        g = [X[:, 0] - x0]
        for k in range(N):
            g.append(X[:, k + 1] - F(X[:, k], W[:, k] + d, p))
        cost, funnel = self._cost_and_funnel(X, W, S, w_prev, ref)
        self._layout(X, W, S)
        nlp = {
            "x": ca.veccat(X, W, S),
            "p": ca.vertcat(x0, w_prev, d, ca.vec(ref)),
            "f": cost,
            "g": ca.vertcat(*g, funnel),
        }
        self.n_equalities = NX * (N + 1)
        self.solvers = [
            ca.nlpsol(f"nmpc_{plugin}", plugin, nlp, options) for plugin, options in self._options()
        ]
        self.nlp = self.solver.oracle()
        """``(f, g) = nlp(primal, p)``: the problem's cost and constraint rows (equalities first)."""
        self.compiled = False
        """Whether the first solver runs on compiled code (``config.compiled`` and the build worked)."""
        if config.compiled:
            from .compiled import compiled_nlpsol

            plugin, options = self._options()[0]
            built = compiled_nlpsol(self.solvers[0], plugin, options)
            if built is not None:
                self.solvers[0], self.compiled = built, True
        self.lbg = np.concatenate([np.zeros(self.n_equalities), np.full(funnel.numel(), -np.inf)])
        self.ubg = np.zeros(self.lbg.size)

    def _cost_and_funnel(self, X, W, S, w_prev, ref) -> tuple[Any, Any]:
        c = self.config
        cost, rows, beta = 0, [], 1.0 - c.margin
        for k in range(self.N):
            e = X[0:2, k + 1] - ref[0:2, k]
            e_dot = X[2:4, k + 1] - ref[2:4, k]
            upper, lower = ref[4:6, k], ref[6:8, k]
            half = 0.5 * (upper - lower)
            cost += c.error_weight * ca.sumsqr(e / half)
            cost += c.velocity_weight * ca.sumsqr(e_dot * c.velocity_time / half)
            cost += c.slack_l1 * ca.sum1(S[:, k]) + c.slack_l2 * ca.sumsqr(S[:, k])
            before = w_prev if k == 0 else W[:, k - 1]
            cost += c.effort_weight * ca.sumsqr(W[:, k])
            cost += c.rate_weight * ca.sumsqr(W[:, k] - before)
            rows += [(e - beta * upper) / half - S[:, k], (beta * lower - e) / half - S[:, k]]
        return cost, ca.vertcat(*rows)

    def _layout(self, X, W, S) -> None:
        """Where ``X``, ``W``, ``S`` lie in the decision vector, and its bounds."""
        nx, nw = X.numel(), W.numel()
        self.n_var = nx + nw + S.numel()
        self._w_at = slice(nx, nx + nw)
        self.lbx = np.full(self.n_var, -np.inf)
        self.ubx = np.full(self.n_var, np.inf)
        self.lbx[self._w_at] = np.tile(self.w_bounds[:, 0], self.N)
        self.ubx[self._w_at] = np.tile(self.w_bounds[:, 1], self.N)
        self.lbx[nx + nw :] = 0.0

    def _options(self) -> list[tuple[str, dict[str, Any]]]:
        """The nlpsol plugins to try in turn, with their options, quiet (an unconverged solve is
        reported in ``stats()``, not raised)."""
        c = self.config
        ipopt = {
            "print_level": 0,
            "sb": "yes",
            "max_iter": c.ipopt_max_iter,
            "tol": c.tol,
            "acceptable_tol": 1e-4,
            "acceptable_iter": 5,
            "warm_start_init_point": "yes",
            "warm_start_bound_push": 1e-6,
            "warm_start_mult_bound_push": 1e-6,
            "mu_init": 1e-3,
        }
        rescue = ("ipopt", {"print_time": False, "error_on_fail": False, "ipopt": ipopt})
        if c.solver == "ipopt":
            return [rescue]
        qp = {
            "print_iter": False,
            "print_header": False,
            "print_info": False,
            "error_on_fail": False,
            "max_iter": c.qp_max_iter,
        }
        sqp = (
            "sqpmethod",
            {
                "print_time": False,
                "error_on_fail": False,
                "print_header": False,
                "print_iteration": False,
                "print_status": False,
                "max_iter": c.max_iter,
                "tol_pr": c.tol,
                "tol_du": c.tol,
                "qpsol": "qrqp",
                "qpsol_options": qp,
            },
        )
        return [sqp, rescue]

    @property
    def solver(self) -> Any:
        """The first solver tried (its ``oracle()`` is the NLP)."""
        return self.solvers[0]

    def initial_guess(self, x0: np.ndarray, w: np.ndarray) -> np.ndarray:
        """A cold start: every node at ``x0``, every torque ``w (2,)``, no slack."""
        guess = np.zeros(self.n_var)
        guess[: NX * (self.N + 1)] = np.tile(x0, self.N + 1)
        guess[self._w_at] = np.tile(np.clip(w, self.w_bounds[:, 0], self.w_bounds[:, 1]), self.N)
        return guess

    def shifted(self, plan: Plan) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The previous solution one interval on (the last node and torque repeated)."""
        N, v = self.N, plan.primal
        X = v[: NX * (N + 1)].reshape(N + 1, NX)
        W = v[self._w_at].reshape(N, 2)
        S = v[self._w_at.stop :].reshape(N, 2)
        primal = np.concatenate(
            [
                np.vstack([X[1:], X[-1:]]).ravel(),
                np.vstack([W[1:], W[-1:]]).ravel(),
                np.vstack([S[1:], S[-1:]]).ravel(),
            ]
        )
        return primal, plan.dual_g, plan.dual_x

    def solve(
        self,
        x0: np.ndarray,
        w_prev: np.ndarray,
        d: np.ndarray,
        ref: np.ndarray,
        warm: tuple[np.ndarray, np.ndarray, np.ndarray],
    ) -> Plan:
        """One solve: each solver in turn from ``warm`` until one converges.

        :param x0: ``(6,)`` the state now
        :param w_prev: ``(2,)`` the applied torque of the last interval
        :param d: ``(2,)`` the estimated disturbance torque, N·m
        :param ref: ``(N, 8)`` per node ``(yd, ẏd, upper, lower)`` of both joints
        :param warm: ``(primal, dual_g, dual_x)`` start
        """
        primal, dual_g, dual_x = warm
        p = np.concatenate([x0, w_prev, d, np.asarray(ref, dtype=np.float64).ravel()])
        for solver in self.solvers:
            sol = solver(
                x0=primal,
                lam_g0=dual_g,
                lam_x0=dual_x,
                lbx=self.lbx,
                ubx=self.ubx,
                lbg=self.lbg,
                ubg=self.ubg,
                p=p,
            )
            stats = solver.stats()
            v = np.asarray(sol["x"]).ravel()
            ok = bool(np.all(np.isfinite(v))) and (
                bool(stats["success"])
                or (stats["return_status"] in STALLED and self.dynamics_residual(v, p) <= self.config.tol)
            )
            if ok:
                break
        dual_g, dual_x = np.asarray(sol["lam_g"]).ravel(), np.asarray(sol["lam_x"]).ravel()
        if solver is not self.solver:
            # an interior point's multipliers start the next SQP badly (it then stalled on 96 of
            # the next 100 solves of the paper pendulum): the rescued plan is passed on without
            dual_g, dual_x = np.zeros_like(dual_g), np.zeros_like(dual_x)
        return Plan(
            v[self._w_at].reshape(self.N, 2),
            ok,
            f"{solver.name()}: {stats['return_status']}",
            v,
            dual_g,
            dual_x,
        )

    def dynamics_residual(self, primal: np.ndarray, p: np.ndarray) -> float:
        """``max |x_0 − x̂|, |x_{k+1} − F(x_k, w_k + d̂)|`` at ``primal``: how far a plan is from
        the model's trajectory."""
        g = np.asarray(self.nlp(primal, p)[1]).ravel()
        return float(np.max(np.abs(g[: self.n_equalities])))
