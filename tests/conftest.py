from pathlib import Path

import numpy as np
import pytest

import nsmooth_envs  # noqa: F401  (registers the ids)

ENV_IDS = ("BLFPendulum-v0", "BLFScorbot-v0")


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
