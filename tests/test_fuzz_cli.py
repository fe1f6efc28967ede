"""Fuzzing the command line: every sub-command's options drawn of wrong types and extreme values
(negative, zero, huge, NaN, infinite, empty, commas, unknown names; paths that are files, links,
unwritable). Each call either runs (exit 0) or is refused, with exit 2 and one-line
``nsmooth <cmd>: ...`` messages or argparse's usage error, having changed nothing; no call ever
ends in a traceback, and nothing is written outside the test's folder.

The runs are cheap: what a command does once its options are checked is replaced by a stub
(:func:`_instant_work`) that only builds what the real work would build first (the env with the
options' kwargs), so an option the checks let through but the work would refuse fails the test.
``test_a_refused_option_writes_nothing_with_the_real_work`` shows, without the stubs, that the
checks come before any file is written.
"""

from __future__ import annotations

import dataclasses
import os
import tempfile
from pathlib import Path
from types import SimpleNamespace

import gymnasium as gym
import pytest
from hypothesis import HealthCheck, given, reject, settings
from hypothesis import strategies as st

from nsmooth.agents.cli import main

ROOT = Path(__file__).resolve().parents[1]
_SETTINGS = settings(
    max_examples=int(os.environ.get("NSMOOTH_FUZZ_CLI_EXAMPLES", "60")),
    deadline=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)
"""60 calls per sub-command (``NSMOOTH_FUZZ_CLI_EXAMPLES`` for a longer hunt): a few seconds each
on the 2-core machine, the calls in-process and stopped after the checks."""
_CACHES = {".git", ".hypothesis", ".pytest_cache", ".ruff_cache", "__pycache__", ".venv"}

# --- the values drawn -------------------------------------------------------------------------

_NUMBERS = st.one_of(
    st.sampled_from(
        [
            "-1",
            "0",
            "-0",
            "0.0",
            "1",
            "2",
            "1e-300",
            "1e308",
            "-1e308",
            "1e400",
            "nan",
            "-nan",
            "inf",
            "-inf",
            "Infinity",
            "9" * 40,
            "-" + "9" * 40,
            "2147483648",
            "4294967296",
            "18446744073709551616",
            "1.5",
            "0x10",
            "1_000",
            "\uff11",  # a full-width digit: int() and float() take it
            "",
            " ",
            ",",
            "1,2",
            "abc",
            "1e",
            "True",
        ]
    ),
    st.integers(-(10**25), 10**25).map(str),
    st.floats(allow_nan=True, allow_infinity=True).map(str),
)
_LISTS = st.one_of(
    _NUMBERS,
    st.lists(_NUMBERS, min_size=0, max_size=4).map(",".join),
    st.sampled_from(["0,0", "0,,0.1", ",,,", "0.1, 0.2", "0;0.1", "[0]"]),
)
_NAMES = st.sampled_from(
    [
        "",
        " ",
        ",",
        ",,",
        "nope",
        "none",
        "NONE",
        "None",
        "all",
        "pid",
        "PID",
        " PID ",
        "PID,PID",
        "PID,nope",
        "PID,,LQR",
        "zero",
        "BLF-CESN-WO",
        "pendulum",
        "scorbot",
        "BLFPendulum-v0",
        "BLFScorbot-v0",
        "BLFPendulum-v1",
        "paper",
        "multisine",
        "smooth_random",
        "paper,paper",
        "quick",
        "full",
        "\u00e9t\u00e9",
        "x" * 300,
        "-",
        "--",
        "..",
    ]
)
_ADDRESSES = st.sampled_from(
    ["", "foo", "host:", ":1", "127.0.0.1:0", "127.0.0.1:99999", "127.0.0.1:1", "ray://", "localhost:x"]
)
_PATH_KINDS = (
    "new",
    "nested new",
    "existing empty folder",
    "a file",
    "under a file",
    "link to a file",
    "link to a folder",
    "dangling link",
    "unwritable",
    "under unwritable",
    "/dev/null",
    "empty",
    "a comma",
    "a space",
    "relative",
    "parent relative",
    "a folder holding junk",
)
_PATHS = st.sampled_from(_PATH_KINDS)


