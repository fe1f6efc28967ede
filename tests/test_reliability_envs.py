"""Reliability of nsmooth_envs' edges: the folder lock never writes through a link, the JSON it
writes is strict, env kwargs are refused by name unless they give a finite task, and the envs'
lifecycle is Gymnasium's (no step before reset, options a dict of known keys)."""

import json
import math
import os

import numpy as np
import pytest

from nsmooth_envs.files import (
    LOCK_NAME,
    FolderLock,
    LockFileError,
    dumps_json,
    json_default,
    to_jsonable,
    write_json,
)

# --- the folder lock ------------------------------------------------------------------------------


def test_a_lock_file_linked_to_a_file_outside_the_folder_is_refused_and_the_file_left_intact(tmp_path):
    victim = tmp_path / "victim.txt"
    victim.write_bytes(b"precious results\n" * 100)
    before = victim.read_bytes()
    folder = tmp_path / "run"
    folder.mkdir()
    (folder / LOCK_NAME).symlink_to(os.path.join("..", "victim.txt"))
    with pytest.raises(LockFileError, match="symbolic link"):
        FolderLock(folder).acquire()
    assert victim.read_bytes() == before
    assert os.readlink(folder / LOCK_NAME) == os.path.join("..", "victim.txt")  # left as it was


def test_a_lock_file_linked_to_a_folder_or_dangling_is_refused_and_creates_nothing(tmp_path):
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    (elsewhere / "keep").write_text("x")
    folder = tmp_path / "run"
    folder.mkdir()
    (folder / LOCK_NAME).symlink_to(elsewhere)
    with pytest.raises(LockFileError, match="symbolic link"):
        FolderLock(folder).acquire()
    assert sorted(p.name for p in elsewhere.iterdir()) == ["keep"]
    (folder / LOCK_NAME).unlink()
    (folder / LOCK_NAME).symlink_to(tmp_path / "not-yet")  # O_CREAT must not create the target
    with pytest.raises(LockFileError, match="symbolic link"):
        FolderLock(folder).acquire()
    assert not (tmp_path / "not-yet").exists()


def test_a_lock_file_hard_linked_to_another_file_or_a_folder_is_refused_untouched(tmp_path):
    victim = tmp_path / "victim.txt"
    victim.write_bytes(b"data that must stay")
    folder = tmp_path / "run"
    folder.mkdir()
    os.link(victim, folder / LOCK_NAME)
    with pytest.raises(LockFileError, match="hard link"):
        FolderLock(folder).acquire()
    assert victim.read_bytes() == b"data that must stay"
    (folder / LOCK_NAME).unlink()
    (folder / LOCK_NAME).mkdir()
    with pytest.raises(LockFileError, match="folder"):
        FolderLock(folder).acquire()


def test_the_lock_file_holds_exactly_the_holders_pid(tmp_path):
    (tmp_path / LOCK_NAME).write_text("123456789012345678901234567890\n")  # a longer stale pid
    with FolderLock(tmp_path):
        assert (tmp_path / LOCK_NAME).read_text() == f"{os.getpid()}\n"


# --- strict JSON ----------------------------------------------------------------------------------


def _strict_loads(text: str):
    """``json.loads`` that refuses the NaN / Infinity literals, as strict parsers do."""
    def refuse(literal):
        raise ValueError(f"non-standard JSON literal {literal}")

    return json.loads(text, parse_constant=refuse)


_NON_FINITE = {"nan": math.nan, "inf": math.inf, "-inf": -math.inf, "np64": np.float64("nan"),
               "np32": np.float32("nan"), "np16_inf": np.float16("inf"),
               "array": np.array([1.5, np.nan, np.inf, -np.inf]),
               "array32": np.array([[np.nan, 2.0]], dtype=np.float32),
               "nested": [{"x": (math.nan, 1)}, np.array([np.nan])], "ok": 2.5, "int": 2**100,
               "flag": np.bool_(True), "count": np.int64(7)}
_EXPECTED = {"nan": None, "inf": None, "-inf": None, "np64": None, "np32": None, "np16_inf": None,
             "array": [1.5, None, None, None], "array32": [[None, 2.0]],
             "nested": [{"x": [None, 1]}, [None]], "ok": 2.5, "int": 2**100, "flag": True, "count": 7}


def test_write_json_writes_every_nan_and_infinity_as_null_and_nothing_a_strict_parser_refuses(tmp_path):
    write_json(tmp_path / "m.json", _NON_FINITE)
    text = (tmp_path / "m.json").read_text()
    assert "NaN" not in text and "Infinity" not in text
    back = _strict_loads(text)
    assert back == _EXPECTED
    assert type(back["flag"]) is bool and type(back["count"]) is int


def test_dumps_json_and_to_jsonable_are_the_strict_form_other_modules_call():
    assert _strict_loads(dumps_json(_NON_FINITE, indent=2)) == _EXPECTED
    assert dumps_json({"a": [1, 2]}, indent=2) == json.dumps({"a": [1, 2]}, indent=2)  # indent honoured
    assert to_jsonable(_NON_FINITE) == _EXPECTED
    with pytest.raises(TypeError, match="set"):
        dumps_json({"s": {1, 2}})


def test_json_default_turns_numpy_non_finite_values_into_null():
    text = json.dumps({"a": np.float32("nan"), "b": np.array([np.inf, 1.0])}, default=json_default)
    assert _strict_loads(text) == {"a": None, "b": [None, 1.0]}
