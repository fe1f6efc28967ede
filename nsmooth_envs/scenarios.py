"""The benchmark's scenario suite, as data: what each scenario asks of a controller, on which
plants, over which episodes and seeds.

A :class:`Scenario` is the env kwargs (``gymnasium.make_vec(id, episodes, **env_kwargs)``), the
reset options, the episodes' seeds and, optionally, a random initial tracking error drawn per
episode inside the funnel. :data:`SUITES` holds two suites, ``full`` (the benchmark) and
``quick`` (the same scenarios, few and short episodes: a smoke run of the whole pipeline in
well under a minute); :func:`get_suite` looks one up.

Seeds (docs/model.md#seeds): seeds below :data:`TUNING_SEEDS_END` (1000) are reserved for tuning and
training; every benchmark scenario draws from its own block of :data:`SEED_BLOCK` seeds from
:data:`BENCHMARK_SEED_START` (10 000) up, so no benchmark episode was seen while tuning, and no
two scenarios share an episode. Episode ``k`` of a scenario uses seed ``seed_base + k`` (or
``seeds[k]``); the quick suite uses the first seeds of the full suite's blocks. A seed fixes the
true plant (``param_spread``), the random reference, the measurement noise and the initial error.

Every column is a distribution: each scenario but ``paper`` (the paper's one deterministic
episode, kept exact as its own column) has at least 20 episodes, and those that would otherwise
repeat one episode (``long``, ``encoder14``, ``latency*``, ``dt*``) add a stated mild randomness
(:data:`MILD_ERROR`, :data:`MILD_SPREAD`). Each scenario isolates one cause (docs/benchmark/index.md#scenarios
says what each shows); ``combo`` is the combination real loops meet. :data:`TUNING` is the
contenders' tuning scenario: its seeds are below :data:`TUNING_SEEDS_END`, so no contender is
tuned on a benchmark episode.
"""

from __future__ import annotations

import dataclasses
import inspect
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any

import numpy as np

from .core import TrackingCore, make_core
from .plants import PLANTS, get_plant

__all__ = [
    "TUNING",
    "UNTOLD",
    "NOISE_1E3",
    "MILD_ERROR",
    "MILD_SPREAD",
    "SIGNS",
    "Scenario",
    "SUITES",
    "get_suite",
    "initial_q0",
    "ENV_KWARGS",
    "RESET_OPTIONS",
    "TUNING_SEEDS_END",
    "BENCHMARK_SEED_START",
    "SEED_BLOCK",
    "NOISE_STD",
    "ENCODER_14BIT",
    "QUICK_EPISODES",
    "QUICK_SECONDS",
    "QUICK_TRANSIENT",
]

TUNING_SEEDS_END = 1000
"""Seeds ``0 … 999`` are for tuning and training; no benchmark scenario uses them."""
BENCHMARK_SEED_START = 10_000
"""The first benchmark seed; scenario ``i`` of the full suite uses the block starting at
``BENCHMARK_SEED_START + i * SEED_BLOCK``."""
SEED_BLOCK = 1000
"""Seeds per scenario block (a scenario has at most this many episodes)."""

ENV_KWARGS = tuple(
    p
    for p in inspect.signature(TrackingCore.__init__).parameters
    if p not in ("self", "plant", "num_envs", "max_episode_steps")
)
"""The env kwargs a scenario may set (those of :class:`~nsmooth_envs.env.TrackingEnv`)."""
RESET_OPTIONS = ("q0", "qdot0", "params", "param_spread", "reference")
"""The reset options a scenario may set (``q0`` only without ``initial_error``)."""
UNTOLD: Mapping[str, Any] = MappingProxyType({"action_delay": 0})
"""The env kwargs a scenario may keep from the controllers (:attr:`Scenario.untold`), each with
the value the controllers are told instead (the kwarg's default)."""

