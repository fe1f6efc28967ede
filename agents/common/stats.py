"""The statistics every report of the project uses, defined once: the Wilson interval of a
violating share (the benchmark's cells, the comparison's Monte-Carlo figure), the interquartile
mean over seeds (rliable's IQM) and its percentile-bootstrap interval (the RL report)."""

from __future__ import annotations

import contextlib
import math
import warnings
from collections.abc import Iterator, Sequence

import numpy as np

__all__ = ["Z95", "wilson_interval", "iqm", "iqm_interval", "BOOTSTRAP_REPS", "seeded_global_generator"]


Z95 = 1.959963984540054
"""The standard normal's 97.5 % quantile: a two-sided 95 % interval."""


def wilson_interval(k: int, n: int, z: float = Z95) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion ``k / n``:
    ``(p + z²/2n ± z √(p(1−p)/n + z²/4n²)) / (1 + z²/n)`` with ``p = k / n`` (E. B. Wilson,
    JASA 1927). Unlike the normal ("Wald") interval it stays inside [0, 1] and is not empty at
    ``k = 0`` or ``k = n``; ``(nan, nan)`` for ``n = 0``."""
    if not 0 <= k <= n:
        raise ValueError(f"need 0 <= k <= n, got k={k}, n={n}")
    if n == 0:
        return math.nan, math.nan
    p, z2 = k / n, z * z
    denominator = 1.0 + z2 / n
    center = (p + z2 / (2 * n)) / denominator
    half = z * math.sqrt(p * (1 - p) / n + z2 / (4 * n * n)) / denominator
    return max(0.0, center - half), min(1.0, center + half)


def iqm(values: Sequence[float]) -> float:
    """The interquartile mean (rliable's IQM: the mean of the middle 50 %, ``trim_mean(x, 0.25)``)."""
    from scipy import stats

    x = np.asarray(values, dtype=np.float64)
    if np.any(np.isposinf(x)) and np.any(np.isneginf(x)):
        return math.nan
    with np.errstate(invalid="ignore"):
        return float(stats.trim_mean(x, 0.25))


BOOTSTRAP_REPS = 5000
"""Bootstrap resamples of a final metric's interval."""


@contextlib.contextmanager
def seeded_global_generator(seed: int) -> Iterator[None]:
    """numpy's global generator seeded with ``seed`` inside, the caller's state given back after.

    rliable 1.2 draws its bootstrap resamples from the global generator (its
    ``StratifiedBootstrap.update_indices`` calls ``np.random.choice``; ``random_state`` seeds only
    arch's parts), so its intervals and profile bands are reproducible only this way."""
    outer = np.random.get_state()  # noqa: NPY002 (rliable's global generator)
    np.random.seed(seed)  # noqa: NPY002 (rliable's global generator)
    try:
        yield
    finally:
        np.random.set_state(outer)  # noqa: NPY002 (rliable's global generator)


def iqm_interval(values: np.ndarray, seed: int = 0, reps: int = BOOTSTRAP_REPS) -> dict[str, float]:
    """IQM of ``values`` (one per run) and its 95 % percentile-bootstrap interval (rliable,
    ``reps`` resamples)."""
    from rliable import library as rly
    from rliable import metrics

    scores = {"x": np.asarray(values, dtype=np.float64).reshape(-1, 1)}
    if not np.all(np.isfinite(scores["x"])):  # inf (fallen runs) would poison the bootstrap means
        finite = scores["x"][np.isfinite(scores["x"])]
        point = float(metrics.aggregate_iqm(np.where(np.isfinite(scores["x"]), scores["x"], np.inf)))
        return {"iqm": point, "lo": float(np.min(finite)) if finite.size else math.inf, "hi": math.inf}
    with seeded_global_generator(seed), warnings.catch_warnings():
        warnings.simplefilter("ignore", FutureWarning)  # arch's notice that random_state will change
        point, interval = rly.get_interval_estimates(
            scores,
            lambda x: np.array([metrics.aggregate_iqm(x)]),
            reps=reps,
            random_state=np.random.RandomState(seed),
        )
    return {"iqm": float(point["x"][0]), "lo": float(interval["x"][0, 0]), "hi": float(interval["x"][1, 0])}