def _paths(base: Path, kind: str) -> str:
    """The ``--out`` (or policy, or ``--agents``) string of ``kind``, made in ``base``."""
    (base / "file").write_text("not a folder\n")
    junk = base / "junk"
    if not junk.exists():
        junk.mkdir()
        for name in ("config.json", "agent.json", "sweep.csv", "spec.json", "leaderboard.json"):
            (junk / name).write_text("{not json")
        (junk / "pendulum").mkdir()
        (junk / "pendulum" / "leaderboard.json").write_text("[1, 2")
        (junk / "checkpoints").mkdir()
    links = {
        "link to a file": base / "file",
        "link to a folder": base / "real-folder",
        "dangling link": base / "missing",
    }
    (base / "real-folder").mkdir(exist_ok=True)
    for name, target in links.items():
        link = base / name.replace(" ", "-")
        if not link.is_symlink():
            link.symlink_to(target)
    (base / "empty-folder").mkdir(exist_ok=True)
    return {
        "new": str(base / "out"),
        "nested new": str(base / "a" / "b" / "c"),
        "existing empty folder": str(base / "empty-folder"),
        "a file": str(base / "file"),
        "under a file": str(base / "file" / "out"),
        "unwritable": "/sys",
        "under unwritable": "/sys/nsmooth-fuzz/out",
        "/dev/null": "/dev/null",
        "empty": "",
        "a comma": str(base / "a,b"),
        "a space": str(base / "a b"),
        "relative": "rel-out",
        "parent relative": "../up-out",  # (the cwd is base / "cwd")
        "a folder holding junk": str(junk),
        **{name: str(base / name.replace(" ", "-")) for name in links},
    }[kind]


def _flags(*names: str) -> st.SearchStrategy[list[str]]:
    return st.lists(st.sampled_from(names), unique=True, max_size=len(names))


# --- the stubs: the work after the checks, instant --------------------------------------------


def _env_kwargs(dt, episode_seconds, spread) -> dict:
    kwargs = {"param_spread": float(spread)}
    if dt:
        kwargs["dt"] = float(dt)
    if episode_seconds is not None:
        kwargs["episode_seconds"] = float(episode_seconds)
    return kwargs


def _instant_work(monkeypatch) -> None:
    """Replace each command's work (after its checks) by a stub that builds the env the work would
    build first (so an option the work would refuse is caught) and returns at once; Ray is never
    started, a backend runs its tasks here."""
    import nsmooth.agents.compare.command as compare_command
    import nsmooth.agents.sweep.run as sweep_run
    import nsmooth.agents.sweep.summary as sweep_summary
    from nsmooth.agents.common.backends import Backend, check_ray_address
    from nsmooth.agents.common.options import env_ids

    def compare_plants(args, names, out_root, backend=None):
        for env_id in env_ids(args.plant):
            gym.make(env_id, **_env_kwargs(args.dt, args.episode_seconds, args.randomize)).close()
        return []

    def compare_plant(env_id, policies, *, episodes, randomize, seed, dt, transient, record, episode_seconds):
        gym.make(env_id, **_env_kwargs(dt, episode_seconds, randomize)).close()
        return [], {}

    def run_chunks(spec, table, pool, done, progress):
        for scenario in spec.scenarios():
            gym.make(spec.env_id, **sweep_run.chunk_env_kwargs(spec, scenario)).close()

    def enter(self):
        if self.address:
            check_ray_address(self.address, self.connect_timeout)
        return self

    def imap(self, fn, items, catch=True):
        for index, item in enumerate(items):
            yield index, fn(item), None

    monkeypatch.setattr(compare_command, "_compare_plants", compare_plants)
    monkeypatch.setattr(compare_command, "compare_plant", compare_plant)
    monkeypatch.setattr(sweep_run, "_run_chunks", run_chunks)
    monkeypatch.setattr(sweep_summary, "summary_figure", lambda table, out: Path(out) / "summary.png")
    monkeypatch.setattr(Backend, "__enter__", enter)
    monkeypatch.setattr(Backend, "imap", imap)
    try:
        import nsmooth.agents.benchmark.plant as benchmark_plant
    except ImportError:  # pragma: no cover
        pass
    else:
        monkeypatch.setattr(
            benchmark_plant, "benchmark_plant", lambda *a, **k: (SimpleNamespace(wall_s=0.0), [])
        )
    try:
        import nsmooth.agents.rl.train as rl_train
    except ImportError:  # pragma: no cover - no rl extra
        return

    def train_locked(config, resume, overwrite, callbacks, deadline):
        from nsmooth.agents.rl.checkpoints import check_out
        from nsmooth_envs.files import write_json

        check_out(config, resume, overwrite)
        rl_train.make_train_env(config).close()
        final = dict.fromkeys(("violation_fraction", "violation_fraction_ss", "rms_e_ss_1", "rms_e_ss_2"))
        summary = {"config": dataclasses.asdict(config), "final": final, "train_seconds": 0.0}
        write_json(Path(config.out) / "agent.json", summary)

    monkeypatch.setattr(rl_train, "_train_locked", train_locked)