ENCODER_14BIT = 2 * math.pi / 2**14
"""rad per count of a 14-bit encoder, ≈ 3.8e-4 rad [A17]."""
NOISE_STD = (3e-4, 3e-3)
"""``noise3e-4``'s measurement noise std: 3e-4 rad on q (about 2.7 × a 14-bit encoder's
quantisation std δ/√12 ≈ 1.1e-4 rad) and 3e-3 rad/s on q̇: the q noise over a 0.1 s velocity
estimation window (σ_q / 0.1 s), what a drive's filtered velocity estimate (or a tachometer)
delivers. White noise of σ_q differenced over one 1 ms period would be 0.42 rad/s: that is an
encoder-differencing case, and ``encoder14`` is that scenario."""
NOISE_1E3 = (1e-3, 1e-2)
"""``noise1e-3``'s: 1e-3 rad on q (a coarse sensor, ~9 counts of a 14-bit encoder) and, by the
same 0.1 s window, 1e-2 rad/s on q̇."""
MILD_ERROR = 0.2
"""The mild randomness of the columns that isolate a sensor, latency or rate: e(0) uniform within
this share of the funnel (signs balanced) ..."""
MILD_SPREAD = 0.05
"""... and ±5 % plant parameters, so their 20 episodes are 20 different episodes of the same
cause, not one episode repeated."""
SIGNS = ((1.0, 1.0), (1.0, -1.0), (-1.0, 1.0), (-1.0, -1.0))
"""The signs of ``e(0)`` of episodes ``k = 0, 1, 2, 3`` (then again): a random initial error is
sign-balanced, every quarter of the episodes in each quadrant."""


def _frozen(mapping: Mapping[str, Any] | None) -> Mapping[str, Any]:
    return MappingProxyType(dict(mapping or {}))


