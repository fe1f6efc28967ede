"""The contenders every application runs: the controllers by name (checked), the ones
``nsmooth compare`` leaves out by default and why, and how a name becomes a policy factory.

``nsmooth benchmark --contenders`` also takes a user's controller (:func:`parse_contenders`,
docs/your-controller.md): ``module:factory`` (``factory(env) -> policy``, imported
from the current folder or any installed module) and ``sb3:PATH`` (a stable-baselines3 model's
zip, or a folder holding one). A :class:`Contender` is the row's label and that spec: strings
only, so the spec, not the function, is what travels to a worker process, which builds the
policy there (:func:`build_policy`).
"""

from __future__ import annotations

import functools
import importlib
import os
import re
import sys
import zipfile
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from nsmooth import controllers

__all__ = [
    "PolicyFactory",
    "EXCLUDED",
    "default_controllers",
    "controller_factory",
    "POLICY_FACTORIES",
    "contender_names",
    "benchmark_names",
    "HOW_TUNED",
    "how_tuned",
    "ESTIMATED",
    "KF",
    "SB3_PREFIX",
    "Contender",
    "parse_contenders",
    "check_label",
    "import_factory",
    "sb3_model_file",
    "sb3_algorithm",
    "load_sb3",
    "build_policy",
    "contender_factories",
]


PolicyFactory = Callable[[Any], Any]
"""``factory(env) -> policy`` (a controller, an SB3 model ...)."""


EXCLUDED: dict[str, str] = {
    "NMPC": "an oracle that the env waits for (not real time): in nsmooth benchmark instead",
    "PD": "naive (PID without its integral)",
    "zero": "naive (no torque: the plant falls)",
}
"""Names :func:`nsmooth.controllers.available` lists that ``nsmooth compare`` leaves out by default
(``--variants`` still takes them), and why."""


def default_controllers() -> list[str]:
    """The controllers' rows of ``nsmooth compare``: every name :func:`nsmooth.controllers.available`
    lists (the paper's variants, then the baselines), but :data:`EXCLUDED`."""
    return [name for name in controllers.available() if name not in EXCLUDED]


ESTIMATED = ("LQR", "PID-DZ", "CT-FF", "BLF-CESN-WO")
"""The contenders the benchmark also runs behind the state estimator, as ``NAME+KF``
(``nsmooth.controllers.make(NAME, env, estimator="kalman")``): the fielded ones and the paper's
best, so that a gain under a sensor or a delay is read as the estimator's or the law's."""
KF = "+KF"
"""The suffix of a contender behind the state estimator."""


def _base(name: str) -> str:
    """The contender a ``NAME+KF`` runs behind the estimator (``name`` itself otherwise)."""
    return name[: -len(KF)] if name.endswith(KF) else name


def controller_factory(name: str) -> PolicyFactory:
    """``nsmooth.controllers.make(name, env)`` (``NAME+KF``: behind the state estimator); the paper
    variants in safe mode, so that one diverging env of a Monte-Carlo batch is marked failed (zero
    torque, flagged) and the others go on."""
    base = _base(name)
    extra = {"estimator": "kalman"} if base != name else {}
    if base in controllers.VARIANTS or base in controllers.TUNED:
        return lambda env: controllers.make(base, env, safe_mode=True, **extra)
    return lambda env: controllers.make(base, env, **extra)


