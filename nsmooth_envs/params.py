"""Flat parameter vectors for the compiled kernels.

A plant's parameters are a frozen dataclass (defaults = the paper's values). The compiled
kernels cannot take dataclasses, so a parameter set is flattened, field by field in declaration
order (tuples give one entry per joint, nested dataclasses recurse), into a float64 vector whose
offsets :func:`layout` derives from the same dataclass. Randomizing a plant scales entries of
that vector (or, equivalently, ``dataclasses.replace`` on the dataclass).
"""

from __future__ import annotations

import dataclasses
from collections import namedtuple
from typing import Any

import numpy as np

__all__ = ["flatten", "layout", "offsets", "unflatten", "randomization_mask", "check_fields"]


def _entries(cls: type, prefix: str = "") -> list[tuple[str, int]]:
    """(dotted field name, number of entries) for every leaf field of a params dataclass."""
    out: list[tuple[str, int]] = []
    for f in dataclasses.fields(cls):
        name = prefix + f.name
        default = f.default_factory() if f.default_factory is not dataclasses.MISSING else f.default
        if dataclasses.is_dataclass(default):
            out += _entries(type(default), name + ".")
        else:
            out.append((name, len(default) if isinstance(default, tuple) else 1))
    return out


def layout(cls: type) -> dict[str, int]:
    """Offset of each leaf field (dotted name, e.g. ``"friction.Ts"``) in the flat vector."""
    offsets, pos = {}, 0
    for name, size in _entries(cls):
        offsets[name] = pos
        pos += size
    offsets["_size"] = pos
    return offsets


def offsets(cls: type) -> tuple:
    """:func:`layout` as a named tuple, dots as underscores (``.J``, ``.friction_sigma0``,
    ``.size``): compiled code reads a global named tuple as constants, so a plant's loader
    indexes its flat parameters by name at no cost."""
    lay = layout(cls)
    names = [name.replace(".", "_") for name in lay if name != "_size"]
    return namedtuple(f"{cls.__name__}Offsets", [*names, "size"])(*lay.values())


def flatten(params: Any) -> np.ndarray:
    """Flatten a params dataclass into its float64 vector (see :func:`layout`)."""
    values: list[float] = []
    for f in dataclasses.fields(params):
        v = getattr(params, f.name)
        if dataclasses.is_dataclass(v):
            values.extend(flatten(v))
        elif isinstance(v, tuple):
            values.extend(float(x) for x in v)
        else:
            values.append(float(v))
    return np.asarray(values, dtype=np.float64)


def unflatten(cls: type, vector: np.ndarray) -> Any:
    """Inverse of :func:`flatten`: a params dataclass from its flat vector."""
    vector = np.asarray(vector, dtype=np.float64)
    pos = 0

    def build(c: type) -> Any:
        nonlocal pos
        kwargs = {}
        for f in dataclasses.fields(c):
            default = f.default_factory() if f.default_factory is not dataclasses.MISSING else f.default
            if dataclasses.is_dataclass(default):
                kwargs[f.name] = build(type(default))
            elif isinstance(default, tuple):
                kwargs[f.name] = tuple(float(x) for x in vector[pos : pos + len(default)])
                pos += len(default)
            else:
                kwargs[f.name] = float(vector[pos])
                pos += 1
        return c(**kwargs)

    return build(cls)


def randomization_mask(cls: type, fields: tuple[str, ...]) -> np.ndarray:
    """Boolean mask over the flat vector: True at the entries of the named fields."""
    offsets = layout(cls)
    sizes = dict(_entries(cls))
    mask = np.zeros(offsets["_size"], dtype=bool)
    for name in fields:
        mask[offsets[name] : offsets[name] + sizes[name]] = True
    return mask


def check_fields(
    params: Any,
    *,
    positive: tuple[str, ...] = (),
    nonnegative: tuple[str, ...] = (),
    nonpositive: tuple[str, ...] = (),
    may_be_inf: tuple[str, ...] = (),
) -> None:
    """Refuse a params dataclass whose fields are not physical: every entry of every field must
    be a finite real (``may_be_inf``: or +inf), and the named fields > 0, >= 0 or <= 0.

    Called by the params dataclasses' ``__post_init__``, so an invalid plant can neither be
    constructed nor reach a kernel (where it would give NaN rewards or silently disable a
    termination).

    :raises ValueError: naming the class, the field and its value
    """
    cls = type(params).__name__
    for f in dataclasses.fields(params):
        value = getattr(params, f.name)
        if dataclasses.is_dataclass(value):
            continue  # validated by its own __post_init__
        entries = np.atleast_1d(np.asarray(value))
        if entries.dtype.kind not in "iuf":
            raise ValueError(f"{cls}.{f.name} must be real numbers, got {value!r}")
        entries = entries.astype(float)
        finite = np.isfinite(entries) | ((entries == np.inf) if f.name in may_be_inf else False)
        if not np.all(finite):
            raise ValueError(f"{cls}.{f.name} must be finite, got {value!r}")
        for names, ok, bound in (
            (positive, entries > 0, "> 0"),
            (nonnegative, entries >= 0, ">= 0"),
            (nonpositive, entries <= 0, "<= 0"),
        ):
            if f.name in names and not np.all(ok):
                raise ValueError(f"{cls}.{f.name} must be {bound}, got {value!r}")