# --- one call and what must hold ---------------------------------------------------------------


def _tree(root: Path) -> set[tuple[str, str]]:
    """Every entry under ``root`` (not following links) and its kind, caches left out."""
    found = set()
    for folder, dirs, files in os.walk(root):
        dirs[:] = [d for d in dirs if d not in _CACHES]
        for name in dirs + files:
            path = Path(folder, name)
            kind = "link" if path.is_symlink() else "dir" if path.is_dir() else "file"
            found.add((str(path.relative_to(root)), kind))
    return found


@pytest.fixture
def cli(tmp_path, monkeypatch, capsys):
    """``cli(command, build)``: one in-process call of ``nsmooth`` with the work stubbed, its
    argv ``build(base)`` made in a fresh folder ``base`` of ``tmp_path`` (its cwd is ``base/cwd``;
    the temporary folder is ``tmp_path``), checked: no traceback; exit 0, or a refusal (exit 2
    with ``nsmooth <command>: ...`` lines, or argparse's usage error) that changed nothing in
    ``base``; an empty ``--out`` refused. At the end nothing outside ``tmp_path`` has been
    written (the repository). ``known(argv)``: a known bug, not run."""
    _instant_work(monkeypatch)
    monkeypatch.setenv("TMPDIR", str(tmp_path))
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    monkeypatch.delenv("RAY_ADDRESS", raising=False)
    repo = _tree(ROOT)
    counter = iter(range(10**6))

    def call(command: str, build, known=None) -> int:
        base = tmp_path / f"ex{next(counter)}"
        (base / "cwd").mkdir(parents=True)
        argv = build(base)
        if known is not None and known(argv):
            reject()
        monkeypatch.chdir(base / "cwd")  # relative paths, and the default folders, land in base
        before = _tree(base)
        capsys.readouterr()
        try:
            code, usage = main(argv), False
        except SystemExit as exc:
            code, usage = exc.code, True
        except BaseException as exc:
            pytest.fail(f"nsmooth {' '.join(map(repr, argv))} raised {type(exc).__name__}: {exc}")
        err = capsys.readouterr().err
        shown = f"nsmooth {' '.join(map(repr, argv))} -> {code}: {err}"
        if usage:
            assert code == 2 and "usage: nsmooth" in err and "error:" in err, shown
        else:
            assert code in (0, 2), shown
        if code == 2 and not usage:
            lines = [line for line in err.splitlines() if line.strip()]
            assert lines and all(line.startswith(f"nsmooth {command}: ") for line in lines), shown
        if code == 2:
            after = _tree(base)
            assert after == before, f"{shown}\nchanged: {sorted(after ^ before)}"
        if "--out" in argv and argv[argv.index("--out") + 1] == "":
            assert code == 2, f"{shown}\nan empty --out (the current folder) was accepted"
        return code

    yield call
    assert _tree(ROOT) == repo, f"written outside tmp_path: {sorted(_tree(ROOT) ^ repo)}"


_OUTS = st.one_of(st.just("new"), _PATHS)
"""``--out``, drawn in every call: half of them a new folder, the others any path kind."""


def _argv(
    draw, base: Path, head: list[str], options: dict, flags, defaults: dict, out: bool = True
) -> list[str]:
    """``head``, then one to four of ``options`` (name → strategy of values; a path kind is made
    in ``base``), ``--out`` (:data:`_OUTS`; unless not ``out``), the ``defaults`` of the options
    not drawn, and some ``flags``."""
    chosen = draw(st.lists(st.sampled_from(sorted(options)), unique=True, min_size=1, max_size=4))
    argv = list(head)
    for name in chosen:
        value = draw(options[name])
        argv += [name, _paths(base, value) if value in _PATH_KINDS else value]
    if out:
        argv += ["--out", _paths(base, draw(_OUTS))]
    for name, value in defaults.items():
        if name not in chosen:
            argv += [name, value]
    return argv + draw(flags)


