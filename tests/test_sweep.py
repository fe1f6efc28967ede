"""``nsmooth sweep``: the same table on every backend, resume, retries, bad input."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from conftest import UNUSABLE_OUTS, node_without_the_project, unusable_out, wait_for_nodes

from nsmooth.agents.cli import main
from nsmooth.agents.sweep import run as sweep_module
from nsmooth.agents.sweep.run import SweepSpec, read_table, run_sweep

SMALL = SweepSpec(
    variants=("BLF-CESN-WO", "QLF-CESN-WO"),
    spreads=(0.0, 0.2),
    seeds=3,
    episode_seconds=0.25,
    chunk_episodes=2,
)
CHUNK_SEEDS = [(c, lo, n) for c, (lo, n) in enumerate([(0, 2), (2, 1)] * 4)]
"""SMALL's chunks: (id, first seed, episodes)."""
KEYS = [(str(c), str(s)) for c, s0, n in CHUNK_SEEDS for s in range(s0, s0 + n)]
"""(chunk, seed) of SMALL's rows, in table order: each once."""
SMALL_ARGV = [
    "sweep",
    "--variants",
    "BLF-CESN-WO,QLF-CESN-WO",
    "--spreads",
    "0,0.2",
    "--episodes",
    "3",
    "--episode-seconds",
    "0.25",
    "--chunk-episodes",
    "2",
]


@pytest.mark.ray
def test_serial_joblib_and_ray_give_the_same_table(tmp_path, ray_local):
    pytest.importorskip("joblib")
    tables = {}
    for backend in ("serial", "joblib", "ray"):
        path = run_sweep(SMALL, tmp_path / backend, backend=backend, jobs=2)
        tables[backend] = read_table(path)
    assert [(r["chunk"], r["seed"]) for r in tables["serial"]] == KEYS
    assert tables["serial"] == tables["joblib"] == tables["ray"]
    assert not ray_local.is_initialized()  # the local cluster was shut down
    rows = tables["serial"]
    assert {r["variant"] for r in rows} == {"BLF-CESN-WO", "QLF-CESN-WO"}
    assert sorted({int(r["seed"]) for r in rows}) == [0, 1, 2]
    # different seeds of a randomized plant are different episodes; spread 0 ones are equal
    rand = [r["rms_e_1"] for r in rows if r["spread"] == "0.2" and r["variant"] == "BLF-CESN-WO"]
    assert len(set(rand)) == 3
    nominal = [r["rms_e_1"] for r in rows if r["spread"] == "0.0" and r["variant"] == "BLF-CESN-WO"]
    assert len(nominal) == 3 and len(set(nominal)) == 1


def _count_chunks(monkeypatch) -> list[int]:
    """Record the chunk ids that :func:`run_chunk` is called for."""
    calls: list[int] = []
    original = sweep_module.run_chunk

    def counted(spec, chunk):
        calls.append(chunk[0])
        return original(spec, chunk)

    monkeypatch.setattr(sweep_module, "run_chunk", counted)
    return calls


@pytest.fixture(scope="module")
def reference(tmp_path_factory) -> bytes:
    """``sweep.csv`` of an uninterrupted serial run of SMALL (bytes)."""
    return run_sweep(SMALL, tmp_path_factory.mktemp("ref") / "s").read_bytes()


def test_resume_recomputes_nothing_already_written(tmp_path, monkeypatch, reference):
    table = run_sweep(SMALL, tmp_path / "s")
    lines = table.read_text().splitlines()
    table.write_text("\n".join(lines[:-3]) + "\n")  # an interrupted sweep: the last chunks lost
    kept_chunks = {int(r["chunk"]) for r in read_table(table)}
    assert kept_chunks == {0, 1, 2, 3, 4, 5}  # rows are in (chunk, seed) order: chunks 6 (2 rows), 7 (1)
    calls = _count_chunks(monkeypatch)
    run_sweep(SMALL, tmp_path / "s", resume=True)
    assert calls == [6, 7]
    assert table.read_bytes() == reference
    with pytest.raises(FileExistsError):
        run_sweep(SMALL, tmp_path / "s")