_TUNED = (
    "tuned by `benchmarks/tune_classical.py` on the TUNING scenario (nominal plant, e(0) within 80 % of the "
    "funnel, seeds 0–15; no benchmark episode), optuna TPE, 40 trials, objective: violating episodes, "
    "chattering as all violating, then RMS and torque effort"
)
HOW_TUNED: dict[str, str] = {
    **dict.fromkeys(
        (
            "QLF-CMAC-WO",
            "QLF-CESN-WO",
            "QLF-CESN-WF",
            "QLF-CESN-WDF",
            "BLF-CESN-WO",
            "BLF-CESN-WF",
            "BLF-CESN-WDF",
        ),
        "the paper's gains and the readings of what it leaves out (docs/paper.md#a10): no search",
    ),
    **dict.fromkeys(("PID-DZ", "CT-FF", "LQR", "BLF-CESN-WO-TUNED"), _TUNED),
    "FUNNEL-CT-KF": (
        "tuned by `benchmarks/tune_ours.py` on tuning seeds only (< 1000: the combination on seeds 0–47, the "
        "nominal plant with e(0) within 95 % of the funnel on seeds 500–523), 6 / 4 trials; not by the "
        "common search, which on the nominal-only TUNING scenario turns the estimator's disturbance "
        "intensity down to where the combination fails (docs/controllers.md#funnel-ct-kf)"
    ),
    **dict.fromkeys(("PID", "CT-PD", "PD", "zero"), "naive baseline, hand-set gains: no search"),
    "NMPC": "no gains to tune: the nominal model, the funnel as a constraint (an offline oracle)",
}
"""How each contender's gains were set, and on what (a leaderboard row's note). ``NAME+KF``: its
inner contender's, behind the estimator at its defaults (docs/controllers.md#estimation)."""


def how_tuned(name: str) -> str:
    """The leaderboard note on how contender ``name`` was tuned (empty: not one of ours)."""
    base = _base(name)
    note = HOW_TUNED.get(base, "")
    return f"{note}; behind the state estimator at its defaults" if note and base != name else note


def benchmark_names() -> list[str]:
    """Every contender ``nsmooth benchmark`` runs by default: the names
    :func:`nsmooth.controllers.available` lists, then :data:`ESTIMATED` behind the estimator."""
    return [*controllers.available(), *(f"{name}{KF}" for name in ESTIMATED)]


POLICY_FACTORIES: dict[str, PolicyFactory] = {
    name: controller_factory(name) for name in default_controllers()
}
"""The default controllers' rows of ``nsmooth compare`` (:func:`default_controllers`)."""


def contender_names(names: Sequence[str] | None = None) -> list[str]:
    """The contenders: ``names`` (checked) or every name :func:`benchmark_names` lists now.

    :raises ValueError: an unknown name (the message lists the available ones), or none given
    """
    available = benchmark_names()
    if names is None:
        return list(available)
    names = list(names)
    unknown = [n for n in names if n not in available]
    if unknown:
        raise ValueError(f"unknown contender(s) {', '.join(unknown)}; available: {', '.join(available)}")
    if not names or len(set(names)) != len(names):
        raise ValueError(f"need one or more distinct contenders, got {names}")
    return names


SB3_PREFIX = "sb3:"
"""``--contenders sb3:PATH``: a stable-baselines3 model (:func:`load_sb3`)."""

_SPEC = re.compile(r"^[A-Za-z_]\w*(\.[A-Za-z_]\w*)*:[A-Za-z_]\w*(\.[A-Za-z_]\w*)*$")
_FORMS = "a controller name, MODULE:FACTORY or sb3:PATH (docs/your-controller.md)"


@dataclass(frozen=True)
class Contender:
    """One row of the benchmark: its ``label`` (the leaderboard's row) and the ``spec`` it is
    built from (a controller's name, ``module:factory`` or ``sb3:PATH``, as ``--contenders``
    gave it). Plain strings, so it pickles to a worker process as it is."""

    label: str
    spec: str

    @property
    def builtin(self) -> bool:
        """Whether it is one of :func:`nsmooth.controllers.available`'s names."""
        return self.spec == self.label and ":" not in self.spec


def _one_line(exc: BaseException) -> str:
    """``Type: message`` on one line."""
    return " ".join(f"{type(exc).__name__}: {exc}".split())


