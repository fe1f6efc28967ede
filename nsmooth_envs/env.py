"""``TrackingEnv``: one nonsmooth plant tracking a reference inside a prescribed funnel."""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.envs.registration import EnvSpec
from gymnasium.error import ResetNeeded

from .checks import reset_options
from .core import OBS_NAMES, TERMINATION_REASONS, TrackingCore, make_core
from .funnel import FunnelParams
from .outcome import info_from_block, step_outcome
from .references import Reference

__all__ = ["TrackingEnv", "obs_index", "render_fps"]


def render_fps(dt: float, repeat: int = 1) -> int:
    """Frames per second of a video with one frame per step (``metadata["render_fps"]``): real
    time for steps of ``repeat`` control periods of ``dt`` seconds."""
    return max(1, round(1.0 / (dt * repeat)))


def obs_index(env: Any, name: str) -> int:
    """Index of the observation field ``name`` (e.g. ``"e_0"``) in ``env``'s observations.

    :param env: a :class:`TrackingEnv`, :class:`~nsmooth_envs.vector.TrackingVectorEnv` or any
        wrapper of one
    """
    names = env.unwrapped.obs_names if hasattr(env, "unwrapped") else OBS_NAMES
    try:
        return names.index(name)
    except ValueError:
        raise ValueError(f"no observation field {name!r}; fields: {names}") from None


class TaskAttributes:
    """Public, read-only views of the task, shared by the single and the vector env."""

    _core: TrackingCore

    @property
    def core(self) -> TrackingCore:
        """The batch of tracking tasks behind the env (one row for a single env): what
        :mod:`nsmooth_envs.closed_loop` steps directly."""
        return self._core

    @property
    def dt(self) -> float:
        """Control period, s."""
        return self._core.dt

    @property
    def nominal_params(self) -> Any:
        """The nominal plant parameters (what a controller may know)."""
        return self._core.nominal_params

    @property
    def funnel(self) -> FunnelParams:
        """The prescribed-performance funnel parameters."""
        return self._core.funnel

    @property
    def reference(self) -> Reference:
        """The reference family (sampled anew each episode if random)."""
        return self._core.reference

    @property
    def action_delay(self) -> int:
        """Actuation latency, whole control periods (``## Realism``)."""
        return self._core.action_delay

    @property
    def encoder_resolution(self) -> float:
        """Encoder resolution, rad per count (0: q and q̇ measured directly; ``## Realism``)."""
        return self._core.encoder_resolution

    @property
    def obs_noise(self) -> tuple[float, float]:
        """The measurement noise stds on q (rad) and q̇ (rad/s) (``## Realism``): a sensor's data
        sheet, what a controller may know (``NominalPlant.obs_noise``)."""
        return (float(self._core.noise_std[0]), float(self._core.noise_std[1]))

    @property
    def episode_steps(self) -> int:
        """Steps per episode (``round(episode_seconds / dt)``)."""
        return self._core.n_steps