def _cut_in_row(text: str, chunk: int, which: int = 0) -> int:
    """Offset of the middle of the ``which``-th line of ``chunk`` in a sweep.csv text."""
    pos = 0
    for line in text.split("\r\n"):
        if line.startswith(f"{chunk},"):
            if which == 0:
                return pos + len(line) // 2
            which -= 1
        pos += len(line) + 2
    raise AssertionError(f"no row of chunk {chunk}")


def _damage(kind: str, text: str) -> tuple[str, list[int]]:
    """A sweep.csv as a crash (or the old appender) leaves it, and the chunks to rerun."""
    lines = text.split("\r\n")
    if kind == "cut mid-line":  # killed inside the second row of chunk 4: chunks 4.. lost
        return text[: _cut_in_row(text, 4, 1)], [4, 5, 6, 7]
    if kind == "partial chunk":  # one of chunk 2's two rows written, the later chunks complete
        first = next(k for k, line in enumerate(lines) if line.startswith("2,"))
        return "\r\n".join(lines[: first + 1] + lines[first + 2 :]), [2]
    if kind == "glued row":  # a cut line, then the old appender's rows glued onto it
        rest = "".join(line + "\r\n" for line in lines if line.startswith(("6,", "7,")))
        return text[: _cut_in_row(text, 5)] + rest, [5, 6]  # chunk 6's first row is the glued one
    if kind == "stub line":  # a short line with a newline (crash of a non-atomic writer)
        return text + "3,BLF-CE\r\n", []
    raise ValueError(kind)


@pytest.mark.parametrize("kind", ["cut mid-line", "partial chunk", "glued row", "stub line"])
def test_resume_reruns_partly_written_chunks_and_gives_the_uninterrupted_table(
    tmp_path, monkeypatch, reference, kind
):
    out = tmp_path / "s"
    run_sweep(SMALL, out)
    damaged, rerun = _damage(kind, reference.decode())
    (out / "sweep.csv").write_bytes(damaged.encode())
    calls = _count_chunks(monkeypatch)
    run_sweep(SMALL, out, resume=True)
    assert sorted(calls) == rerun
    assert (out / "sweep.csv").read_bytes() == reference  # every row once, whole, in order


def test_kill_9_at_random_moments_then_resume_gives_the_uninterrupted_table(tmp_path):
    """The sweep process killed 5 times at random moments, each time resumed: the table at the
    end is byte for byte the uninterrupted run's (benchmarks/sweep_kill_resume.py: 20 trials)."""
    import importlib.util

    path = Path(__file__).parents[1] / "benchmarks" / "sweep_kill_resume.py"
    spec = importlib.util.spec_from_file_location("kill_resume", path)
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    ref = tmp_path / "ref"
    timing = bench.timed_run(ref)
    result = bench.kill_resume_trial(tmp_path / "killed", kills=5, seed=0, timing=timing)
    assert result["kills"] == 5
    assert (tmp_path / "killed" / "sweep.csv").read_bytes() == (ref / "sweep.csv").read_bytes()


def test_a_failing_chunk_is_retried_once_then_recorded(tmp_path, monkeypatch):
    attempts = {}
    original = sweep_module.run_chunk

    def flaky(spec, chunk):
        attempts[chunk[0]] = attempts.get(chunk[0], 0) + 1
        if chunk[0] == 1 or (chunk[0] == 2 and attempts[2] == 1):
            raise RuntimeError(f"worker lost on chunk {chunk[0]}")
        return original(spec, chunk)

    monkeypatch.setattr(sweep_module, "run_chunk", flaky)
    rows = read_table(run_sweep(SMALL, tmp_path / "f"))
    assert attempts == dict.fromkeys(range(8), 1) | {1: 2, 2: 2}
    failed = [r for r in rows if r["chunk"] == "1"]
    assert [r["seed"] for r in failed] == ["2"]  # chunk 1: the first scenario's third seed
    assert failed[0]["error"] == "RuntimeError: worker lost on chunk 1"
    assert failed[0]["termination_reason"] == "task failed" and failed[0]["failed"] == "True"
    assert [r["error"] for r in rows if r["chunk"] == "2"] == ["", ""]  # the retry succeeded
    assert [(r["chunk"], r["seed"]) for r in rows] == KEYS