def check_label(label: Any, what: str) -> str:
    """``label`` if it can name a leaderboard row: a non-empty string without a line break, a
    ``|`` (a Markdown table's cell separator) or a comma (``--contenders`` splits on them), and
    not one of :func:`nsmooth.controllers.available`'s names (a row of that name is the
    package's controller, and ``NMPC`` would get its subset).

    :param what: who gave it, for the message (e.g. ``"NAME of mymod:make"``)
    :raises ValueError: naming ``what`` and the label
    """
    if not isinstance(label, str) or not label.strip():
        raise ValueError(f"{what} must be a non-empty string, got {label!r}")
    if any(c in label for c in "|,\n\r\t"):
        raise ValueError(f"{what} {label!r} holds a '|', a comma or a line break: rename it")
    if label in benchmark_names():
        raise ValueError(f"{what} {label!r} is the name of the package's controller: rename it")
    return label


def _importable_here() -> None:
    """Put the current folder on ``sys.path`` (as ``python -m`` does; the ``nsmooth`` script
    does not), so that ``mymod:factory`` finds ``./mymod.py``. A spawned worker inherits the
    driver's ``sys.path`` and folder."""
    here = os.getcwd()
    if here not in sys.path and "" not in sys.path:
        sys.path.insert(0, here)


def import_factory(spec: str) -> Callable[[Any], Any]:
    """The callable ``spec`` = ``module:factory`` names (``factory`` may be dotted:
    ``module:Class.make``), imported from the current folder or any installed module.

    :raises ValueError: one line naming ``spec``: not of that form, the module does not import
        (any exception it raises), no such attribute, or not callable
    """
    if not _SPEC.match(spec):
        raise ValueError(f"contender {spec!r}: not {_FORMS}")
    module_name, attribute = spec.split(":")
    _importable_here()
    try:
        target: Any = importlib.import_module(module_name)
    except Exception as exc:  # noqa: BLE001  (a user's module may raise anything while importing)
        raise ValueError(f"contender {spec!r}: cannot import {module_name} ({_one_line(exc)})") from None
    for part in attribute.split("."):
        if not hasattr(target, part):
            raise ValueError(f"contender {spec!r}: module {module_name} has no attribute {attribute}")
        target = getattr(target, part)
    if not callable(target):
        raise ValueError(
            f"contender {spec!r}: {attribute} is a {type(target).__name__}, not a callable factory(env)"
        )
    return target


def sb3_model_file(path: str | Path) -> Path:
    """The model zip ``path`` names: the file itself, or the one ``*.zip`` in the folder ``path``.

    :raises ValueError: nothing there, a folder without a zip or with several (they are listed)
    """
    path = Path(path)
    if path.is_dir():
        zips = sorted(path.glob("*.zip"))
        if len(zips) != 1:
            found = ", ".join(z.name for z in zips) or "none"
            raise ValueError(f"{path} must hold one model .zip to load (found: {found}); name the file")
        return zips[0]
    if not path.is_file():
        raise ValueError(f"no model file {path}")
    return path


def _sb3_algorithms() -> list[type]:
    """stable-baselines3's algorithms, then sb3-contrib's if installed."""
    import stable_baselines3 as sb3

    algorithms = [sb3.PPO, sb3.A2C, sb3.SAC, sb3.TD3, sb3.DDPG, sb3.DQN]
    try:
        import sb3_contrib as contrib
    except ImportError:
        return algorithms
    names = ("RecurrentPPO", "MaskablePPO", "TQC", "CrossQ", "TRPO", "ARS", "QRDQN")
    return algorithms + [getattr(contrib, n) for n in names if hasattr(contrib, n)]


def sb3_algorithm(path: str | Path) -> type:
    """The algorithm whose policy class the model zip ``path`` holds (its ``data`` part read
    with stable-baselines3's ``json_to_data``: this **unpickles** the class), the exact class
    first, then a subclass (a custom policy); PPO for A2C's policies (the same network and
    ``predict``), TD3 for DDPG's.

    :raises ValueError: not a stable-baselines3 model zip, or a policy of no known algorithm
    """
    from stable_baselines3.common.save_util import json_to_data

    try:
        with zipfile.ZipFile(path) as archive:
            policy = json_to_data(archive.read("data").decode("utf-8")).get("policy_class")
    except Exception as exc:  # noqa: BLE001  (a zip of anything: what failed is the message)
        raise ValueError(f"{path}: not a stable-baselines3 model zip ({_one_line(exc)})") from None
    algorithms = _sb3_algorithms()
    for algorithm in algorithms:
        if policy in algorithm.policy_aliases.values():
            return algorithm
    for algorithm in algorithms:
        if isinstance(policy, type) and any(issubclass(policy, b) for b in algorithm.policy_aliases.values()):
            return algorithm
    raise ValueError(f"{path}: its policy {policy!r} is of no stable-baselines3 or sb3-contrib algorithm")