# --- compare and evaluate ----------------------------------------------------------------------

_RUN_OPTIONS = {
    "--episodes": _NUMBERS,
    "--randomize": _NUMBERS,
    "--seed": _NUMBERS,
    "--dt": _NUMBERS,
    "--transient": _NUMBERS,
    "--episode-seconds": _NUMBERS,
}


@_SETTINGS
@given(data=st.data())
def test_compare_runs_or_refuses_every_option_cleanly(cli, data):
    options = {
        **_RUN_OPTIONS,
        "--plant": _NAMES,
        "--variants": _NAMES,
        "--agents": st.one_of(_NAMES, _PATHS),
        "--jobs": _NUMBERS,
    }
    defaults = {"--agents": "none", "--plant": "pendulum"}
    flags = _flags("--overwrite", "--no-figures")
    cli("compare", lambda base: _argv(data.draw, base, ["compare"], options, flags, defaults))


_POLICIES = st.one_of(
    _NAMES,
    _PATHS,
    st.sampled_from(["saved.npz", "junk.npz", "folder.npz", "missing.npz", "junk-agent", "saved"]),
)


def _policy(base: Path, value: str) -> str:
    """The ``evaluate`` policy ``value`` names: a variant name, a path kind, or a saved file."""
    if value in _PATH_KINDS:
        return _paths(base, value)
    if value == "saved.npz":
        from nsmooth import controllers

        controllers.make("PD", gym.make("BLFScorbot-v0")).save(base / value)  # another plant's
    elif value == "junk.npz":
        (base / value).write_bytes(b"PK\x03\x04 not a zip")
    elif value == "folder.npz":
        (base / value).mkdir()
    elif value == "junk-agent":
        (base / value).mkdir()
        (base / value / "agent.json").write_text('{"config": 3}')
    else:
        return value
    return str(base / value)


@_SETTINGS
@given(data=st.data())
def test_evaluate_runs_or_refuses_every_option_cleanly(cli, data):
    options = {**_RUN_OPTIONS, "--env": _NAMES}
    policy = data.draw(_POLICIES)
    defaults = {"--env": "BLFPendulum-v0"}
    cli(
        "evaluate",
        lambda base: _argv(
            data.draw, base, ["evaluate", _policy(base, policy)], options, st.just([]), defaults, out=False
        ),
    )


_BACKENDS = st.sampled_from(["serial", "processes", "joblib", "ray", "nope", "", "Serial"])


@_SETTINGS
@given(data=st.data())
def test_sweep_runs_or_refuses_every_option_cleanly(cli, data):
    options = {
        "--env": _NAMES,
        "--variants": _NAMES,
        "--spreads": _LISTS,
        "--episodes": _NUMBERS,
        "--seeds": _NUMBERS,
        "--psi-ss-scales": _LISTS,
        "--references": _NAMES,
        "--dts": _LISTS,
        "--episode-seconds": _NUMBERS,
        "--chunk-episodes": _NUMBERS,
        "--backend": _BACKENDS,
        "--jobs": _NUMBERS,
        "--address": _ADDRESSES,
    }
    defaults = {"--variants": "PD", "--episodes": "2"}
    cli("sweep", lambda base: _argv(data.draw, base, ["sweep"], options, _flags("--resume"), defaults))


_SEED_LISTS = st.one_of(
    st.sampled_from(["0-9", "5-1", "0-", "-1", "0,0", "1e3", "0-" + "9" * 20, ",", "", "0,1", "3", "a-b"]),
    _NUMBERS,
)