@dataclass(frozen=True)
class Scenario:
    """One benchmark scenario.

    :param name: short name, a column of the leaderboard
    :param description: one line on what it tests
    :param episodes: episodes per contender (batched in one vector env)
    :param seed_base: episode ``k`` uses seed ``seed_base + k`` (give this or ``seeds``)
    :param seeds: explicit episode seeds, one per episode
    :param env_kwargs: env kwargs (:data:`ENV_KWARGS`); unknown names raise here
    :param reset_options: reset options (:data:`RESET_OPTIONS`) for every episode
    :param initial_error: ``f`` in ``(0, 1)``: each episode's ``e_i(0)`` is drawn uniformly in
        ``±f·ψ0_i`` (inside the funnel, whose bound at ``t = 0`` is ``ψ0`` on the side of e(0));
        0: the plant's paper ``q0``
    :param plants: the plants it applies to
    :param transient: the steady state starts after this, s
    :param untold: env kwargs the controllers are not told (:data:`UNTOLD`): they are built
        seeing the kwarg's default (``action_delay``: 0, a latency in the loop that no data sheet
        gave), while the plant has the scenario's value
    :param shows: one line on what the column shows (the leaderboard's scenario table)
    """

    name: str
    description: str
    episodes: int
    seed_base: int | None = None
    seeds: tuple[int, ...] | None = None
    env_kwargs: Mapping[str, Any] = field(default_factory=dict)
    reset_options: Mapping[str, Any] = field(default_factory=dict)
    initial_error: float = 0.0
    plants: tuple[str, ...] = tuple(PLANTS)
    transient: float = 2.0
    untold: tuple[str, ...] = ()
    shows: str = ""

    def __post_init__(self) -> None:
        object.__setattr__(self, "env_kwargs", _frozen(self.env_kwargs))
        object.__setattr__(self, "reset_options", _frozen(self.reset_options))
        object.__setattr__(self, "plants", tuple(self.plants))
        object.__setattr__(self, "untold", tuple(self.untold))
        if self.seeds is not None:
            object.__setattr__(self, "seeds", tuple(int(s) for s in self.seeds))
        problem = self._problem()
        if problem:
            raise ValueError(f"scenario {self.name!r}: {problem}")

    def _problem(self) -> str | None:
        """What is wrong with the scenario's fields (None: nothing)."""
        if not self.name or not isinstance(self.name, str) or "," in self.name:
            return "name must be a non-empty string without commas"
        if int(self.episodes) != self.episodes or not 1 <= self.episodes <= SEED_BLOCK:
            return f"episodes must be a whole number in [1, {SEED_BLOCK}], got {self.episodes!r}"
        unknown = set(self.env_kwargs) - set(ENV_KWARGS)
        if unknown:
            return f"unknown env kwarg(s) {sorted(unknown)}; valid: {', '.join(ENV_KWARGS)}"
        unknown = set(self.reset_options) - set(RESET_OPTIONS)
        if unknown:
            return f"unknown reset option(s) {sorted(unknown)}; valid: {', '.join(RESET_OPTIONS)}"
        if not 0.0 <= self.initial_error < 1.0:
            return f"initial_error must be in [0, 1) (a fraction of the funnel), got {self.initial_error!r}"
        if self.initial_error > 0 and "q0" in self.reset_options:
            return "give either initial_error or reset_options['q0'], not both"
        if (self.seeds is None) == (self.seed_base is None):
            return "give exactly one of seed_base and seeds"
        seeds = self.episode_seeds
        if len(seeds) != self.episodes or len(set(seeds)) != len(seeds) or min(seeds) < 0:
            return f"needs {self.episodes} distinct seeds >= 0, got {seeds}"
        bad = [p for p in self.plants if p not in PLANTS]
        if bad or not self.plants:
            return f"unknown plant(s) {bad or '(none given)'}; available: {', '.join(PLANTS)}"
        if not (math.isfinite(self.transient) and self.transient >= 0):
            return f"transient must be >= 0 s, got {self.transient!r}"
        bad = [k for k in self.untold if k not in UNTOLD or k not in self.env_kwargs]
        if bad:
            return f"untold names {bad}: each must be one of {tuple(UNTOLD)} and set in env_kwargs"
        return None

    @property
    def episode_seeds(self) -> tuple[int, ...]:
        """The seed of each episode."""
        if self.seeds is not None:
            return self.seeds
        return tuple(int(self.seed_base) + k for k in range(int(self.episodes)))

    def options(self, plant: str) -> dict[str, Any]:
        """The reset options of the vector env of all episodes on ``plant`` (with the drawn
        per-episode ``q0 (episodes, 2)`` if ``initial_error``)."""
        options = dict(self.reset_options)
        if self.initial_error > 0:
            options["q0"] = initial_q0(self, plant)
        return options

    def check(self, plant: str) -> None:
        """Build one env of ``plant`` with the scenario's kwargs and reset it with its options:
        a bad value (a negative ``dt``, an initial error outside a narrowed funnel) raises here,
        before any benchmark work."""
        if plant not in self.plants:
            raise ValueError(
                f"scenario {self.name!r} does not apply to {plant}; it applies to {', '.join(self.plants)}"
            )
        core = make_core(plant, self.episodes, **self.env_kwargs)
        obs, info = core.new_buffers()
        core.seed(list(self.episode_seeds))
        try:
            core.reset(np.arange(core.n), self.options(plant), obs, info)
        except (ValueError, TypeError) as exc:
            raise ValueError(f"scenario {self.name!r} on {plant}: {exc}") from None

    def to_dict(self) -> dict[str, Any]:
        """The scenario as plain data (for the leaderboard's JSON); values that are not plain
        numbers or strings (a ``FunnelParams``, a ``Reference``) appear as their ``repr``."""

        def plain(value: Any) -> Any:
            if isinstance(value, (str, int, float, bool)) or value is None:
                return value
            if isinstance(value, (tuple, list)):
                return [plain(v) for v in value]
            return repr(value)

        return {
            "name": self.name,
            "description": self.description,
            "episodes": self.episodes,
            "seeds": list(self.episode_seeds),
            "seed_base": self.seed_base,
            "env_kwargs": {k: plain(v) for k, v in self.env_kwargs.items()},
            "reset_options": {k: plain(v) for k, v in self.reset_options.items()},
            "initial_error": self.initial_error,
            "plants": list(self.plants),
            "transient": self.transient,
            "untold": list(self.untold),
            "shows": self.shows,
        }

    def __reduce__(self) -> tuple[Any, tuple]:  # the mapping proxies do not pickle
        values = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        values["env_kwargs"], values["reset_options"] = dict(self.env_kwargs), dict(self.reset_options)
        return (_rebuild, (values,))


def _rebuild(values: dict[str, Any]) -> Scenario:
    return Scenario(**values)


