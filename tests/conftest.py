import os
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np
import pytest

import nsmooth_envs  # registers the ids

ENV_IDS = tuple(nsmooth_envs.ENV_IDS)


def pytest_configure(config):
    """One compile step before the suite: in the controlling process, before pytest-xdist starts
    its workers, the env kernels (single and vector) and every controller's kernels are compiled
    once into numba's on-disk cache, which the workers then load instead of each compiling them
    inside whichever test first needs them. Off with NSMOOTH_TESTS_NO_WARMUP=1; a failure here is
    left for the tests to report."""
    if hasattr(config, "workerinput") or os.environ.get("NSMOOTH_TESTS_NO_WARMUP"):
        return
    import gymnasium as gym

    from nsmooth import controllers
    from nsmooth_envs.evaluation import rollout

    start = time.perf_counter()
    try:
        for env_id in nsmooth_envs.ENV_IDS:
            env, venv = gym.make(env_id), gym.make_vec(env_id, 2, vectorization_mode="vector_entry_point")
            obs, _ = env.reset(seed=0)
            env.step(np.zeros(2))
            vobs, _ = venv.reset(seed=0)
            venv.step(np.zeros((2, 2)))
            for name in controllers.available():
                if name != "NMPC":  # CasADi, no numba kernel
                    controllers.make(name, env).predict(obs)
                    controllers.make(name, venv).predict(vobs)
            for name in ("BLF-CESN-WO", "PD"):  # the compiled closed loops (nsmooth_envs.closed_loop)
                rollout(controllers.make(name, venv), venv, max_steps=2)
            env.close(), venv.close()
    except Exception as exc:  # noqa: BLE001  (the tests that need the kernels report it)
        print(f"\n(kernel warm-up failed: {type(exc).__name__}: {exc})")
        return
    print(f"\n(kernels compiled or loaded from numba's cache in {time.perf_counter() - start:.0f} s)")


@pytest.hookimpl(tryfirst=True)
def pytest_collection_modifyitems(config, items):
    """The tests marked ``ray`` (they start Ray processes and wait on them: the slowest) run
    first and on one pytest-xdist worker (``--dist loadgroup``), one after another, while the
    other worker runs the rest: beside it, not after it, and never two Ray clusters at once on
    the two cores."""
    if config.pluginmanager.hasplugin("xdist"):
        for item in items:
            if item.get_closest_marker("ray") is not None:
                item.add_marker(pytest.mark.xdist_group("ray"))
    items.sort(key=lambda item: item.get_closest_marker("ray") is None)  # stable: else collection order


@pytest.fixture(params=ENV_IDS)
def env_id(request) -> str:
    return request.param


def rollout_actions(env_id: str, steps: int, seed: int = 0) -> np.ndarray:
    """A fixed, exciting torque sequence: crosses the deadzones, reverses the joints."""
    rng = np.random.default_rng(seed)
    t = np.arange(steps) * 1e-3
    scale = 40.0 if env_id.startswith("BLFPendulum") else 25.0
    base = scale * np.stack([np.sin(2 * np.pi * 1.3 * t), np.cos(2 * np.pi * 0.7 * t)], axis=1)
    return base + rng.normal(0.0, 0.1 * scale, size=(steps, 2))


UNUSABLE_OUTS = ("a file", "under a file", "unwritable")


def unusable_out(tmp_path: Path, where: str) -> tuple[Path, str]:
    """An ``--out`` no run can write (``where`` one of :data:`UNUSABLE_OUTS`) and the start of the
    message that must refuse it."""
    if where == "unwritable" and not Path("/sys").is_dir():
        pytest.skip("no /sys (a folder that even root cannot write) here")
    (tmp_path / "f").write_text("not a folder")
    out = {"a file": tmp_path / "f", "under a file": tmp_path / "f" / "r", "unwritable": Path("/sys")}[where]
    return out, f"--out {out} is a file" if where == "a file" else f"--out {out} is not a writable folder"


# --- Ray: a local instance, and an existing cluster of nodes on this machine (tests/test_sweep.py,
# tests/test_rllib.py)


@pytest.fixture
def ray_local(monkeypatch):
    """Ray with its own short temp dir (its socket paths must stay under 107 bytes)."""
    ray = pytest.importorskip("ray")
    tmp = tempfile.mkdtemp(prefix="ray", dir="/tmp")
    monkeypatch.setenv("RAY_TMPDIR", tmp)
    monkeypatch.delenv("RAY_ADDRESS", raising=False)  # "local" must not join a cluster the shell names
    yield ray
    if ray.is_initialized():
        ray.shutdown()
    shutil.rmtree(tmp, ignore_errors=True)


@pytest.fixture
def ray_cluster(ray_local):
    """A Ray cluster on this machine (what ``--address`` connects to): a head of one CPU in this
    Python, where the project imports; tests add a second node."""
    from ray.cluster_utils import Cluster

    cluster = Cluster(initialize_head=True, head_node_args={"num_cpus": 1, "include_dashboard": False})
    yield cluster
    cluster.shutdown()


def node_without_the_project(address: str, folder: Path):
    """``ray start --address`` in a Python that cannot import the project, however it is installed
    here: no site processing (``-S``, which Ray passes on to the node's workers) and a
    site-packages of links to everything but the project's packages and ``.pth`` files (an
    editable install's finder is one)."""
    import os
    import subprocess
    import sys
    import sysconfig

    from nsmooth.agents.common.backends import PROJECT_PACKAGES

    site = folder / "site"
    site.mkdir()
    for entry in Path(sysconfig.get_paths()["purelib"]).iterdir():
        if entry.suffix != ".pth" and entry.name.split("-")[0] not in PROJECT_PACKAGES:
            (site / entry.name).symlink_to(entry)
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"} | {"PYTHONPATH": str(site)}
    cmd = [
        sys.executable,
        "-S",
        "-m",
        "ray.scripts.scripts",
        "start",
        f"--address={address}",
        "--num-cpus=1",
        "--block",
        "--disable-usage-stats",
        "--min-worker-port=0",
        "--max-worker-port=0",
    ]
    check = subprocess.run(
        [sys.executable, "-S", "-c", "import nsmooth.agents.cli"],
        env=env,
        cwd=folder,
        capture_output=True,
        text=True,
    )
    assert "No module named 'nsmooth'" in check.stderr  # the premise: the project is not there
    log = (folder / "node.log").open("w")
    return subprocess.Popen(
        cmd, env=env, cwd=folder, stdout=log, stderr=subprocess.STDOUT, start_new_session=True
    )


def wait_for_nodes(ray, address: str, count: int, seconds: float = 120.0) -> None:
    """Connect to the cluster at ``address`` until ``count`` nodes are alive, then disconnect."""
    import time

    ray.init(address=address, include_dashboard=False, log_to_driver=False)
    try:
        deadline = time.monotonic() + seconds
        while sum(node["Alive"] for node in ray.nodes()) < count:
            assert time.monotonic() < deadline, f"fewer than {count} Ray nodes after {seconds} s"
            time.sleep(0.2)
    finally:
        ray.shutdown()
