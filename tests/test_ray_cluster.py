"""The ``ray`` backend on an existing cluster (``--backend ray --address``): a local cluster of two
nodes of one CPU each (``tests/conftest.py``'s ``ray_cluster`` and one more node), so that two
tasks of one CPU run on two nodes at once. ``nsmooth benchmark`` writes the serial leaderboards
and ``nsmooth train --seeds`` the serial run folders."""

from __future__ import annotations

import hashlib
import json
import re
import shutil

import pytest

from nsmooth.agents.cli import main

pytestmark = pytest.mark.ray

PLANTS = ("pendulum", "scorbot")
BENCHMARK = [
    "benchmark",
    "--suite",
    "quick",
    "--plant",
    "all",
    "--scenarios",
    "paper,robust",
    "--contenders",
    "PD,PID-DZ",
]
"""Two plants (one task each) of two scenarios of 2 s episodes and two contenders."""
TIMINGS = {"wall_s", "scenario_seconds", "median_solve_ms", "median_solve_cpu_ms", "train_seconds"}
"""What differs between two runs of the same work: wall and CPU times, nothing else."""


def _md_without_timings(text: str) -> str:
    """A leaderboard.md with its timing fields blanked: the columns headed ``s`` (a scenario's
    wall time) or naming a ``solve`` time, and the run's ``in N s``; nothing else."""
    lines, timed = text.splitlines(), set()
    for k, line in enumerate(lines):
        if not line.startswith("|"):
            timed = set()
            continue
        cells = line.strip("|").split("|")
        if k + 1 < len(lines) and lines[k + 1].startswith("|---"):  # a header row
            timed = {j for j, cell in enumerate(cells) if cell.strip() == "s" or "solve" in cell}
        elif not line.startswith("|---"):
            lines[k] = "|".join(["", *("~" if j in timed else c for j, c in enumerate(cells)), ""])
    return re.sub(r" in [0-9.]+ s \(", " in ~ s (", "\n".join(lines))


def _without_timings(value):
    if isinstance(value, dict):
        return {k: _without_timings(v) for k, v in value.items() if k not in TIMINGS}
    if isinstance(value, list):
        return [_without_timings(v) for v in value]
    return value


@pytest.fixture
def two_nodes(ray_cluster) -> str:
    """The address of a running cluster of two nodes of one CPU each."""
    ray_cluster.add_node(num_cpus=1)
    ray_cluster.wait_for_nodes()
    return ray_cluster.address


def _run_twice(argv: list[str], out, address: str) -> None:
    """``argv --out out`` serially, moved to ``out.serial``, then on the cluster into ``out``: the
    same command line, so the files that record it are comparable byte for byte."""
    assert main([*argv, "--out", str(out), "--backend", "serial"]) == 0
    shutil.move(out, out.with_name("serial"))
    assert main([*argv, "--out", str(out), "--backend", "ray", "--address", address]) == 0


def test_benchmark_on_a_two_node_cluster_writes_the_serial_leaderboards(two_nodes, ray_local, tmp_path):
    """The leaderboards' CSV is byte for byte the serial run's; their Markdown and JSON too but for
    their timing fields (:func:`_md_without_timings`, :data:`TIMINGS`: wall times)."""
    _run_twice(BENCHMARK, tmp_path / "ray", two_nodes)
    assert not ray_local.is_initialized()  # the driver disconnected
    _same_leaderboards(tmp_path / "serial", tmp_path / "ray")


def _same_leaderboards(serial, ray) -> None:
    """The leaderboards of every plant under ``ray`` are those under ``serial``: the CSV byte for
    byte, the Markdown and JSON but for their timing fields."""
    for plant in PLANTS:
        a, b = serial / plant, ray / plant
        csv = (a / "leaderboard.csv").read_bytes()
        assert (b / "leaderboard.csv").read_bytes() == csv and b"PID-DZ" in csv, plant
        md = [_md_without_timings((d / "leaderboard.md").read_text()) for d in (a, b)]
        assert md[1] == md[0] and "| robust | 2 |" in md[0] and " in ~ s (" in md[0], plant
        tables = [json.loads((d / "leaderboard.json").read_text()) for d in (a, b)]
        assert set(tables[0]["cells"]) == {"PD", "PID-DZ"}
        assert _without_timings(tables[1]) == _without_timings(tables[0]), plant


def test_a_node_killed_mid_benchmark_loses_no_finished_work(ray_cluster, ray_local, tmp_path, monkeypatch):
    """The plant whose task landed on the second node is held there until the other plant is done
    on the head, then the node is killed: Ray reruns that task on the head, the finished plant is
    not run again, and the leaderboards are the serial ones."""
    import threading
    import time

    from nsmooth.agents.benchmark import command

    second = ray_cluster.add_node(num_cpus=1)
    ray_cluster.wait_for_nodes()
    out, second_id = tmp_path / "ray", second.node_id
    assert main([*BENCHMARK, "--out", str(out), "--backend", "serial"]) == 0
    shutil.move(out, out.with_name("serial"))
    held, done = tmp_path / "held on the second node", tmp_path / "plants done"
    original = command._benchmark_item

    def held_on_the_second_node(item):  # a closure: Ray ships it by value to its workers
        import ray

        if ray.get_runtime_context().get_node_id() == second_id:
            while not done.exists():  # the other plant finishes on the head first
                time.sleep(0.05)
            held.write_text(item[0])
            time.sleep(120)  # killed in here
        original(item)
        with done.open("a") as log:
            log.write(f"{item[0]}\n")

    stop = threading.Event()

    def kill_when_held():
        while not held.exists() and not stop.wait(0.05):
            pass
        if held.exists():
            ray_cluster.remove_node(second, allow_graceful=False)

    monkeypatch.setattr(command, "_benchmark_item", held_on_the_second_node)
    killer = threading.Thread(target=kill_when_held)
    killer.start()
    try:
        assert (
            main([*BENCHMARK, "--out", str(out), "--backend", "ray", "--address", ray_cluster.address]) == 0
        )
    finally:
        stop.set()
        killer.join()
    assert held.exists()  # a plant was lost with the node ...
    first, rerun = done.read_text().split()
    assert {first, rerun} == set(PLANTS) and rerun == held.read_text()  # ... and only it was run again
    _same_leaderboards(tmp_path / "serial", out)