def initial_q0(scenario: Scenario, plant: str) -> np.ndarray:
    """``q0 (episodes, 2)`` with ``e_i(0) = q0_i − yd_i(0)`` uniform in ``±f·ψ0_i`` (``f`` =
    ``scenario.initial_error``), sign-balanced: the magnitudes ``|e_i(0)|/ψ0_i`` uniform in
    ``[0, f)``, drawn for episode ``k`` from its own generator ``default_rng([0xE0, seed_k])`` (a
    stream apart from the env's, which ``seed_k`` itself seeds: the same draw whatever else the
    episode randomises), the signs :data:`SIGNS` ``[k % 4]``.

    ``yd(0)``: the fixed reference's value at 0; a random family starts at ``yd(0) = 0``
    (:mod:`nsmooth_envs.references`). The funnel is the scenario's (``env_kwargs["funnel"]``) or
    the plant's; its bound at ``t = 0`` on the side of ``e(0)`` is ``ψ0`` on either branch [A6].
    """
    spec = get_plant(plant)
    family = spec.make_reference(
        scenario.reset_options.get("reference", scenario.env_kwargs.get("reference", "paper"))
    )
    yd0 = np.zeros(2) if family.random else np.asarray(family.evaluate([0.0])[0][0], dtype=np.float64)
    psi0 = np.asarray(scenario.env_kwargs.get("funnel", spec.funnel).psi0, dtype=np.float64)
    frac = scenario.initial_error
    e0 = np.array(
        [
            np.abs(np.random.default_rng([0xE0, s]).uniform(-frac, frac, 2)) * SIGNS[k % len(SIGNS)]
            for k, s in enumerate(scenario.episode_seeds)
        ]
    )
    return yd0 + e0 * psi0


def _block(i: int) -> int:
    """The first seed of the full suite's ``i``-th scenario block."""
    return BENCHMARK_SEED_START + i * SEED_BLOCK


def _mild(**env_kwargs: Any) -> dict[str, Any]:
    """A column's env kwargs with the mild plant spread (:data:`MILD_SPREAD`)."""
    return {"param_spread": MILD_SPREAD, **env_kwargs}


_MILD_WHAT = f"; e(0) within {MILD_ERROR:.0%} of the funnel, ±{MILD_SPREAD:.0%} plants"


def _mild_column(
    name: str, what: str, block: int, shows: str, untold: tuple[str, ...] = (), **env_kwargs: Any
) -> Scenario:
    """A column of 20 episodes built on the paper's scenario with the mild randomness (an initial
    error within :data:`MILD_ERROR` of the funnel, ±:data:`MILD_SPREAD` plants) and one change,
    ``env_kwargs``, from seed block ``block``."""
    return Scenario(
        name,
        what + _MILD_WHAT,
        20,
        seed_base=_block(block),
        env_kwargs=_mild(**env_kwargs),
        initial_error=MILD_ERROR,
        untold=untold,
        shows=shows,
    )


_COMBO = {
    "action_delay": 1,
    "encoder_resolution": ENCODER_14BIT,
    "param_spread": 0.3,
    "reference": "smooth_random",
}