def test_failed_tasks_are_failed_in_table_and_figure_exit_1_and_resume_retries_them(
    tmp_path, monkeypatch, capsys, reference
):
    from nsmooth.agents.sweep.run import failed_chunks
    from nsmooth.agents.sweep.summary import group_stats

    original = sweep_module.run_chunk

    def broken(spec, chunk):
        if chunk[0] in (1, 6):
            raise MemoryError("out of memory")
        return original(spec, chunk)

    monkeypatch.setattr(sweep_module, "run_chunk", broken)
    argv = [*SMALL_ARGV, "--out", str(tmp_path / "s")]
    assert main(argv) == 1
    err = capsys.readouterr().err
    assert "2 of 8 chunks failed" in err and "MemoryError: out of memory" in err
    table = tmp_path / "s" / "sweep.csv"
    assert failed_chunks(table) == {1: "MemoryError: out of memory", 6: "MemoryError: out of memory"}
    rows = read_table(table)
    # the figure's numbers: failed episodes are not 0 % violating, they are counted apart
    only_failed = [r for r in rows if r["chunk"] == "6"]
    rate, rms, n_failed = group_stats(only_failed)
    assert np.isnan(rate) and np.isnan(rms) and n_failed == 2
    first = [r for r in rows if r["chunk"] in ("0", "1")]
    assert group_stats(first)[0] == group_stats(first[:2])[0] and group_stats(first)[2] == 1
    assert (tmp_path / "s" / "summary.png").read_bytes()[:8] == PNG

    monkeypatch.setattr(sweep_module, "run_chunk", original)
    calls = _count_chunks(monkeypatch)
    assert main([*argv, "--resume"]) == 0
    assert sorted(calls) == [1, 6]
    assert table.read_bytes() == reference


PNG = b"\x89PNG\r\n\x1a\n"


def test_a_second_writer_on_the_folder_is_refused(tmp_path, reference, capsys):
    """Another process holds the folder (a running sweep): a second one exits 2, writes nothing."""
    import subprocess
    import sys

    out = tmp_path / "s"
    run_sweep(SMALL, out)
    before = (out / "sweep.csv").read_bytes()
    holder = subprocess.Popen(
        [
            sys.executable,
            "-c",
            "import sys; from nsmooth_envs.files import FolderLock; "
            f"lock = FolderLock({str(out)!r}).acquire(); print('locked', flush=True); "
            "sys.stdin.read()",
        ],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        assert holder.stdout.readline() == "locked\n"
        argv = [*SMALL_ARGV, "--out", str(out), "--resume"]
        assert main(argv) == 2
        assert f"{out} is being written by another nsmooth run (pid {holder.pid})" in capsys.readouterr().err
        assert (out / "sweep.csv").read_bytes() == before
    finally:
        holder.communicate("")
    assert main(argv) == 0  # the holder is gone: the lock with it
    assert (out / "sweep.csv").read_bytes() == reference


@pytest.mark.parametrize("where", UNUSABLE_OUTS)
def test_an_unusable_out_is_refused_before_any_work(tmp_path, monkeypatch, capsys, where):
    out, message = unusable_out(tmp_path, where)
    calls = _count_chunks(monkeypatch)
    assert main(["sweep", "--episodes", "1", "--episode-seconds", "0.1", "--out", str(out)]) == 2
    assert message in capsys.readouterr().err
    assert calls == []


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--variants", "BLF-MAGIC"], "unknown variant 'BLF-MAGIC'"),
        (["--references", "zigzag"], "unknown reference 'zigzag'"),
        (["--spreads", "1.5"], "bad spread value 1.5"),
    ],
)
def test_unknown_axis_values_stop_before_any_work(tmp_path, argv, message, capsys):
    assert main(["sweep", *argv, "--out", str(tmp_path / "x")]) == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "x").exists()


def test_unreachable_ray_cluster_is_a_clear_error_and_leaves_nothing(tmp_path, reference):
    pytest.importorskip("ray")
    with pytest.raises(ConnectionError, match="127.0.0.1:9"):
        run_sweep(SMALL, tmp_path / "r", backend="ray", address="127.0.0.1:9")
    assert not (tmp_path / "r").exists()  # no header-only sweep.csv to block the corrected rerun
    assert run_sweep(SMALL, tmp_path / "r").read_bytes() == reference