TRAIN = [
    "train",
    "SAC",
    "--env",
    "BLFPendulum-v0",
    "--action-repeat",
    "10",
    "--timesteps",
    "1100",
    "--seeds",
    "0-1",
    "--eval-every",
    "0",
    "--checkpoint-every",
    "0",
]
"""Two seeds of SAC at 100 Hz, 1100 agent steps: past the 1000 of ``learning_starts``, so each
seed takes a dozen gradient steps and its weights are its own."""


def _digest(path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def test_train_seeds_on_a_two_node_cluster_gives_the_serial_run_folders(two_nodes, ray_local, tmp_path):
    """Each seed's policy weights and normalisation statistics are byte for byte the serial
    run's, and its ``agent.json`` (configuration, files' digests, final metrics) too but for
    ``train_seconds``; the two seeds learned different weights."""
    _run_twice(TRAIN, tmp_path / "ray", two_nodes)
    weights = []
    for seed in (0, 1):
        serial, ray = tmp_path / "serial" / f"s{seed}", tmp_path / "ray" / f"s{seed}"
        for name in ("policy.pth", "obs_stats.npz"):
            assert _digest(ray / name) == _digest(serial / name), (seed, name)
        meta = [json.loads((d / "agent.json").read_text()) for d in (serial, ray)]
        assert _without_timings(meta[1]) == _without_timings(meta[0]), seed
        assert meta[0]["steps_done"] >= 1100 and meta[0]["final"]  # SAC stops at a rollout boundary past it
        weights.append(_digest(serial / "policy.pth"))
    assert weights[0] != weights[1]
    summary = [(tmp_path / d / "summary.md").read_text().splitlines() for d in ("serial", "ray")]
    assert [row.rsplit("|", 2)[0] for row in summary[1]] == [row.rsplit("|", 2)[0] for row in summary[0]]


def test_the_recipe_on_a_two_node_cluster_trains_the_serial_runs_and_a_killed_node_loses_no_finished_run(
    ray_cluster, ray_local, tmp_path, monkeypatch
):
    """Three tiny recipe runs: the second node finishes one, is killed in its next, and Ray reruns
    that one on the head; no finished run is trained again (every record is a fresh run, once),
    and every run folder holds the serial run's weights, statistics and metrics."""
    import dataclasses
    import threading
    import time

    from nsmooth.agents.rl import recipe

    @dataclasses.dataclass(frozen=True)
    class TinyRun(recipe.RecipeRun):  # defined here: Ray ships it by value to its workers
        def config(self, out):
            fast = {"learning_starts": 50, "batch_size": 32, "buffer_size": 1000, "train_freq": 1}
            return dataclasses.replace(
                super().config(out), hyperparams=fast, episode_seconds=1.0, eval_every=60
            )

    runs = [TinyRun("pendulum", "SAC", 10, seed, 64) for seed in (0, 1, 2)]
    second = ray_cluster.add_node(num_cpus=1)
    ray_cluster.wait_for_nodes()
    out, second_id = tmp_path / "ray", second.node_id
    recipe.run_recipe(out, runs, jobs=1, log=lambda line: None, backend="serial")
    shutil.move(out, out.with_name("serial"))
    finished_there, held = tmp_path / "finished on the second node", tmp_path / "held on the second node"
    original = recipe._train_in_part

    def second_node_dies_in_its_second_run(out, deadline, run):  # a closure: shipped by value
        import ray

        if ray.get_runtime_context().get_node_id() == second_id:
            if finished_there.exists():
                held.write_text(str(run.seed))
                time.sleep(120)  # killed in here
            record = original(out, deadline, run)
            finished_there.write_text(str(run.seed))
            return record
        waited = time.monotonic()  # the head's first run waits until the second node holds one
        while not held.exists() and time.monotonic() - waited < 120:
            time.sleep(0.05)
        return original(out, deadline, run)

    def kill_when_held():
        while not held.exists() and not stop.wait(0.05):
            pass
        if held.exists():
            ray_cluster.remove_node(second, allow_graceful=False)

    stop = threading.Event()
    monkeypatch.setattr(recipe, "_train_in_part", second_node_dies_in_its_second_run)
    killer = threading.Thread(target=kill_when_held)
    killer.start()
    try:
        records = recipe.run_recipe(
            out, runs, log=lambda line: None, backend="ray", address=ray_cluster.address
        )
    finally:
        stop.set()
        killer.join()
    assert held.exists() and finished_there.read_text() != held.read_text()
    assert sorted((r["seed"], r["status"]) for r in records) == [(0, "fresh"), (1, "fresh"), (2, "fresh")]
    for run in runs:
        serial, ray = run.folder(tmp_path / "serial"), run.folder(out)
        for name in ("policy.pth", "obs_stats.npz"):
            assert _digest(ray / name) == _digest(serial / name), (run.seed, name)
        meta = [json.loads((d / "agent.json").read_text()) for d in (serial, ray)]
        assert _without_timings(meta[1]) == _without_timings(meta[0]), run.seed
