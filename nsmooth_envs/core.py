"""The task, batched: plant + reference + funnel + reward for ``n`` envs at once.

:class:`TrackingCore` owns the state arrays of ``n`` independent envs and advances them with one
compiled kernel call per step (:mod:`nsmooth_envs.kernel`). :class:`~nsmooth_envs.env.TrackingEnv`
is a core of one, :class:`~nsmooth_envs.vector.TrackingVectorEnv` a core of ``num_envs``, and
``nsmooth.agents.rl.vec_env.TrackingVecEnv`` one for SB3: the physics, the funnel and the reward run through
the same code for all, so env ``k`` of a batch and a single env with the same seed produce
bitwise the same episode. :func:`make_core` fills in the plant's defaults;
:mod:`nsmooth_envs.outcome` turns the kernel's info block into what the envs hand out.

Time: the action is held over the control period ``dt`` (zero-order hold) and applied with **no
computation latency** (the observation at ``t`` and the torque over ``[t, t + dt)``); the funnel
and violation are evaluated at the control instants.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np

from .checks import (
    DT_RANGE,
    ENCODER_RESOLUTION_RANGE,
    MAX_ACTION_DELAY,
    MAX_EPISODE_SECONDS,
    MAX_EPISODE_STEPS,
    MAX_OBS_NOISE,
    MAX_SUBSTEPS,
    PARAM_SPREAD_RANGE,
    as_actions,
    check_flag,
    check_int,
    check_pair,
    check_real,
    check_rows,
    check_str,
    reset_options,
)
from .compiled import PARALLEL_MIN_BATCH, run_rows, splits
from .funnel import FunnelParams, bounds, branch_from_error, xi
from .kernel import layout_array, observe_rows, step_rows, step_threads
from .params import flatten, layout, randomization_mask
from .plants import NX, compiled_plant
from .references import Reference, evaluate_reference
from .task import (
    INFO,
    INFO_SLICES,
    OBS_NAMES,
    REWARD_TYPES,
    STATUS,
    TERMINATION_REASONS,
    quantise,
    reward_kind,
)

__all__ = ["TrackingCore", "make_core", "OBS_NAMES", "INFO_SLICES", "TERMINATION_REASONS", "NOISE_CHUNK"]

NOISE_CHUNK = 256
"""Measurement-noise draws made at a time per env: a row whose ``noise_pos`` reached it needs
:meth:`TrackingCore.refill_noise` before its next step."""


def make_core(plant: str, num_envs: int, **kwargs: Any) -> TrackingCore:
    """A :class:`TrackingCore` of ``num_envs`` envs of ``plant`` with the env kwargs
    (:class:`~nsmooth_envs.env.TrackingEnv`; ``None`` takes the plant's default): what the single
    env, the vector env and ``nsmooth.agents.rl.vec_env`` build on."""
    return TrackingCore(plant, num_envs, **kwargs)


class TrackingCore:
    """``n`` independent tracking tasks on one plant, advanced together.

    Construction arguments are the env kwargs (see :class:`nsmooth_envs.env.TrackingEnv`);
    :func:`make_core` fills in the plant's defaults. Every kwarg is checked here, the one place
    the single env, the vector env and ``nsmooth.agents.rl.vec_env`` share, before anything is allocated
    (``nsmooth_envs.checks``: types strict, ranges the module constants :data:`DT_RANGE` ...
    :data:`PARAM_SPREAD_RANGE`): a wrong type raises ``TypeError``, a value out of range
    ``ValueError``, each naming the kwarg.
    """

    def __init__(
        self,
        plant: str,
        num_envs: int,
        *,
        dt: float | None = None,
        substeps: int | None = None,
        episode_seconds: float = 10.0,
        reference: str | Reference = "paper",
        funnel: FunnelParams | None = None,
        params: Any = None,
        param_spread: float = 0.0,
        obs_noise: float | Sequence[float] = 0.0,
        encoder_resolution: float = 0.0,
        action_delay: int = 0,
        terminate_on_violation: bool = False,
        reward_type: str = "funnel",
        max_episode_steps: int | None = None,
        charge_discount: float = 1.0,
    ) -> None:
        self.plant = compiled_plant(plant)
        dt = self.plant.dt if dt is None else dt
        substeps = self.plant.substeps if substeps is None else substeps
        self.n = check_int("num_envs", num_envs, 1)
        self.dt = check_real("dt", dt, *DT_RANGE, unit="s")
        self.substeps = check_int("substeps", substeps, 1, MAX_SUBSTEPS, unit="RK4 steps per control period")
        self.episode_seconds = check_real(
            "episode_seconds", episode_seconds, 0.0, MAX_EPISODE_SECONDS, low_open=True, unit="s"
        )
        self.n_steps = max(1, round(self.episode_seconds / self.dt))
        if self.n_steps > MAX_EPISODE_STEPS:
            raise ValueError(
                f"episode_seconds / dt must be at most {MAX_EPISODE_STEPS:.0e} steps, got "
                f"episode_seconds={episode_seconds!r} / dt={dt!r} = {self.n_steps} steps"
            )
        if max_episode_steps is not None:
            self.n_steps = min(self.n_steps, check_int("max_episode_steps", max_episode_steps, 1))
        params_cls = self.plant.params_cls
        if params is None:
            params = params_cls()
        if not isinstance(params, params_cls):
            raise TypeError(f"params must be a {params_cls.__name__}, got {type(params).__name__}")
        self.nominal_params = params
        self._nominal = flatten(params)
        if not np.all(np.isfinite(self._nominal)):
            raise ValueError(f"params must be finite, got {params!r}")
        self.param_spread = check_real("param_spread", param_spread, *PARAM_SPREAD_RANGE, high_open=True)
        self._spread_mask = randomization_mask(params_cls, self.plant.randomized)
        funnel = self.plant.funnel if funnel is None else funnel
        if not isinstance(funnel, FunnelParams):
            raise TypeError(f"funnel must be a FunnelParams, got {type(funnel).__name__}")
        self.funnel = funnel
        std = np.array(check_pair("obs_noise", obs_noise, 0.0, MAX_OBS_NOISE, unit="rad, rad/s"))
        self.noise_std = std
        self.encoder_resolution = check_real(
            "encoder_resolution", encoder_resolution, 0.0, ENCODER_RESOLUTION_RANGE[1], unit="rad per count"
        )
        finest = ENCODER_RESOLUTION_RANGE[0]
        if 0 < self.encoder_resolution < finest:
            raise ValueError(
                f"encoder_resolution must be 0 (no encoder) or in [{finest:g}, 2π] rad per "
                f"count, got {encoder_resolution!r}"
            )
        self.sensor = np.array([*std, self.encoder_resolution])  # task.SENSOR
        self.action_delay = check_int(
            "action_delay", action_delay, 0, MAX_ACTION_DELAY, unit="control periods"
        )
        self.terminate_on_violation = check_flag("terminate_on_violation", terminate_on_violation)
        self.reward_kind = reward_kind(check_str("reward_type", reward_type, REWARD_TYPES))
        self.reward_type = reward_type
        self.charge_discount = check_real("charge_discount", charge_discount, 0.0, 1.0, unit="per step")
        self._layout = layout_array(self.plant.plant_id, layout(params_cls))  # what the kernel reads where
        self.u_max = float(params.torque_limit)
        self._allocate(reference)

    def _allocate(self, reference: str | Reference) -> None:
        """Every env's state arrays (the kernel's ``state``), at the nominal plant."""
        n = self.n
        self.x = np.zeros((n, NX))
        self.steps = np.zeros(n, dtype=np.int64)
        self.p = np.tile(self._nominal, (n, 1))
        self._uniform_p = True  # every row of p the same: the step kernel loads it once
        self._set_reference(reference)
        self.fun = np.tile(self.funnel.as_array(), (n, 1, 1))
        self.branch = np.ones((n, 2))
        self._noisy = bool(np.any(self.noise_std > 0))
        self.noise_buf = np.zeros((n, NOISE_CHUNK, 4) if self._noisy else (1, 1, 4))
        self.noise_pos = np.full(n, NOISE_CHUNK, dtype=np.int64)
        self.rngs: list[np.random.Generator] = [np.random.default_rng() for _ in range(n)]
        self._all = np.ones(n, dtype=bool)
        self._held = np.zeros(n, dtype=np.int64)
        self.actuator = np.zeros((n, self.action_delay, 2))  # commands yet to act, oldest first
        self.seen = np.zeros((n, 2))  # the encoder's last counts (as angles)
        self.action_shape: tuple[int, ...] = (n, 2)
        """The shape :meth:`step` takes: ``(n, 2)``; a single env sets ``(2,)``."""
        self._pack()
        if not self.reference.random:
            self._initial_state(self.plant.q0, (0.0, 0.0), self.reference, self._fixed_ref)  # fail early

    # --- reset ----------------------------------------------------------------------------
    def _set_reference(self, reference: str | Reference) -> None:
        """Adopt a reference family: its fixed coefficients (if not random) and a buffer of the
        right shape for every env's episode coefficients."""
        self.reference, self._fixed_ref, shape = self._family(reference)
        self._default_start: tuple[np.ndarray, np.ndarray] | None = None
        self.ref = np.zeros((self.n,) + shape)

    def _family(self, reference: str | Reference) -> tuple[Reference, np.ndarray | None, tuple]:
        """A reference family, its fixed coefficients (None if random) and their shape."""
        family = self.plant.make_reference(reference)
        fixed = None if family.random else family.sample(None, 0.0)
        probe = fixed if fixed is not None else family.sample(np.random.default_rng(0), self.episode_seconds)
        return family, fixed, probe.shape

    def _initial_state(self, q0, qdot0, family: Reference, ref: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Initial state row and funnel branch; raises if e(0) is not strictly inside."""
        q0 = np.asarray(q0, dtype=np.float64).reshape(2)
        qdot0 = np.asarray(qdot0, dtype=np.float64).reshape(2)
        if not (np.all(np.isfinite(q0)) and np.all(np.isfinite(qdot0))):
            raise ValueError(f"initial state must be finite, got q0={q0}, qdot0={qdot0}")
        e0 = q0 - np.array([evaluate_reference(family.kind, ref[None], 0, i, 0.0)[0] for i in range(2)])
        f = self.funnel.as_array()
        # per output, on floats: numba compiles these scalar signatures in a fraction of the time
        # the array ones take (bounds: 0.5 s against 2.3 s), and a first run compiles them
        branch, upper, lower, xi0 = np.empty(2), np.empty(2), np.empty(2), np.empty(2)
        for i in range(2):
            branch[i] = branch_from_error(float(e0[i]))
            upper[i], lower[i], _, _ = bounds(0.0, float(branch[i]), *f[i].tolist())
            xi0[i] = xi(float(e0[i]), float(upper[i]), float(lower[i]))
        if np.any(xi0 >= 1.0):
            raise ValueError(
                f"the initial tracking error e(0)={e0} lies outside the funnel "
                f"(lower={lower}, upper={upper}, xi(0)={xi0}); widen funnel.psi0 or move q0"
            )
        return np.concatenate([q0, qdot0, np.zeros(2)]), branch

    def _options(self, options: dict | None, rows: np.ndarray) -> dict[str, Any]:
        """The reset options, checked, with every default filled in; nothing is changed yet."""
        options = reset_options(options)
        plan = {"given_start": "q0" in options or "qdot0" in options}
        if "reference" in options:
            if len(rows) != self.n:
                raise ValueError("options['reference'] needs every env reset at once")
            plan["family"] = self._family(options["reference"])
        spread = options.get("param_spread", self.param_spread)
        plan["spread"] = check_real("options['param_spread']", spread, *PARAM_SPREAD_RANGE, high_open=True)
        plan["base"] = self._nominal
        if "params" in options:
            if not isinstance(options["params"], self.plant.params_cls):
                raise TypeError(f"options['params'] must be a {self.plant.params_cls.__name__}")
            plan["base"] = flatten(options["params"])
        plan["q0"] = check_rows("q0", options.get("q0", self.plant.q0), self.n)
        plan["qdot0"] = check_rows("qdot0", options.get("qdot0", (0.0, 0.0)), self.n)
        return plan

    def reset(self, rows: np.ndarray, options: dict | None, obs: np.ndarray, info: np.ndarray) -> None:
        """Start new episodes in ``rows`` (each drawing from its own ``self.rngs[b]``) and write
        their first observation and info into ``obs`` / ``info``.

        Everything is drawn and checked before anything changes: a reset that raises (an
        initial error outside the funnel, a bad option) leaves the envs and their generators as
        they were."""
        rows = np.asarray(rows, dtype=np.int64)
        plan = self._options(options, rows)
        family, fixed, shape = plan.get("family", (self.reference, self._fixed_ref, self.ref.shape[1:]))
        q0, qdot0 = plan["q0"], plan["qdot0"]
        # One start for every row when nothing about it is drawn or given per env (autoreset of
        # a large batch would otherwise pay the per-row Python below on every step); the
        # default one is computed once per reference.
        shared = fixed is not None and q0.strides[0] == 0 and qdot0.strides[0] == 0
        start = None
        if shared:
            cached = None if "family" in plan or plan["given_start"] else self._default_start
            start = cached or self._initial_state(q0[0], qdot0[0], family, fixed)
        drawn = self._draw(rows, plan, (family, fixed, shape), shared)
        # commit
        if "family" in plan:
            self.reference, self._fixed_ref, self._default_start = family, fixed, None
            self.ref = np.zeros((self.n,) + shape)
        if shared and not plan["given_start"]:
            self._default_start = start
        spread, base = plan["spread"], plan["base"]
        same = len(rows) == self.n or (self._uniform_p and np.array_equal(self.p[0], base))
        self._uniform_p = spread == 0 and same
        self.p[rows], self.steps[rows] = base, 0
        if shared:
            self.x[rows], self.branch[rows], self.ref[rows] = start[0], start[1], fixed
        for key, target in (
            ("p", self.p),
            ("x", self.x),
            ("branch", self.branch),
            ("ref", self.ref),
            ("noise", self.noise_buf),
        ):
            if key in drawn:
                target[rows] = drawn[key]
        if "noise" in drawn:
            self.noise_pos[rows] = 0
        self.actuator[rows] = 0.0  # nothing commanded yet [A16]
        if self.encoder_resolution > 0:
            self.seen[rows] = quantise(self.x[rows, :2], self.encoder_resolution)
        self._pack()
        observe_rows(self._task, self._state, rows, obs, info)

    def _draw(
        self, rows: np.ndarray, plan: dict[str, Any], reference: tuple, shared: bool
    ) -> dict[str, np.ndarray]:
        """What each reset row draws from its own generator, in the single env's order (true
        plant, reference and initial state, measurement noise), into new arrays; on failure the
        generators are put back as they were."""
        spread, (family, fixed, shape) = plan["spread"], reference
        if not (spread > 0 or self._noisy or not shared):
            return {}
        states = [self.rngs[b].bit_generator.state for b in rows]
        drawn: dict[str, Any] = {}
        if spread > 0:
            drawn["p"] = np.tile(plan["base"], (len(rows), 1))
        if not shared:
            drawn["x"], drawn["branch"] = np.empty((len(rows), NX)), np.empty((len(rows), 2))
            drawn["ref"] = np.empty((len(rows),) + shape)
        if self._noisy:
            drawn["noise"] = np.empty((len(rows), NOISE_CHUNK, 4))
        n_random = int(self._spread_mask.sum())
        try:
            for r, b in enumerate(rows):
                rng = self.rngs[b]
                if spread > 0:
                    drawn["p"][r, self._spread_mask] *= 1.0 + spread * rng.uniform(-1.0, 1.0, n_random)
                if not shared:
                    ref = fixed if fixed is not None else family.sample(rng, self.episode_seconds)
                    drawn["x"][r], drawn["branch"][r] = self._initial_state(
                        plan["q0"][b], plan["qdot0"][b], family, ref
                    )
                    drawn["ref"][r] = ref
                if self._noisy:
                    drawn["noise"][r] = rng.standard_normal((NOISE_CHUNK, 4))
        except Exception:
            for b, state in zip(rows, states, strict=True):
                self.rngs[b].bit_generator.state = state
            raise
        return drawn

    def seed(self, seeds: Sequence[int | None]) -> None:
        """Seed env ``k`` with ``seeds[k]`` (None: keep its generator), with the generator
        ``TrackingEnv.reset(seed=seeds[k])`` makes (Gymnasium's ``np_random``)."""
        if len(seeds) != self.n:
            raise ValueError(f"need one seed per env ({self.n}), got {len(seeds)}")
        for k, s in enumerate(seeds):
            if s is not None:
                self.rngs[k], _ = gym.utils.seeding.np_random(s)

    # --- snapshot (an exact resume of training) -------------------------------------------------
    STATE_ARRAYS = ("x", "steps", "p", "ref", "fun", "branch", "noise_buf", "noise_pos", "actuator", "seen")
    """The kernel's ``state`` arguments, in its order (:meth:`_pack`): everything steps and resets
    change, and what :meth:`get_state` copies."""

    def get_state(self) -> dict[str, Any]:
        """Where every env is: copies of :data:`STATE_ARRAYS`, whether the rows share one
        parameter vector, and each env's generator state (plain ints: JSON-able). A core made
        with the same arguments continues bitwise after :meth:`set_state` of it."""
        return {
            "arrays": {name: getattr(self, name).copy() for name in self.STATE_ARRAYS},
            "uniform_p": bool(self._uniform_p),
            "reference_kind": self.reference.kind,
            "rngs": [rng.bit_generator.state for rng in self.rngs],
        }

    def set_state(self, state: dict[str, Any]) -> None:
        """Put the envs where :meth:`get_state` found them; everything is checked before anything
        changes.

        :raises ValueError: an array of another shape or type (a core made with other
            arguments), a missing field, or generator states of another kind or number
        """
        arrays, rngs = state.get("arrays"), state.get("rngs")
        if not isinstance(arrays, dict) or not isinstance(rngs, list) or "uniform_p" not in state:
            raise ValueError("not a core state (arrays, uniform_p, rngs)")
        for name in self.STATE_ARRAYS:
            ours, theirs = getattr(self, name), arrays.get(name)
            if not isinstance(theirs, np.ndarray) or theirs.shape != ours.shape or theirs.dtype != ours.dtype:
                got = (
                    "missing"
                    if theirs is None
                    else f"{getattr(theirs, 'dtype', type(theirs).__name__)} {getattr(theirs, 'shape', '')}"
                )
                raise ValueError(
                    f"core state: {name} must be {ours.dtype} {ours.shape}, got {got} "
                    "(a core made with other arguments?)"
                )
        kind = type(self.rngs[0].bit_generator).__name__
        if len(rngs) != self.n or any(
            not isinstance(r, dict) or r.get("bit_generator") != kind for r in rngs
        ):
            raise ValueError(f"core state: need {self.n} {kind} generator states")
        if state.get("reference_kind") != self.reference.kind:
            raise ValueError(
                f"core state: of the reference kind {state.get('reference_kind')!r}, "
                f"this core tracks {self.reference.kind!r}"
            )
        for r in rngs:  # a malformed state raises here, before anything changed
            type(self.rngs[0].bit_generator)().state = r
        for name in self.STATE_ARRAYS:
            getattr(self, name)[...] = arrays[name]  # in place: the packed kernel arguments stay valid
        self._uniform_p = bool(state["uniform_p"])
        self._default_start = None  # a cache, recomputed as it was
        for rng, r in zip(self.rngs, rngs, strict=True):
            rng.bit_generator.state = r

    # --- the kernel's arguments (nsmooth_envs.kernel) ----------------------------------------
    def _pack(self) -> None:
        """The kernel's ``task`` and ``state`` tuples, made once (0.35 µs a call otherwise, 4 % of a
        single env's step) and anew whenever an array in them is replaced (a new reference)."""
        self._task = (
            self._layout,
            self.dt,
            self.substeps,
            self.n_steps,
            self.reference.kind,
            self.sensor,
            self.terminate_on_violation,
            self.reward_kind,
            self.charge_discount,
        )
        self._state = tuple(getattr(self, name) for name in self.STATE_ARRAYS)
        self._kernel_args = (*self._task, *self._state)  # step_rows' leading arguments

    # --- step -----------------------------------------------------------------------------
    @property
    def noisy(self) -> bool:
        """Whether the observations carry measurement noise (drawn ahead, :meth:`refill_noise`)."""
        return self._noisy

    def loop_arguments(self) -> tuple:
        """``(task, state, uniform, held)``: what :func:`~nsmooth_envs.kernel.step_rows` takes
        before the action, for a compiled loop that steps the rows itself
        (:mod:`nsmooth_envs.closed_loop`); valid until the next reset."""
        return self._task, self._state, self._uniform_p, self._held

    def refill_noise(self) -> None:
        """New draws for every row that has used its measurement noise up (before a step)."""
        refill = np.flatnonzero(self.noise_pos >= NOISE_CHUNK)
        for b in refill:
            self.noise_buf[b] = self.rngs[b].standard_normal((NOISE_CHUNK, 4))
        self.noise_pos[refill] = 0

    def new_buffers(self) -> tuple[np.ndarray, np.ndarray]:
        """Fresh output arrays (never reused, so users may keep what they are handed): the
        observations ``(n, len(OBS_NAMES))`` and the info block ``(fields, n)``."""
        return np.empty((self.n, len(OBS_NAMES))), np.empty((INFO.size, self.n))

    def step(
        self,
        action: np.ndarray,
        active: np.ndarray | None,
        obs: np.ndarray,
        info: np.ndarray,
        repeat: int = 1,
    ) -> np.ndarray:
        """Advance the ``active`` rows (all when None) by ``repeat`` control periods under the
        same action (each row stopping at the end of its episode).

        ``repeat = k`` gives bitwise what ``k`` calls with ``repeat = 1`` give, in one kernel
        call (action repeat for RL, without ``k`` trips through Python). ``info``'s reward and
        cost fields are then the sums over the steps taken, the rest the last step's.

        :return: the number of control periods each row took, ``(n,)`` (a buffer of the core's,
            overwritten by the next call)
        """
        u = as_actions(action, self.action_shape)
        if u.ndim != 1:
            u = u.reshape(-1)  # the kernel reads env b's torques at u[2 b], u[2 b + 1]
        if repeat != 1 and (int(repeat) != repeat or repeat < 1):
            raise ValueError(f"repeat must be a positive integer, got {repeat!r}")
        return self._advance(u, self._all if active is None else active, obs, info, int(repeat))

    def _advance(
        self, u: np.ndarray, active: np.ndarray, obs: np.ndarray, info: np.ndarray, repeat: int
    ) -> np.ndarray:
        """:meth:`step` on checked torques, flat ``(2 n,)``."""
        held = self._held
        if self._noisy and repeat > 1:  # the noise buffer is refilled between periods
            reward, cost = np.zeros(self.n), np.zeros(self.n)
            held = np.zeros(self.n, dtype=np.int64)
            running = active.copy()
            for _ in range(repeat):
                self._advance(u, running, obs, info, 1)
                reward[running] += info[INFO.reward, running]
                cost[running] += info[INFO.cost, running]
                held[running] += 1
                running &= (info[INFO.status, :] == STATUS.ok) & (self.steps < self.n_steps)
                if not running.any():
                    break
            info[INFO.reward, active], info[INFO.cost, active] = reward[active], cost[active]
            return held
        if self._noisy:
            self.refill_noise()
        args = (*self._kernel_args, u, active, self._uniform_p, repeat, held, obs, info)
        if self.n < PARALLEL_MIN_BATCH or not splits(self.n):  # one kernel call, which checks every action
            bad = step_rows(0, self.n, *args)
        else:  # threads split the batch: check every action before any row moves (a finite
            # sum has no NaN or inf in it: the full check only runs when the sum is not finite)
            bad_rows = []
            finite = np.isfinite(u)  # (not u.sum(): inf + -inf warns)
            if not finite.all():
                bad_rows = np.flatnonzero(active & ~finite.reshape(-1, 2).all(axis=1))
            bad = (
                int(bad_rows[0])
                if len(bad_rows)
                else max(run_rows(step_rows, self.n, *args, threaded=step_threads))
            )
        if bad >= 0:
            where = f" of env {bad}" if self.n > 1 else ""
            got = u[2 * bad : 2 * bad + 2].tolist()
            raise ValueError(f"action{where} must be finite, got {got}; the state is unchanged")
        return held