def test_ray_address_in_the_environment_is_the_default_cluster(monkeypatch):
    """``RAY_ADDRESS`` is what a bare ``ray.init()`` joins: the ray backend joins it too (checked
    first, no ``num_cpus``) instead of failing in ``ray.init``; the other backends ignore it."""
    from nsmooth.agents.common.backends import Backend

    monkeypatch.setenv("RAY_ADDRESS", "127.0.0.1:9")
    assert Backend("ray").address == "127.0.0.1:9"
    assert Backend("ray", address="10.0.0.1:6379").address == "10.0.0.1:6379"  # an explicit one wins
    assert Backend("serial").address is None
    monkeypatch.setenv("RAY_ADDRESS", "local")  # Ray's word for "start one here"
    assert Backend("ray").address is None
    monkeypatch.setenv("RAY_ADDRESS", "127.0.0.1:9")
    with pytest.raises(ConnectionError, match="cannot reach the Ray cluster at '127.0.0.1:9'"):
        with Backend("ray"):
            pass


@pytest.mark.parametrize(
    "address, message",
    [
        ("127.0.0.1", "needs a port: host:port"),
        ("ray://127.0.0.1", "needs a port: host:port"),
        ("127.0.0.1:ray", "the port 'ray' is not a number"),
        ("127.0.0.1:99999", "the port '99999' is not a number in 1 ... 65535"),
    ],
)
def test_a_ray_address_without_a_port_is_a_clear_error(tmp_path, capsys, address, message):
    argv = [*SMALL_ARGV, "--backend", "ray", "--address", address, "--out", str(tmp_path / "r")]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert message in err and "invalid literal" not in err
    assert not (tmp_path / "r").exists()


def test_a_listener_that_is_not_ray_times_out_quickly(tmp_path):
    """A TCP listener that never answers (not a Ray head): a clear error within seconds, not a
    hang in ray.init; nothing written, so the corrected command runs in the same folder."""
    import socket
    import subprocess
    import sys
    import time

    pytest.importorskip("ray")
    server = socket.socket()
    server.bind(("127.0.0.1", 0))
    server.listen(8)
    port = server.getsockname()[1]
    out = tmp_path / "r"
    try:
        start = time.perf_counter()
        proc = subprocess.run(
            [
                sys.executable,
                "-m",
                "nsmooth.agents",  # the installed package: the test runs from any folder
                *SMALL_ARGV,
                "--backend",
                "ray",
                "--address",
                f"127.0.0.1:{port}",
                "--out",
                str(out),
            ],
            capture_output=True,
            text=True,
            timeout=90,
        )
        seconds = time.perf_counter() - start
    finally:
        server.close()
    assert proc.returncode == 2, proc.stderr
    assert f"'127.0.0.1:{port}' accepts connections but gave no Ray (gRPC) answer within 5 s" in proc.stderr
    assert seconds < 30
    assert not out.exists()
    assert main([*SMALL_ARGV, "--out", str(out)]) == 0


@pytest.mark.ray
def test_the_handshake_check_accepts_a_live_ray_cluster(ray_local):
    from nsmooth.agents.common.backends import check_ray_address

    ray_local.init(num_cpus=1, include_dashboard=False, log_to_driver=False)
    check_ray_address(ray_local.get_runtime_context().gcs_address)


@pytest.mark.ray
def test_a_ray_task_whose_worker_keeps_dying_is_a_failed_chunk(tmp_path, ray_local, monkeypatch, reference):
    """A worker killed on every try (more than Ray's retries): that chunk's rows are failed with
    Ray's error, the sweep finishes the others, exits 1 and ``--resume`` reruns the chunk."""
    import os

    from nsmooth.agents.sweep.run import failed_chunks

    original = sweep_module.run_chunk_with_retry

    def dies_on_chunk_3(spec, chunk):  # a closure: Ray ships it by value to its workers
        if chunk[0] == 3:
            os._exit(1)
        return original(spec, chunk)

    monkeypatch.setattr(sweep_module, "run_chunk_with_retry", dies_on_chunk_3)
    table = run_sweep(SMALL, tmp_path / "r", backend="ray", jobs=2)
    failed = failed_chunks(table)
    assert list(failed) == [3] and failed[3].startswith("WorkerCrashedError")
    (tmp_path / "ref.csv").write_bytes(reference)
    good = [r for r in read_table(table) if r["chunk"] != "3"]
    assert good == [r for r in read_table(tmp_path / "ref.csv") if r["chunk"] != "3"]
    monkeypatch.setattr(sweep_module, "run_chunk_with_retry", original)
    run_sweep(SMALL, tmp_path / "r", resume=True)
    assert table.read_bytes() == reference


