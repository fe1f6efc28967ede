"""The funnel-constrained NMPC as a batched ``predict`` policy (docs/design.md#policy-contract):
:class:`NMPC`.

Every ``hold`` env steps (100 Hz at ``dt = 1 ms``) each env's problem
(:class:`~nsmooth.controllers.nmpc.ocp.FunnelOCP`) is solved from its measured ``q, q̇`` and the
observed bristle states ``ẑ``; the first interval's applied torque ``w`` is held until the next
solve and commanded through the nominal deadzone's exact inverse. In between nothing is solved.

* **Bristle observer**: ``z`` is hidden, but it is driven by the velocity alone
  (``z' = v − σ0 |v| z / g(v)``, ``z(0) = 0`` at every reset), so ``ẑ`` integrates the nominal
  LuGre rate along the measured velocity (linear between samples, RK4): exact on the nominal
  plant up to the velocity's shape within a period (measured on the paper scenarios: ``|z − ẑ|``
  at most 1.5e-3 rad, 3 % of the steady deflection, in the fastest part of the transient).
* **Disturbance observer** (offset-free MPC): the true plant is not the nominal one
  (``param_spread``; the deadzone's true break points make the applied torque differ from the
  planned ``w``), so each env step the measured velocity is compared with the nominal model's
  one-step prediction, and the unexplained torque ``M(q) (v − v̂)/dt`` corrects the estimate
  ``d̂ ← d̂ + L (M (v − v̂)/dt)`` (``L`` = ``disturbance_gain``), which the prediction adds to
  ``w``. On the nominal plant ``|d̂|`` stays near 1e-4 N·m after the transient (measured over
  3 s on both plants).
* **Failures**: a solve that does not converge (or raises) is counted in :attr:`NMPC.failures`
  and the env falls back on the rest of its last good plan (shifted: the standard MPC
  fallback); once that is used up, on computed-torque PD with the nominal model
  (:class:`~nsmooth.controllers.classical.ComputedTorquePD`), counted in :attr:`NMPC.fallback_solves`.
  It never raises for a failed solve.
* **Timing**: the wall time of every solve is appended to :attr:`NMPC.solve_times` (s), its
  CPU time to :attr:`NMPC.solve_cpu_times`; the env waits for the solver (no computation
  latency is modelled): an offline oracle, not a real-time controller.
* **What it is told** (an oracle): the nominal plant, the env's funnel rate and its reference
  family (:mod:`nsmooth.controllers.nmpc.horizon`); not the true plant, not the hidden state.
"""

from __future__ import annotations

import time
from collections import Counter
from dataclasses import asdict
from typing import Any

import numpy as np

from nsmooth_envs.compiled import jit
from nsmooth_envs.funnel import FunnelParams
from nsmooth_envs.nonsmooth import lugre_rates
from nsmooth_envs.params import flatten, offsets
from nsmooth_envs.plants import get_plant
from nsmooth_envs.references import Reference

from ..base import ArrayState, NominalPlant, StatefulPolicy
from ..classical import ComputedTorquePD
from .horizon import ReferencePreview, funnel_horizon
from .model import deadzone_inverse_exact, joint_params
from .ocp import FunnelOCP, NMPCConfig, Plan, applied_torque_bound

__all__ = ["NMPC", "NMPCState", "OBSERVED"]

OBSERVED = ("q", "qdot", "yd", "yd_dot", "yd_ddot", "upper", "lower", "upper_dot", "lower_dot")
"""The observation fields the NMPC reads, per joint (and ``t``)."""

_SOLVERS: dict[tuple, FunnelOCP] = {}  # built problems, by what they are built from


@jit
def _bristle_rates(speed, z, joints, out):
    """The LuGre bristle rate ``ż`` of every row and joint of ``speed``, ``z (n, 2)`` into ``out``;
    ``joints (6, 2)``: σ0, σ1, Tv, vs, Ts, Tc per joint (a loop over the rows: numba compiles the
    same function on whole arrays in ~20 s)."""
    for b in range(speed.shape[0]):
        for j in range(2):
            out[b, j] = lugre_rates(
                speed[b, j], z[b, j], joints[0, j], joints[1, j], joints[2, j], joints[3, j], joints[4, j],
                joints[5, j],
            )[0]  # fmt: skip


