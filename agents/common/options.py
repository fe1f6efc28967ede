"""What the sub-commands' parsers share: the help formatter, list options, the plants an option
names."""

from __future__ import annotations

import argparse

import nsmooth_envs

__all__ = ["HelpFormatter", "float_list", "name_list", "env_ids", "MAX_BATCH", "check_path"]

MAX_BATCH = 100_000
"""Most episodes the command line batches in one vector env (``compare --episodes``, ``sweep
--chunk-episodes``): a controller's state takes up to 60 kB per env (LQR's), so 10⁵ of them are
already GBs; more is refused before any work instead of failing to allocate."""


class HelpFormatter(argparse.ArgumentDefaultsHelpFormatter):
    """Every option's default in its help: ``(default: VALUE)``, ``(default: off)`` for a flag,
    or the help's own words where it says "default" (a default of None would read "None")."""

    def _get_help_string(self, action: argparse.Action) -> str | None:
        if "default" in (action.help or "") or action.default is argparse.SUPPRESS:
            return action.help
        if action.default is False:
            return f"{action.help} (default: off)"
        return super()._get_help_string(action)


def float_list(text: str) -> tuple[float, ...]:
    """``"0, 0.1"`` → ``(0.0, 0.1)``; ValueError naming the text otherwise."""
    try:
        return tuple(float(x) for x in text.split(",") if x.strip())
    except ValueError:
        raise ValueError(f"not a comma-separated list of numbers: {text!r}") from None


def name_list(text: str) -> tuple[str, ...]:
    """``"a, b,,c"`` → ``("a", "b", "c")``."""
    return tuple(v.strip() for v in text.split(",") if v.strip())


def env_ids(plant: str) -> list[str]:
    """The env ids ``--plant`` names: ``all``, a plant name or an env id."""
    return [i for i, p in nsmooth_envs.ENV_IDS.items() if plant in ("all", p, i)]


def check_path(text: str, option: str = "--out") -> str | None:
    """What is wrong with a path option's value (``None``: nothing): an empty one (an unset shell
    variable) would name the current folder."""
    if not text.strip():
        return f"{option} is empty: give a folder"
    return None