def test_a_joblib_worker_that_dies_fails_its_task_and_the_lost_ones_not_the_iteration():
    import os

    from nsmooth.agents.common.backends import Backend

    def dies_on_1(item):  # a closure: loky ships it by value
        if item == 1:
            os._exit(1)
        return 10 * item

    outcomes = list(Backend("joblib", jobs=2).imap(dies_on_1, [0, 1, 2]))
    assert sorted(index for index, _, _ in outcomes) == [0, 1, 2]  # each once
    by_index = {index: (result, error) for index, result, error in outcomes}
    assert by_index[1][0] is None and by_index[1][1].startswith("TerminatedWorkerError")
    for k in (0, 2):  # done before the pool broke, or lost with it
        assert by_index[k] == (10 * k, None) or by_index[k][1].startswith("TerminatedWorkerError")


def test_map_backend_is_importable_from_sweep_and_raises_a_task_error():
    from nsmooth.agents.common.backends import map_backend

    assert sweep_module.map_backend is map_backend
    assert list(map_backend(abs, [-1, 2, -3])) == [1, 2, 3]
    with pytest.raises(TypeError):
        list(map_backend(abs, ["x"]))


# --- an existing cluster of two nodes on this machine ---------------------------------------------


@pytest.mark.ray
def test_a_cluster_node_without_the_project_gets_it_shipped(ray_cluster, ray_local, tmp_path, monkeypatch):
    """A node whose Python cannot import the project: the backend finds it on connecting, ships
    the driver's packages in the runtime_env and checks the node runs them (the same code)."""
    import os
    import signal

    from nsmooth.agents.common.backends import Backend, node_report, project_fingerprint

    node = node_without_the_project(ray_cluster.address, tmp_path)
    try:
        wait_for_nodes(ray_local, ray_cluster.address, 2)
        monkeypatch.chdir(tmp_path)  # Ray puts the driver's folder on its workers' path: not the checkout
        with Backend("ray", address=ray_cluster.address) as pool:
            on_node = ray_local.remote(num_cpus=1)(node_report).options(
                scheduling_strategy=_strategy_for(ray_local, node_id_prefix=None)
            )
            same = (project_fingerprint(), "")
            assert ray_local.get(on_node.remote()) == same  # the driver's code runs there
            assert [result for _, result, _ in pool.imap(node_report, [0, 1])] == [same, same]
            assert pool.shipped
            (problem,) = pool.node_problems.values()  # the head imports the project, the node did not
            assert "cannot import the project (ModuleNotFoundError: No module named 'nsmooth')" in problem
        assert not ray_local.is_initialized()
    finally:
        os.killpg(node.pid, signal.SIGTERM)
        node.wait(60)


def _strategy_for(ray, node_id_prefix: str | None):
    """Pinned to the live node whose id starts so (None: the one that is not the driver's)."""
    from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy

    here = ray.get_runtime_context().get_node_id()
    (node_id,) = [
        n["NodeID"]
        for n in ray.nodes()
        if n["Alive"] and (n["NodeID"].startswith(node_id_prefix) if node_id_prefix else n["NodeID"] != here)
    ]
    return NodeAffinitySchedulingStrategy(node_id, soft=False)