class NMPCState(ArrayState):
    """Per-env state: bristle estimates ``z_hat (n, 2)``, last velocities ``v_prev (n, 2)``, the
    disturbance estimate ``d_hat (n, 2)`` and the velocity the nominal model predicts for the
    next step ``v_pred (n, 2)``, the held applied torque ``w (n, 2)`` and command ``u (n, 2)``,
    the last good plan ``plan (n, N, 2)`` and its age in intervals ``plan_age (n,)`` (``N``: none
    left), the warm start ``primal``, ``dual_g``, ``dual_x`` and ``started (n,)``."""

    ARRAYS = (
        "z_hat",
        "v_prev",
        "d_hat",
        "v_pred",
        "w",
        "u",
        "plan",
        "plan_age",
        "primal",
        "dual_g",
        "dual_x",
        "started",
    )

    def __init__(self, n: int, horizon: int, n_var: int, n_g: int) -> None:
        self.z_hat, self.v_prev = np.zeros((n, 2)), np.zeros((n, 2))
        self.d_hat, self.v_pred = np.zeros((n, 2)), np.zeros((n, 2))
        self.w, self.u = np.zeros((n, 2)), np.zeros((n, 2))
        self.plan = np.zeros((n, horizon, 2))
        self.plan_age = np.full(n, horizon, dtype=np.int64)
        self.primal, self.dual_g, self.dual_x = np.zeros((n, n_var)), np.zeros((n, n_g)), np.zeros((n, n_var))
        self.started = np.zeros(n)