@_SETTINGS
@given(data=st.data())
def test_train_runs_or_refuses_every_option_cleanly(cli, data):
    pytest.importorskip("stable_baselines3")
    algo = data.draw(st.sampled_from(["PPO", "SAC", "TD3", "TQC", "CrossQ", "ppo", "", "nope"]))
    options = {
        "--env": _NAMES,
        "--timesteps": _NUMBERS,
        "--seed": _NUMBERS,
        "--action-repeat": _NUMBERS,
        "--reward-type": st.one_of(_NAMES, st.sampled_from(["funnel", "shaped"])),
        "--residual": _NAMES,
        "--shield": _NUMBERS,
        "--param-spread": _NUMBERS,
        "--reference": _NAMES,
        "--eval-every": _NUMBERS,
        "--checkpoint-every": _NUMBERS,
        "--keep-checkpoints": _NUMBERS,
        "--seeds": _SEED_LISTS,
        "--backend": _BACKENDS,
        "--jobs": _NUMBERS,
        "--address": _ADDRESSES,
    }
    defaults = {"--env": "BLFPendulum-v0", "--timesteps": "64"}
    flags = _flags("--resume", "--overwrite", "--cost-penalty", "--progress")
    cli("train", lambda base: _argv(data.draw, base, ["train", algo], options, flags, defaults))


def _value(argv: list[str], option: str) -> str | None:
    return argv[argv.index(option) + 1] if option in argv else None


@_SETTINGS
@given(data=st.data())
def test_benchmark_runs_or_refuses_every_option_cleanly(cli, data):
    options = {
        "--suite": _NAMES,
        "--plant": _NAMES,
        "--contenders": _NAMES,
        "--scenarios": _NAMES,
        "--agents": st.one_of(_NAMES, _PATHS),
        "--backend": _BACKENDS,
        "--jobs": _NUMBERS,
        "--address": _ADDRESSES,
    }
    defaults = {"--suite": "quick", "--plant": "pendulum", "--contenders": "zero"}
    flags = _flags("--resume")
    cli("benchmark", lambda base: _argv(data.draw, base, ["benchmark"], options, flags, defaults))


# --- the bugs it found: refused before any file is written, with the real work -----------------

_PENDULUM = ["--agents", "none", "--plant", "pendulum", "--no-figures"]
_SWEEP = ["sweep", "--variants", "PD", "--episodes", "1", "--episode-seconds", "0.2"]
_TRAIN = ["train", "PPO", "--env", "BLFPendulum-v0", "--timesteps", "64", "--eval-every", "0"]
_OUT = ["--out", "{base}/out"]
REFUSED = [
    (["compare", *_PENDULUM, "--dt", "1", *_OUT], "--dt must be at most 0.1 s, got 1.0"),
    (["compare", *_PENDULUM, "--episode-seconds", "1e9", *_OUT], "--episode-seconds must be at most"),
    (["compare", *_PENDULUM, "--dt", "1e-6", "--episode-seconds", "1000", *_OUT], "refuses these options"),
    (["compare", *_PENDULUM, "--episodes", "10000000000", *_OUT], "--episodes must be at most 100000"),
    (["compare", *_PENDULUM, "--out", ""], "--out is empty"),
    (["compare", *_PENDULUM, "--out", "{base}/earlier"], "holds an earlier run"),  # and no lock file
    (["compare", "--agents", "x" * 300, "--plant", "pendulum", *_OUT], "File name too long"),
    (["evaluate", "{base}/junk.npz", "--env", "BLFPendulum-v0"], "cannot load the saved controller"),
    (["evaluate", "{base}/folder.npz", "--env", "BLFPendulum-v0"], "cannot load the saved controller"),
    (["evaluate", "{base}/saved.npz", "--env", "BLFPendulum-v0"], "was built for scorbot"),
    (["evaluate", "none", "--env", "BLFPendulum-v0"], "names no variant"),
    (["evaluate", "PID", "--env", "BLFPendulum-v0", "--dt", "0.5"], "--dt must be at most 0.1 s"),
    ([*_SWEEP, "--dts", "1", *_OUT], "BLFPendulum-v0 refuses dt 1.0"),
    ([*_SWEEP, "--psi-ss-scales", "1000", *_OUT], "refuses psi_ss_scale 1000.0"),
    ([*_SWEEP, "--episode-seconds", "1e9", *_OUT], "episode_seconds must be finite and in"),
    (
        [*_SWEEP, "--episodes", "200000", "--chunk-episodes", "200000", *_OUT],
        "chunk_episodes must be at most",
    ),
    ([*_SWEEP, "--episodes", "10000000000", "--chunk-episodes", "1", *_OUT], "more than 1000000"),
    ([*_SWEEP, "--out", ""], "--out is empty"),
    ([*_SWEEP, "--backend", "ray", "--address", "127.0.0.1:1", "--out", "{base}/a/b"], "cannot reach"),
    ([*_SWEEP, "--out", "{base}/earlier"], "sweep.csv exists"),  # and no lock file
    ([*_TRAIN, "--out", "{base}/file"], "--out {base}/file is a file"),
    ([*_TRAIN, "--out", "{base}/file/out"], "is not a writable folder"),
    ([*_TRAIN, "--out", "/sys"], "--out /sys is not a writable folder"),
    ([*_TRAIN, "--out", ""], "--out is empty"),
    ([*_TRAIN, "--seed", "-1", *_OUT], "seed must be in [0, 2**32)"),
    ([*_TRAIN, "--seeds", "0-1", "--jobs", "0", *_OUT], "jobs must be >= 1, got 0"),
    ([*_TRAIN, "--seeds", "0-1", "--address", "foo:1", *_OUT], "an address is for the ray backend only"),
    ([*_TRAIN, "--seeds", "0-100000000000", *_OUT], "names more than 10000 runs"),
]
"""Calls that ended in a traceback (compare or evaluate of an option the env refuses, of a junk
``.npz``, of ``none``; a too long ``--agents``; train into a file, of a bad ``--jobs``), ran into the
current folder (an empty ``--out``), wrote before refusing (a lock file, the folders of a nested
``--out``, an evaluation or sweep of an option the env refuses), or planned for ever (a huge
``--seeds``, ``--episodes``): each now refused before any file is written."""