@pytest.mark.ray
def test_killing_a_cluster_node_mid_sweep_still_gives_the_serial_table(
    ray_cluster, tmp_path, monkeypatch, reference
):
    """The second node is killed while it runs a chunk: Ray reruns the chunk on the head and the
    table is byte for byte the serial one."""
    import threading
    import time

    second = ray_cluster.add_node(num_cpus=1)
    ray_cluster.wait_for_nodes()
    started, second_id = tmp_path / "started on the second node", second.node_id
    original = sweep_module.run_chunk_with_retry

    def held_on_the_second_node(spec, chunk):  # a closure: Ray ships it by value to its workers
        import ray

        if ray.get_runtime_context().get_node_id() == second_id:
            started.write_text(str(chunk[0]))
            time.sleep(120)  # killed in here
        deadline = time.monotonic() + 120
        while not started.exists() and time.monotonic() < deadline:  # the head waits for it to start
            time.sleep(0.05)
        return original(spec, chunk)

    done = threading.Event()

    def kill_when_started():
        while not started.exists() and not done.wait(0.05):
            pass
        ray_cluster.remove_node(second, allow_graceful=False)

    monkeypatch.setattr(sweep_module, "run_chunk_with_retry", held_on_the_second_node)
    killer = threading.Thread(target=kill_when_started)
    killer.start()
    try:
        table = run_sweep(SMALL, tmp_path / "r", backend="ray", address=ray_cluster.address)
    finally:
        done.set()
        killer.join()
    assert started.exists()  # a chunk was lost with the node
    assert table.read_bytes() == reference


class _FakeRay:
    """Just enough of ``ray`` for :class:`Backend`'s check of the nodes on connecting: after the
    k-th ``init``, node ``n`` answers ``node_report`` with ``answers[k - 1][n]``."""

    def __init__(self, answers: list[dict[str, tuple[str, str]]]) -> None:
        import ray

        self.exceptions, self.answers, self.inits = ray.exceptions, answers, []

    def init(self, **kwargs):
        self.inits.append(kwargs)

    def shutdown(self):
        pass

    def nodes(self):
        return [
            {"Alive": True, "NodeID": node, "NodeManagerAddress": "127.0.0.1", "Resources": {"CPU": 1.0}}
            for node in self.answers[0]
        ]

    def remote(self, **_options):
        answers = self.answers[len(self.inits) - 1]

        class Task:
            def __init__(self, fn):
                pass

            def options(self, scheduling_strategy):
                self.answer = answers[scheduling_strategy.node_id]
                return self

            def remote(self):
                return self.answer

        return Task

    def wait(self, refs, num_returns, timeout):
        return refs, []

    def get(self, answer):
        return answer


def test_a_node_that_cannot_run_the_project_even_shipped_stops_the_run_naming_it(monkeypatch):
    """The decisions on connecting, without a cluster: node B lacks the project, so the driver
    reconnects with it in the runtime_env; B still lacks numba, so the run stops, naming B."""
    import sys

    import ray.util.scheduling_strategies  # noqa: F401  (imported for real before ray is faked)

    import nsmooth_envs
    from nsmooth import controllers
    from nsmooth.agents import cli
    from nsmooth.agents.common import backends
    from nsmooth.agents.common.backends import Backend, RayNodeError, project_fingerprint, project_runtime_env

    here = (project_fingerprint(), "")
    fake = _FakeRay(
        [
            {"a" * 56: here, "b" * 56: ("", "ModuleNotFoundError: No module named 'nsmooth'")},
            {"a" * 56: here, "b" * 56: ("", "ModuleNotFoundError: No module named 'numba'")},
        ]
    )
    monkeypatch.setitem(sys.modules, "ray", fake)
    monkeypatch.setattr(backends, "check_ray_address", lambda address, timeout: None)
    backend = Backend("ray", address="127.0.0.1:6379")
    with pytest.raises(
        RayNodeError,
        match=r"127\.0\.0\.1 \(bbbbbbbb\): cannot import the project "
        r"\(ModuleNotFoundError: No module named 'numba'\)$",
    ):
        with backend:
            pass
    assert backend.shipped and list(backend.node_problems) == ["127.0.0.1 (bbbbbbbb)"]
    plain = {"address": "127.0.0.1:6379", "include_dashboard": False, "log_to_driver": False}
    assert fake.inits == [plain, {**plain, "runtime_env": project_runtime_env()}]
    envs, stage = (Path(p) for p in project_runtime_env()["py_modules"])
    assert envs == Path(nsmooth_envs.__file__).parent and stage.name == "nsmooth"  # imported as nsmooth.*
    for module, shipped in ((controllers, "controllers/__init__.py"), (cli, "agents/cli.py")):
        assert (stage / shipped).read_bytes() == Path(module.__file__).read_bytes()
    assert project_runtime_env()["excludes"] == ["__pycache__"]  # numba's caches do not travel