class NMPC(StatefulPolicy):
    """Funnel-constrained nonlinear MPC (the module docstring), batched over envs.

    :param plant: the nominal plant (``action_delay`` must be 0: no latency is modelled)
    :param name: label
    :param config: the settings
    :param funnel: the env's funnel (its rate ``a`` extends the observed bounds over the
        horizon); default: the plant's paper funnel
    :param reference: the env's reference family (previewed exactly if fixed); default: the
        plant's paper reference
    """

    def __init__(
        self,
        plant: NominalPlant,
        name: str = "NMPC",
        config: NMPCConfig | None = None,
        funnel: FunnelParams | None = None,
        reference: Reference | None = None,
    ) -> None:
        super().__init__(plant, name)
        if plant.action_delay:
            raise ValueError(
                f"{name}: the NMPC models no actuation latency (action_delay="
                f"{plant.action_delay}); use an env with action_delay=0"
            )
        self.config = config or NMPCConfig()
        spec = get_plant(plant.name)
        self.funnel_rate = float((funnel or spec.funnel).a)
        self.preview = ReferencePreview(spec.reference if reference is None else reference)
        self._p = flatten(plant.params)
        at = offsets(spec.params_cls)
        self._joints = [joint_params(self._p, at.friction_sigma0, at.deadzone_dr, j) for j in range(2)]
        self._w_bounds = applied_torque_bound(self._p, at.friction_sigma0, at.deadzone_dr, plant.torque_limit)
        self.ocp = self._problem()
        self.tau = self.ocp.interval * np.arange(1, self.config.horizon + 1)
        self._cols = {f: [plant.obs_names.index(f"{f}_{i}") for i in range(2)] for f in OBSERVED}
        self._backup = ComputedTorquePD(plant)
        self.solve_times: list[float] = []
        """Wall time of every solve, s."""
        self.solve_cpu_times: list[float] = []
        """CPU time of every solve, s (the process's: on a shared machine the wall time also
        counts the waits for a core)."""
        self.failures = 0
        """Solves that did not converge (or raised)."""
        self.fallback_solves = 0
        """Solves after which no plan was left: computed-torque PD held the interval."""
        self.statuses: Counter[str] = Counter()
        """The solver's return status of every solve."""

    def _problem(self) -> FunnelOCP:
        """The problem for this plant, nominal parameters, ``dt`` and configuration (built once
        per process: IPOPT's setup is the slow part of a short run)."""
        key = (self.plant.name, self._p.tobytes(), self.plant.dt, self._w_bounds.tobytes(), self.config)
        if key not in _SOLVERS:
            _SOLVERS[key] = FunnelOCP(self.plant.name, self._p, self.plant.dt, self._w_bounds, self.config)
        return _SOLVERS[key]

    def initial_state(self, n: int) -> NMPCState:
        """Per env: no plan yet (the first solve starts cold), the observers at rest."""
        return NMPCState(n, self.config.horizon, self.ocp.n_var, self.ocp.lbg.size)

    def _field(self, obs: np.ndarray, f: str) -> np.ndarray:
        return obs[:, self._cols[f]]

    # -- the bristle observer --
    def _observe_bristles(self, state: NMPCState, v: np.ndarray, fresh: np.ndarray) -> None:
        """``ẑ`` one period on along the velocity from ``v_prev`` to ``v`` (two RK4 steps);
        ``ẑ = 0`` where an episode starts."""
        J1, J2 = self._joints
        joints = np.array([[a, b] for a, b in zip(J1[:6], J2[:6], strict=True)], dtype=np.float64)

        def rate(speed: np.ndarray, z: np.ndarray) -> np.ndarray:
            out = np.empty(np.shape(speed))
            _bristle_rates(
                np.ascontiguousarray(speed, dtype=np.float64),
                np.ascontiguousarray(z, dtype=np.float64),
                joints,
                out,
            )
            return out

        z, v0, h = state.z_hat, state.v_prev, 0.5 * self.plant.dt
        for s in range(2):
            va, vm, vb = (v0 + (v - v0) * (s + f) / 2 for f in (0.0, 0.5, 1.0))
            k1 = rate(va, z)
            k2 = rate(vm, z + 0.5 * h * k1)
            k3 = rate(vm, z + 0.5 * h * k2)
            k4 = rate(vb, z + h * k3)
            z = z + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
        state.z_hat[...] = np.where(fresh[:, None], 0.0, z)
        state.v_prev[...] = v

    # -- the policy --
    def _compute(self, obs: np.ndarray, state: NMPCState, reset: np.ndarray) -> np.ndarray:
        if not np.all(np.isfinite(obs)):
            raise ValueError(f"{self.name}: non-finite observation")
        fresh = reset | (state.started == 0)
        q, v = self._field(obs, "q"), self._field(obs, "qdot")
        self._observe_disturbance(state, q, v, fresh)
        self._observe_bristles(state, v, fresh)
        if fresh.any():
            state.plan_age[fresh], state.w[fresh], state.started[fresh] = self.config.horizon, 0.0, 1.0
        step = np.rint(obs[:, self._t_col] / self.plant.dt).astype(np.int64)
        due = np.flatnonzero(fresh | (step % self.config.hold == 0))
        if due.size:
            self._solve_rows(obs[due], state, due, fresh[due])
        for b in range(len(obs)):  # what the nominal plant will do in this step, for the observer
            x = np.concatenate([q[b], v[b], state.z_hat[b]])
            state.v_pred[b] = np.asarray(self.ocp.sample_step(x, state.w[b] + state.d_hat[b])).ravel()[2:4]
        return state.u.copy()

    def _observe_disturbance(self, state: NMPCState, q: np.ndarray, v: np.ndarray, fresh: np.ndarray) -> None:
        """``d̂ ← d̂ + L M(q) (v − v̂)/dt``, bounded; ``d̂ = 0`` where an episode starts."""
        gain = self.config.disturbance_gain
        if gain == 0:
            return
        mass = get_plant(self.plant.name).mass_matrix(q, self.plant.params)
        torque = np.einsum("nij,nj->ni", mass, v - state.v_pred) / self.plant.dt
        bound = self.config.disturbance_limit * self.plant.torque_limit
        state.d_hat[...] = np.where(fresh[:, None], 0.0, np.clip(state.d_hat + gain * torque, -bound, bound))

    def horizon(self, obs: np.ndarray) -> np.ndarray:
        """``(n, N, 8)`` per node ``(yd, ẏd, upper, lower)`` of both joints."""
        f, a = self._field, self.funnel_rate
        yd, yd_dot = self.preview(
            obs[:, self._t_col], (f(obs, "yd"), f(obs, "yd_dot"), f(obs, "yd_ddot")), self.tau
        )
        upper = funnel_horizon(f(obs, "upper"), f(obs, "upper_dot"), a, self.tau)
        lower = funnel_horizon(f(obs, "lower"), f(obs, "lower_dot"), a, self.tau)
        return np.concatenate([yd, yd_dot, upper, lower], axis=2)

    def _solve_rows(self, obs: np.ndarray, state: NMPCState, rows: np.ndarray, fresh: np.ndarray) -> None:
        """Solve the problem of every env in ``rows`` and set its held torque."""
        horizon, ocp = self.horizon(obs), self.ocp
        for r, b in enumerate(rows):
            x0 = np.concatenate(
                [self._field(obs[r : r + 1], "q")[0], self._field(obs[r : r + 1], "qdot")[0], state.z_hat[b]]
            )
            if fresh[r] or state.plan_age[b] > 0:  # no warm start from the last solve
                warm = (ocp.initial_guess(x0, state.w[b]), np.zeros(ocp.lbg.size), np.zeros(ocp.n_var))
            else:
                warm = ocp.shifted(
                    Plan(state.plan[b], True, "", state.primal[b], state.dual_g[b], state.dual_x[b])
                )
            plan = self._timed_solve(x0, state.w[b], state.d_hat[b], horizon[r], warm)
            if plan is not None and plan.ok:
                state.plan[b], state.plan_age[b] = plan.w, 0
                state.primal[b], state.dual_g[b], state.dual_x[b] = plan.primal, plan.dual_g, plan.dual_x
            else:
                self.failures += 1
                state.plan_age[b] += 1
            if state.plan_age[b] < self.config.horizon:
                state.w[b] = state.plan[b, state.plan_age[b]]
            else:
                self.fallback_solves += 1
                backup, _ = self._backup.predict(obs[r])
                state.w[b] = np.clip(backup, self._w_bounds[:, 0], self._w_bounds[:, 1])
            state.u[b] = self._command(state.w[b])

    def _timed_solve(
        self, x0: np.ndarray, w_prev: np.ndarray, d: np.ndarray, horizon: np.ndarray, warm: tuple
    ) -> Plan | None:
        """One solve, timed and its status counted; None if the solver raised."""
        start, cpu = time.perf_counter(), time.process_time()
        try:
            plan = self.ocp.solve(x0, w_prev, d, horizon, warm)
        except Exception as exc:  # CasADi raises RuntimeError on an evaluation error
            self.statuses[f"raised {type(exc).__name__}"] += 1
            plan = None
        else:
            self.statuses[plan.status] += 1
        self.solve_times.append(time.perf_counter() - start)
        self.solve_cpu_times.append(time.process_time() - cpu)
        return plan

    def _command(self, w: np.ndarray) -> np.ndarray:
        """The command that gives the applied torque ``w (2,)`` through the nominal deadzone."""
        u = np.array(
            [deadzone_inverse_exact(w[j], J.dr, J.dl, J.mr, J.ml) for j, J in enumerate(self._joints)]
        )
        return np.clip(u, -self.plant.torque_limit, self.plant.torque_limit)

    # -- reporting and persistence --
    def solve_summary(self) -> dict[str, Any]:
        """``solves``, ``median_ms``, ``p95_ms``, ``max_ms`` of :attr:`solve_times`,
        ``median_cpu_ms`` of :attr:`solve_cpu_times`, ``failures``, ``fallback_solves``, the
        preview's ``extrapolated`` rows and the solvers' ``statuses``."""
        times, cpu = np.asarray(self.solve_times) * 1e3, np.asarray(self.solve_cpu_times) * 1e3

        def stat(values: np.ndarray, q: float) -> float:
            return float(np.percentile(values, q)) if values.size else float("nan")

        return {
            "solves": int(times.size),
            "median_ms": stat(times, 50),
            "p95_ms": stat(times, 95),
            "max_ms": stat(times, 100),
            "median_cpu_ms": stat(cpu, 50),
            "failures": self.failures,
            "fallback_solves": self.fallback_solves,
            "extrapolated": self.preview.extrapolated,
            "statuses": dict(self.statuses),
        }

    def _config_dict(self) -> dict[str, Any]:
        return {"config": asdict(self.config), "funnel_rate": self.funnel_rate}

    @classmethod
    def _from_config_dict(cls, d: dict[str, Any], plant: NominalPlant, name: str) -> NMPC:
        spec = get_plant(plant.name)
        funnel = FunnelParams(spec.funnel.psi0, spec.funnel.psi_ss, spec.funnel.M, d["funnel_rate"])
        return cls(plant, name, NMPCConfig(**d["config"]), funnel)