def _prepared(base: Path) -> None:
    """What the :data:`REFUSED` calls name in ``base``."""
    from nsmooth import controllers

    (base / "file").write_text("not a folder\n")
    (base / "earlier" / "pendulum").mkdir(parents=True)
    (base / "earlier" / "sweep.csv").write_text("chunk\r\n")
    (base / "junk.npz").write_bytes(b"PK\x03\x04 not a zip")
    (base / "folder.npz").mkdir()
    controllers.make("PD", gym.make("BLFScorbot-v0")).save(base / "saved.npz")


@pytest.mark.parametrize("argv, message", REFUSED, ids=[f"{a[0]}: {m[:50]}" for a, m in REFUSED])
def test_a_refused_option_writes_nothing_with_the_real_work(tmp_path, monkeypatch, capsys, argv, message):
    if argv[0] == "train":
        pytest.importorskip("stable_baselines3")
    base = tmp_path / "base"
    (base / "cwd").mkdir(parents=True)
    _prepared(base)
    monkeypatch.chdir(base / "cwd")
    before = _tree(tmp_path)
    try:
        code = main([a.replace("{base}", str(base)) for a in argv])
    except SystemExit as exc:
        code = exc.code
    assert code == 2 and message.replace("{base}", str(base)) in capsys.readouterr().err
    assert _tree(tmp_path) == before


BENCHMARK_BUGS = [
    (["--out", ""], "an empty --out is accepted: the plants' folders are written into the current one"),
    (
        ["--resume", "--out", "{base}/junk"],
        "a --resume refused for an unreadable leaderboard leaves OUT/<plant>/.nsmooth.lock behind",
    ),
]
"""The benchmark's bugs the fuzz found (both failed before their fix in agents/benchmark/command.py)."""


@pytest.mark.parametrize("argv, why", BENCHMARK_BUGS, ids=[why[:40] for _, why in BENCHMARK_BUGS])
def test_benchmark_refuses_before_writing_anything(tmp_path, monkeypatch, capsys, argv, why):
    base = tmp_path / "base"
    (base / "cwd").mkdir(parents=True)
    (base / "junk" / "pendulum").mkdir(parents=True)
    (base / "junk" / "pendulum" / "leaderboard.json").write_text("[1, 2")
    monkeypatch.chdir(base / "cwd")
    _instant_work(monkeypatch)  # an accepted call returns at once
    before = _tree(tmp_path)
    head = ["benchmark", "--suite", "quick", "--plant", "pendulum", "--contenders", "zero"]
    code = main([*head, *(a.replace("{base}", str(base)) for a in argv)])
    assert code == 2 and _tree(tmp_path) == before, why