class TrackingEnv(TaskAttributes, gym.Env):
    """## Description

    One of the two plants of Han & Lee (IEEE TIE 2014) must track a reference while its
    tracking error ``e = q − yd`` stays inside a prescribed, shrinking funnel. Both plants have
    LuGre friction (hidden bristle states) and an actuator deadzone.

    * ``BLFPendulum-v0``: the spring-coupled double inverted pendulum of the paper's simulation
      (docs/model.md#pendulum, eqs 61–63).
    * ``BLFScorbot-v0``: a planar 2-link arm standing in for the paper's Scorbot experiment
      (docs/model.md#scorbot [A5]: the paper's model is not published; ER-4u-like data, ``q = 0`` horizontal).

    The paper's controllers (package ``controllers``) and RL agents (package ``agents``) act on
    the same env. The funnel state is in every ``info`` so violations are visible to everyone.

    ## Action Space

    ``Box(-u_max, u_max, (2,), float64)``: commanded joint torques in N·m, before the deadzone.
    ``u_max = params.torque_limit`` (pendulum 500 N·m [A15], Scorbot 40 N·m). Values outside
    are saturated (the applied value is ``info["commanded_torque"]``); NaN or inf raise
    ``ValueError`` and leave the state untouched.

    ## Observation Space

    ``Box(-inf, inf, (23,), float64)``; ``env.unwrapped.obs_names`` names the fields and
    :func:`obs_index` finds one. Per joint ``i ∈ {0, 1}``, 11 fields at index ``11 i + k``:

    | k | name        | unit  | meaning                                       |
    |---|-------------|-------|-----------------------------------------------|
    | 0 | q_i         | rad   | measured joint angle (``+ obs_noise``)        |
    | 1 | qdot_i      | rad/s | measured joint velocity (``+ obs_noise``)     |
    | 2 | yd_i        | rad   | reference                                     |
    | 3 | yd_dot_i    | rad/s | reference velocity                            |
    | 4 | yd_ddot_i   | rad/s²| reference acceleration                        |
    | 5 | e_i         | rad   | measured tracking error ``q_i − yd_i``        |
    | 6 | e_dot_i     | rad/s | measured error rate                           |
    | 7 | upper_i     | rad   | funnel upper bound                            |
    | 8 | lower_i     | rad   | funnel lower bound                            |
    | 9 | upper_dot_i | rad/s | its time derivative                           |
    |10 | lower_dot_i | rad/s | its time derivative                           |

    and index 22 is ``t`` (s). The LuGre bristle states are not observed. The pendulum's
    angles are from upright (counter-clockwise positive); the arm's are from the horizontal
    (shoulder) and relative to the upper arm (elbow).

    ## Rewards

    ``reward_type="funnel"`` (the default): ``r = Σ_i [1 − ξ_i² if inside else −1] − 0.01 ·
    mean((u/u_max)²)``, with ``ξ_i`` the normalised error (``info["xi"]``). Inside the funnel a
    joint earns (0, 1]; on or outside it costs −1 whatever the torque, so violating never pays.

    ``reward_type="shaped"`` tells an agent how close to the edge it is inside and how far out it
    is outside: per joint ``max(1 + ln(1 − ξ²)/3, 0)`` inside (the barrier Lyapunov function's
    ``ln(1 − ξ²)``: 1 at the centre, 0 from ξ ≈ 0.974) and ``−1 − min(ξ − 1, 4)/4`` outside (−1
    on the bound, −2 from ξ = 5), same effort term (``nsmooth_envs.task.joint_reward``).

    A terminating step is charged the worst per-step reward of its type (−2.01 funnel, −4.01
    shaped) for every step left in the episode, so ending it early (falling, or violating with
    ``terminate_on_violation``) never pays either. ``charge_discount=γ`` discounts that charge
    per step from the next one, ``r_worst Σ_{i=1..n} γ^i`` for ``n`` steps left (1, the default:
    every step in full; 0: no charge): for an agent that discounts its returns, the charge at
    what staying at the floor to the end is worth to it (an undiscounted charge sets a critic's
    targets far outside its returns' range, docs/rl.md#diagnosis).

    ## Starting State

    The paper's scenario: pendulum ``θ(0) = (π/3.6, π/4)``, arm ``q(0) = (−0.08, 0.15)`` rad, at
    rest, bristles relaxed. ``reset(options=...)`` may set ``q0``, ``qdot0``, ``params`` (the
    true plant for that episode), ``param_spread`` and ``reference``. The funnel's branch is
    chosen from ``sign(e(0))`` [A6]; an initial error on or outside the funnel raises
    ``ValueError``.

    ## Episode End

    * Termination: a physical failure only — a non-finite state (the previous, finite state is
      kept and observed) or a joint past ``params.joint_limit`` (pendulum: past horizontal,
      π/2), ``info["termination_reason"]`` says which. With ``terminate_on_violation=True`` a
      funnel violation terminates too. Violations do not terminate by default, since a penalty
      that ends the episode can be gamed.
    * Truncation: at ``episode_seconds`` (the env counts its own steps, so changing ``dt`` keeps
      the episode length in seconds; the id registers no ``max_episode_steps``).

    ## Arguments

    ``gymnasium.make("BLFPendulum-v0", **kwargs)`` with:

    * ``dt=1e-3``: control period, s, in ``[1e-6, 0.1]`` (:data:`~nsmooth_envs.checks.DT_RANGE`).
      1 kHz is the paper's servo rate; BLF-CESN-WO as discretised in :mod:`nsmooth.controllers.dsc`
      (docs/paper.md#a11) holds the pendulum funnel over 10 s at every period from 0.1 to 2 ms and
      leaves it at 3 ms, so the default has a 2× margin
      (``benchmarks/controller_claims.py --only rate``).
    * ``substeps=2``: RK4 steps per control period, an int in ``[1, 10_000]`` (2 match
      ``solve_ivp`` to < 1e-6 rad over 2 s at 1 ms; 1 does not).
    * ``episode_seconds=10.0``: in ``(0, 1e5]`` s, and at most ``10**8`` steps
      (``round(episode_seconds / dt)``; :data:`~nsmooth_envs.checks.MAX_EPISODE_STEPS`).
    * ``reference="paper"``: ``"paper"`` (the paper's sines), ``"multisine"``,
      ``"smooth_random"`` (random each episode, from ``np_random``) or a
      :class:`~nsmooth_envs.references.Reference`.
    * ``funnel=None``: a :class:`~nsmooth_envs.funnel.FunnelParams` (default: the paper's).
    * ``params=None``: the nominal plant (:class:`~nsmooth_envs.plants.PendulumParams` /
      :class:`~nsmooth_envs.plants.ScorbotParams`), public as ``env.unwrapped.nominal_params``.
    * ``param_spread=0.0``: in ``[0, 1)``; each reset draws the true plant with every physical
      parameter scaled by ``1 + U(−spread, spread)`` (masses, inertias, spring, friction,
      deadzone widths).
    * ``obs_noise=0.0``: Gaussian measurement noise std on q (rad) and q̇ (rad/s), each in
      ``[0, 100]``; a number or ``(std_q, std_qdot)``.
    * ``encoder_resolution=0.0`` (0 or in ``[1e-12, 2π]`` rad per count) and ``action_delay=0``
      (an int in ``[0, 1000]`` control periods): see ``## Realism``.
    * ``terminate_on_violation=False``: a bool.
    * ``reward_type="funnel"`` or ``"shaped"`` and ``charge_discount=1.0`` (in ``[0, 1]`` per
      step): see ``## Rewards``.
    * ``render_mode=None`` or ``"rgb_array"`` (a frame per step; for a video at a normal rate,
      ``RecordVideo(VideoFrames(env, fps=50), folder)``: a frame every 1/50 s of episode time,
      :class:`nsmooth_envs.wrappers.VideoFrames`).

    Every default not given here is the plant's (``nsmooth_envs.plants.get_plant(name)``: ``dt``,
    ``substeps``, the funnel, the paper reference). Unknown keywords raise Python's own
    ``TypeError`` ("unexpected keyword argument"), as TorchRL's ``GymEnv`` expects. Types are
    strict (a flag is a bool, not ``"no"``; an int is an int, not ``True`` nor ``2.0``; a number
    is not a string): a wrong type raises ``TypeError``, a value out of its range (the constants
    of :mod:`nsmooth_envs.core`, each with its reason) ``ValueError``, both naming the kwarg, at
    construction (nothing is checked per step).

    ## Realism

    The paper assumes an ideal sampled loop; both knobs are off by default (docs/model.md#realism).

    * ``action_delay=d`` (whole control periods) [A16]: the torque acting over
      ``[t_k, t_k+1)`` is the command issued at ``t_(k−d)``; before the first ``d`` commands
      the actuator applies zero torque. The queue of pending commands is part of the env's
      state (deep-copied and pickled with it; emptied at reset). ``info["commanded_torque"]`` is
      the command issued this step, ``info["applied_torque"]`` what acts (after the deadzone).
    * ``encoder_resolution=δ`` (rad per count) [A17]: the observed angle is ``δ·round(q/δ)``
      (plus ``obs_noise``), and since a drive with an encoder has no velocity sensor, the
      observed velocity is the difference of the last two readings over ``dt`` (0 at reset).
      A 14-bit encoder is ``δ = 2π/2¹⁴`` (quantisation std ``δ/√12 ≈ 1.1e-4`` rad). ``e`` and
      ``e_dot`` are formed from these readings; ``info`` keeps the true values.

    ## Info

    At reset and every step (arrays of shape ``(2,)`` per joint unless noted; true values, not
    the noisy measurements):

    * ``tracking_error``: ``e = q − yd``, rad
    * ``funnel_upper``, ``funnel_lower``: the bounds, rad; inside means ``lower < e < upper``
    * ``xi``: ``e / eta`` (eta = upper if e ≥ 0 else lower): in [0, 1) inside, ≥ 1 violation
    * ``violation``: bool, e on or outside a bound (``xi ≥ 1``)
    * ``cost``: ``np.float64``, the number of joints in violation (safety-gymnasium's convention)
    * ``commanded_torque``: the command issued this step, after saturation, N·m
    * ``applied_torque``: the torque acting (the delayed command under ``action_delay``) after
      the deadzone, N·m
    * ``friction_torque``: LuGre friction, N·m
    * ``termination_reason`` (only when terminated): ``"nonfinite_state"``, ``"joint_limit"``
      or ``"funnel_violation"``

    Sign convention (``nsmooth_envs.funnel``): positive margin ``min(upper − e, e − lower)`` =
    inside.

    ## Reference

    Han & Lee, *Output-tracking-error-constrained robust positioning control for a nonsmooth
    nonlinear dynamic system*, IEEE TIE 61(12), 2014: plants eqs 61–63 (docs/model.md#pendulum, #scorbot),
    funnel eqs
    2–9 (docs/model.md#funnel), scenario of §IV.

    ## Version History

    * v0: initial release. Later additions that change nothing when left at their defaults:
      ``encoder_resolution``, ``action_delay``, the vector env's ``autoreset_mode``; the effort
      term of the reward is the command issued (the same torque as before without a delay);
      ``reward_type="shaped"``. Stricter input, the same episodes for every input still taken:
      kwargs of the wrong type or out of their documented range raise at construction, ``step``
      before ``reset`` raises ``gymnasium.error.ResetNeeded``, ``reset(options=...)`` must be a
      dict of known keys, and ``LuGreParams`` needs ``Ts > 0``.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 1000}
    _spec: EnvSpec | None = None

    def __init__(
        self,
        plant: str = "pendulum",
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
        charge_discount: float = 1.0,
        render_mode: str | None = None,
    ) -> None:
        if render_mode not in (None, *self.metadata["render_modes"]):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self.render_mode = render_mode
        self._core = make_core(
            plant,
            1,
            dt=dt,
            substeps=substeps,
            episode_seconds=episode_seconds,
            reference=reference,
            funnel=funnel,
            params=params,
            param_spread=param_spread,
            obs_noise=obs_noise,
            encoder_resolution=encoder_resolution,
            action_delay=action_delay,
            terminate_on_violation=terminate_on_violation,
            reward_type=reward_type,
            charge_discount=charge_discount,
        )
        self._core.action_shape = (2,)
        self.plant_name = self._core.plant.name
        u_max = self._core.u_max
        self.action_space = gym.spaces.Box(-u_max, u_max, (2,), np.float64)
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, (len(OBS_NAMES),), np.float64)
        self.obs_names = OBS_NAMES
        self.metadata = {**self.metadata, "render_fps": render_fps(self._core.dt)}
        self._last_info_row: np.ndarray | None = None

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """Start an episode (Gymnasium's ``reset``): the same ``seed`` gives bitwise the same
        episode.

        :param seed: seeds ``np_random`` (the true plant under ``param_spread``, a random
            reference, the measurement noise)
        :param options: ``q0``, ``qdot0`` (rad, rad/s, ``(2,)``), ``params`` (the true plant of
            this episode), ``param_spread``, ``reference`` (``## Starting State``)
        :return: ``(obs, info)``; ``info`` holds every key of ``## Info`` but
            ``termination_reason``
        :raises TypeError: ``options`` not a dict (or None), or an option of the wrong type
        :raises ValueError: an unknown option (the vector env's ``reset_mask`` too), an initial
            error on or outside the funnel, unphysical parameters; on any error the env is left
            as it was, its generator (and ``np_random_seed``) included
        """
        core = self._core
        options = reset_options(options)  # before seeding: a refused reset changes nothing
        saved = (self._np_random, self._np_random_seed, core.rngs[0])
        try:
            super().reset(seed=seed)
            core.rngs[0] = self.np_random
            obs, info = core.new_buffers()
            core.reset(np.zeros(1, dtype=np.int64), options, obs, info)
        except BaseException:
            self._np_random, self._np_random_seed, core.rngs[0] = saved
            raise
        self._last_info_row = info[:, 0]
        return obs[0], info_from_block(info[:, 0])

    def step(self, action: Any):
        """One control period under the commanded torques ``action`` (Gymnasium's ``step``).

        :param action: commanded torques ``(2,)``, N·m, before the deadzone (saturated at
            ``±u_max``)
        :return: ``(obs, reward, terminated, truncated, info)`` (``## Rewards``,
            ``## Episode End``, ``## Info``)
        :raises ValueError: an action of another shape, NaN or inf (the state is untouched)
        :raises TypeError: a complex or non-numeric action
        :raises gymnasium.error.ResetNeeded: before the first :meth:`reset`
        """
        return self.step_held(action, 1)

    def step_held(self, action: Any, repeat: int):
        """Hold ``action`` for ``repeat`` control periods in one kernel call, stopping early
        where the episode ends: action repeat for RL without ``repeat`` trips through Python.

        Returns what ``repeat`` calls of :meth:`step` would, folded the way
        ``nsmooth.agents.rl.wrappers.ActionRepeat`` folds them (bitwise): the last observation, the mean
        reward over the periods taken (where the episode terminated, also over those after its
        end that the terminal charge stands for, at most ``repeat``:
        :func:`~nsmooth_envs.outcome.folded_periods`), and the last ``info`` with ``cost`` summed
        over them.

        :param action: commanded torques ``(2,)``, N·m
        :param repeat: control periods to hold it (≥ 1)
        :return: ``(obs, reward, terminated, truncated, info)``
        :raises gymnasium.error.ResetNeeded: before the first :meth:`reset` (the state is no
            episode's yet), as Gymnasium's ``OrderEnforcing`` raises it
        """
        if self._last_info_row is None:
            raise ResetNeeded("Cannot call step() before reset(): the env has no episode yet")
        core = self._core
        obs, block = core.new_buffers()
        held = core.step(action, None, obs, block, repeat)
        reward, terminated, truncated, status = step_outcome(core, block, held, k=0, repeat=repeat)
        self._last_info_row = column = block[:, 0]
        info = info_from_block(column)
        if terminated:
            info["termination_reason"] = TERMINATION_REASONS[status]
        return obs[0], reward, terminated, truncated, info

    def render(self) -> np.ndarray | None:
        """The plant's pose and, per joint, the funnel with the tracking error in it, as an RGB
        array ``(300, 480, 3)`` (``render_mode="rgb_array"``; ``None`` with a warning
        otherwise; :func:`nsmooth_envs.render.draw_frame`)."""
        if self.render_mode is None:
            gym.logger.warn("render() called with render_mode=None; pass render_mode='rgb_array'")
            return None
        from .render import frame_of

        return frame_of(self._core, 0, self._last_info_row)

    @property
    def spec(self) -> EnvSpec | None:
        """The registration's spec, with ``max_episode_steps`` the env's own episode length in
        steps (it truncates itself at ``episode_seconds``; wrappers such as
        ``TimeAwareObservation`` read it here)."""
        if self._spec is None:
            return None
        return dataclasses.replace(self._spec, max_episode_steps=self.episode_steps)

    @spec.setter
    def spec(self, value: EnvSpec | None) -> None:
        self._spec = value