def load_sb3(path: str | Path, env: Any = None) -> Any:
    """The stable-baselines3 model in ``path`` (:func:`sb3_model_file`), on the CPU; its
    ``predict`` is the policy. Loading **unpickles** the zip (runs code it holds): load only
    models you trust. ``env`` is not used (a factory's argument)."""
    zip_path = sb3_model_file(path)
    return sb3_algorithm(zip_path).load(zip_path, device="cpu")


def _check_spec(spec: str) -> Contender:
    """The :class:`Contender` of one ``--contenders`` entry, checked (imported, found)."""
    if spec in benchmark_names():
        return Contender(spec, spec)
    if spec.startswith(SB3_PREFIX):
        import importlib.util

        if importlib.util.find_spec("stable_baselines3") is None:
            raise ValueError(f"contender {spec!r}: needs stable-baselines3 (pip install -e '.[rl]')")
        try:
            sb3_algorithm(sb3_model_file(spec[len(SB3_PREFIX) :]))
        except ValueError as exc:
            raise ValueError(f"contender {spec!r}: {exc}") from None
        return Contender(check_label(spec, "contender"), spec)
    if ":" not in spec:
        raise ValueError(
            f"unknown contender {spec!r}: not {_FORMS}; the controllers: {', '.join(benchmark_names())}"
        )
    factory = import_factory(spec)
    name = getattr(factory, "NAME", None)
    return Contender(check_label(spec if name is None else name, f"NAME of {spec}"), spec)


def parse_contenders(specs: Sequence[str] | None = None) -> list[Contender]:
    """The contenders ``--contenders`` names, checked before any work: every name
    :func:`benchmark_names` lists (``None``), or each entry of ``specs``, one of

    * a controller's name (its row: the name);
    * ``module:factory``: ``factory(env) -> policy`` (:func:`import_factory`; the row: the
      factory's ``NAME`` attribute if it has one, else ``module:factory``);
    * ``sb3:PATH``: a stable-baselines3 model (:func:`load_sb3`; the row: ``sb3:PATH`` as given).

    :raises ValueError: one line naming the entry (unknown, does not import, no such factory,
        not callable, a missing model file), or no entry, or two rows of one label
    """
    if specs is None:
        return [Contender(name, name) for name in benchmark_names()]
    chosen = [_check_spec(spec) for spec in specs]
    labels = [c.label for c in chosen]
    if not chosen or len(set(labels)) != len(labels):
        raise ValueError(f"need one or more contenders of distinct labels, got {labels}")
    return chosen


def build_policy(spec: str, env: Any) -> Any:
    """The policy of ``spec`` (a :class:`Contender`'s) for ``env``, where it runs: a controller
    as :func:`controller_factory` builds it, ``module:factory`` imported and called,
    ``sb3:PATH`` loaded (:func:`load_sb3`)."""
    if spec.startswith(SB3_PREFIX):
        return load_sb3(spec[len(SB3_PREFIX) :], env)
    if ":" in spec:
        return import_factory(spec)(env)
    return controller_factory(spec)(env)


def contender_factories(contenders: Sequence[Contender]) -> dict[str, PolicyFactory]:
    """``{label: factory(env)}`` of the contenders that are not the package's controllers (those
    the benchmark builds by name), each :func:`build_policy` bound to its spec (picklable)."""
    return {c.label: functools.partial(build_policy, c.spec) for c in contenders if not c.builtin}