_FULL = (
    Scenario(
        "paper",
        "the paper's scenario: nominal plant, paper reference and q0 (one deterministic episode)",
        1,
        seed_base=_block(0),
        shows="the paper's claim, exactly; one episode, so a pass reads [0.00, 0.79]",
    ),
    Scenario(
        "initial-error",
        "nominal plant, e(0) uniform within 80 % of the funnel, signs balanced",
        100,
        seed_base=_block(10),
        initial_error=0.8,
        shows="the transient from a large initial error alone (the plant is known)",
    ),
    Scenario(
        "spread20",
        "±20 % plant parameters, paper q0",
        100,
        seed_base=_block(11),
        env_kwargs={"param_spread": 0.2},
        shows="the unknown plant alone (the paper's initial state)",
    ),
    Scenario(
        "robust",
        "±20 % plant parameters and e(0) uniform within 80 % of the funnel, signs balanced",
        200,
        seed_base=_block(1),
        env_kwargs={"param_spread": 0.2},
        initial_error=0.8,
        shows="both together: read with initial-error and spread20 for the cause",
    ),
    Scenario(
        "spread30",
        "±30 % plant parameters, paper q0",
        50,
        seed_base=_block(2),
        env_kwargs={"param_spread": 0.3},
        shows="a wider unknown plant",
    ),
    Scenario(
        "multisine",
        "random sum of 3 sines per joint (nominal plant)",
        20,
        seed_base=_block(3),
        env_kwargs={"reference": "multisine"},
        shows="references other than the paper's",
    ),
    Scenario(
        "smooth_random",
        "random smooth waypoints every 1 s (nominal plant)",
        20,
        seed_base=_block(4),
        env_kwargs={"reference": "smooth_random"},
        shows="references other than the paper's",
    ),
    _mild_column(
        "long", "the paper scenario for 30 s", 5, "adaptation drift over a long run", episode_seconds=30.0
    ),
    _mild_column(
        "encoder14",
        "14-bit encoders: quantised q, differenced q̇ [A17]",
        6,
        "a real position sensor (quantisation, differenced velocity)",
        encoder_resolution=ENCODER_14BIT,
    ),
    Scenario(
        "noise3e-4",
        "white measurement noise, 3e-4 rad on q and 3e-3 rad/s on q̇",
        20,
        seed_base=_block(7),
        env_kwargs={"obs_noise": NOISE_STD},
        shows="sensor noise at a 14-bit encoder's level",
    ),
    Scenario(
        "noise1e-3",
        "white measurement noise, 1e-3 rad on q and 1e-2 rad/s on q̇",
        20,
        seed_base=_block(12),
        env_kwargs={"obs_noise": NOISE_1E3},
        shows="a coarse sensor's noise",
    ),
    _mild_column(
        "latency1",
        "one control period of actuation latency, told to the controllers [A16]",
        8,
        "a known delay (a drive's data sheet gives it)",
        action_delay=1,
    ),
    _mild_column(
        "latency1-unknown",
        "one control period of actuation latency, not told to the controllers",
        13,
        "a delay nobody measured",
        action_delay=1,
        untold=("action_delay",),
    ),
    _mild_column(
        "latency2",
        "two control periods of actuation latency, told",
        14,
        "a longer known delay",
        action_delay=2,
    ),
    _mild_column("dt2ms", "control period 2 ms instead of 1 ms", 9, "a slower loop", dt=2e-3),
    _mild_column(
        "dt5ms", "control period 5 ms", 15, "a slow loop (a fieldbus, a shared real-time task)", dt=5e-3
    ),
    Scenario(
        "combo",
        "one known period of latency + 14-bit encoders + ±30 % plants + smooth random references",
        100,
        seed_base=_block(16),
        env_kwargs=_COMBO,
        shows="the conditions a real loop meets, together",
    ),
)

TUNING = Scenario(
    "tuning",
    "the contenders' tuning scenario: nominal plant, paper reference, e(0) uniform within 80 % of the "
    "funnel (signs balanced), seeds 0–15",
    16,
    seed_base=0,
    initial_error=0.8,
    shows="tuning data: no benchmark column shares a seed with it",
)
"""Where every tuned contender is tuned (``benchmarks/tune_classical.py``; docs/benchmark/index.md#tuning):
seeds below :data:`TUNING_SEEDS_END`, so the benchmark never scores a contender on its tuning
episodes."""


QUICK_EPISODES = 2
"""Episodes per scenario in the quick suite (at most; a one-episode scenario keeps one)."""
QUICK_SECONDS = 2.0
"""Episode length of the quick suite, s."""
QUICK_TRANSIENT = 1.0
"""The quick suite's steady state starts after this, s (its episodes' last second): quick's
numbers check the pipeline, they are not the benchmark's."""


def _quick(s: Scenario) -> Scenario:
    """The quick version of a full scenario: its first seeds, short episodes."""
    episodes = min(s.episodes, QUICK_EPISODES)
    return dataclasses.replace(
        s,
        episodes=episodes,
        transient=QUICK_TRANSIENT,
        description=f"{s.description} (quick: {episodes} × {QUICK_SECONDS:g} s, "
        f"steady after {QUICK_TRANSIENT:g} s)",
        env_kwargs={**s.env_kwargs, "episode_seconds": QUICK_SECONDS},
    )


SUITES: Mapping[str, tuple[Scenario, ...]] = MappingProxyType(
    {"full": _FULL, "quick": tuple(_quick(s) for s in _FULL if s.name != "long")}
)
"""The suites by name. ``quick`` has every scenario of ``full`` but ``long`` (which at quick's
length would repeat ``paper``)."""


def get_suite(name: str) -> tuple[Scenario, ...]:
    """The scenarios of suite ``name``; a clear error lists the suites."""
    try:
        return SUITES[name]
    except KeyError:
        raise ValueError(f"unknown suite {name!r}; available: {', '.join(SUITES)}") from None
