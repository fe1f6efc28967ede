"""The comparison's figures: which lines go in which panel, how each panel is scaled, and what it
says about what it clips (synthetic traces: no rollout needed)."""

from __future__ import annotations

import numpy as np
import pytest

from nsmooth import controllers
from nsmooth.agents.compare import figures
from nsmooth.agents.compare.montecarlo import episode_shares, montecarlo_figure, share_panel
from nsmooth_envs.evaluation import Rollout

T = np.arange(1, 1001) * 0.01  # 10 s at 100 Hz
PSI = (1.0 - 0.01) * np.exp(-T) + 0.01  # a funnel from 1 rad to 0.01 rad


def _rollout(e: np.ndarray, u: np.ndarray | None = None, failed_at: int | None = None) -> Rollout:
    """One episode with error ``e (T, 2)`` (torque ``u``) in the funnel ``[-0.2 ψ, ψ]``; ended
    (failed) after ``failed_at`` steps."""
    n = len(T) if failed_at is None else failed_at
    e = np.broadcast_to(np.asarray(e, float), (len(T), 2))[:n]
    u = np.zeros((n, 2)) if u is None else np.broadcast_to(np.asarray(u, float), (len(T), 2))[:n]
    upper = np.repeat(PSI[:n, None, None], 2, 2)
    traces = {"t": T[:n], "e": e[:, None], "u": u[:, None], "upper": upper, "lower": -0.2 * upper}
    metrics = {
        "steps": np.array([n]),
        "failed": np.array([failed_at is not None]),
        "termination_reason": np.array(["" if failed_at is None else "joint_limit"], dtype=object),
    }
    return Rollout(metrics, traces, {}, 0.01)


def _capture(monkeypatch) -> list:
    """The figures the next calls draw, kept open (instead of saved)."""
    drawn = []
    monkeypatch.setattr(figures, "save_png", lambda fig, path, dpi=100: drawn.append(fig) or path)
    return drawn


def _texts(ax) -> str:
    """The panel's texts, one line (the notes are wrapped)."""
    return " | ".join(" ".join(t.get_text().split()) for t in ax.texts)


def test_families_are_the_paper_variants_blf_first_then_the_baselines_then_the_agents():
    names = ["QLF-CMAC-WO", "PID", "BLF-CESN-WO", "PPO-s1", "CT-PD", "BLF-CESN-WDF"]
    assert figures.families(names) == [
        ("paper variants", ["BLF-CESN-WO", "BLF-CESN-WDF", "QLF-CMAC-WO"]),
        ("baselines", ["PID", "CT-PD"]),
        ("RL agents", ["PPO-s1"]),
    ]
    assert figures.families(["PID"]) == [("baselines", ["PID"])]  # no empty family


def test_every_line_of_a_panel_has_its_own_colour_and_line_style():
    styles = figures.line_styles([*controllers.VARIANTS, "extra"])
    assert len({s["color"] for s in styles.values()}) == 8
    assert len({str(s["ls"]) for s in styles.values()}) == 8


def test_the_zoom_starts_once_the_funnel_is_within_twice_its_final_width():
    ref = _rollout(np.zeros(2)).traces
    t_zoom = figures.zoom_window(ref, transient=2.0)
    assert t_zoom == pytest.approx(np.log(0.99 / 0.01), abs=0.011)  # (ψ0 − ψss) e^−t = ψss
    assert figures.zoom_window(ref, transient=8.0) == 8.0


def test_the_zoom_is_scaled_to_the_funnel_band_and_names_what_it_clips(monkeypatch):
    drawn = _capture(monkeypatch)
    results = {
        "BLF-CESN-WO": _rollout(0.1 * PSI[:, None] * np.ones(2)),  # inside
        "QLF-CMAC-WO": _rollout(0.5 * np.sin(T)[:, None] * np.ones(2)),  # far outside
        "zero": _rollout(np.ones(2), failed_at=300),
    }
    groups = figures.families(list(results))
    labels = figures.legend_labels(results, list(results))
    figures.tracking_figure(None, "title", results, groups, labels, transient=2.0)
    axes = drawn[0].axes
    zoom = axes[1]  # paper variants, joint 1, steady state
    lo, hi = zoom.get_ylim()
    assert -0.02 < lo < 0 < hi < 0.05  # the steady band (ψ ≤ 0.02 there), not the ±0.5 rad curve
    assert "beyond the scale (1 of 2, clipped): QLF-CMAC-WO" in _texts(zoom)
    assert "BLF-CESN-WO" not in _texts(zoom)
    assert labels["zero"] == "zero (failed at 3.00 s: joint_limit)"
    baselines_whole = axes[4]
    ended = [line for line in baselines_whole.lines if line.get_marker() == "X"]
    assert len(ended) == 1 and ended[0].get_xdata()[0] == pytest.approx(3.0)  # a ✕ where it fell
    assert "BLF-CESN-WO (for reference)" in baselines_whole.get_legend_handles_labels()[1]


def test_the_torque_scale_leaves_out_the_first_steps_and_the_saturated_steps():
    u = 20 * np.sin(T)
    spiky = u.copy()
    spiky[0] = -224.0  # the first step's gain times the initial error
    saturated = u.copy()
    saturated[500:520] = 500.0
    lo, hi = figures.torque_limits(T, [spiky, saturated], u_max=500.0)
    assert -25 < lo < -20 and 20 < hi < 25
    assert figures.torque_limits(T, [np.full(len(T), 500.0)], u_max=500.0) == pytest.approx((-550.0, 550.0))


def test_the_torque_panels_mark_the_first_steps_saturation_and_the_bound(monkeypatch):
    drawn = _capture(monkeypatch)
    u = 10 * np.sin(T)[:, None] * np.ones(2)
    spiky, saturated = u.copy(), u.copy()
    spiky[0] = -35.0  # the first step: gain times the initial error, within the bound
    saturated[500:520] = 40.0
    saturated[600:605] = 38.0  # unsaturated: the scale reaches the upper bound, not the lower
    results = {"PID": _rollout(0.0, spiky), "CT-PD": _rollout(0.0, saturated)}
    groups = figures.families(list(results))
    figures.torque_figure(None, "title", results, groups, figures.legend_labels(results, list(results)), 40.0)
    ax = drawn[0].axes[0]
    assert ax.get_ylim()[0] > -40  # neither the spike nor the saturation sets the scale
    assert "first 50 ms beyond the scale" in _texts(ax) and "-35 N·m" in _texts(ax)
    assert "ticks on the frame: steps saturated at ±40 N·m" in _texts(ax)
    assert [
        line.get_ydata()[0]
        for line in ax.lines
        if line.get_linestyle() == "--" and line.get_color() == "tab:red"
    ] == [40.0]  # the bound on the scale is drawn
    assert "the bound −40 N·m (red dashes) beyond the scale" in _texts(ax)


def test_strongest_prefers_not_failed_then_fewer_violations_then_lower_rms():
    def row(name, failed, frac, rms):
        return {"policy": name, "failed": failed, "violation_fraction_ss": frac, "rms_e_ss": [rms, rms]}

    rows = [
        row("A", 1, 0.0, 0.001),
        row("B", 0, 0.5, 0.01),
        row("C", 0, 0.1, 0.2),
        row("D", 0, 0.1, 0.1),
        row("E", 0, float("nan"), float("nan")),
    ]
    assert figures.strongest(rows, ["A", "B", "C", "D", "E"], 3) == ["D", "C", "B"]


def _episodes(violating: list[bool], failed: list[bool]) -> Rollout:
    n = len(violating)
    rms = np.where(np.array(failed)[:, None], np.nan, 0.01 * (1 + np.arange(n))[:, None] * np.ones(2))
    return Rollout(
        {"violation_steps": np.array(violating, int) * 5, "failed": np.array(failed), "rms_e_ss": rms},
        {},
        {},
        0.001,
    )


def test_montecarlo_shares_count_a_failed_episode_as_leaving_with_a_wilson_interval():
    shares = episode_shares(_episodes([True, False, False, True], [True, False, False, False]))
    assert (shares["n"], shares["failed"], shares["left"], shares["leaving"]) == (4, 1, 1, 2)
    assert (shares["ci_low"], shares["ci_high"]) == pytest.approx((15.0, 85.0), abs=0.1)


def test_montecarlo_bars_hatch_the_failed_and_show_a_labelled_stub_at_zero(tmp_path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    none = _episodes([False] * 4, [False] * 4)
    some = _episodes([True, False, False, True], [True, False, False, False])
    fallen = _episodes([True] * 4, [True] * 4)
    fig, ax = plt.subplots()
    share_panel(ax, [episode_shares(r) for r in (none, some, fallen)])
    bars = [(round(p.get_x() + p.get_width() / 2, 6), p.get_height(), p.get_hatch()) for p in ax.patches]
    assert (2.0, 100.0, "////") in bars and (1.0, 25.0, None) in bars and (1.0, 25.0, "////") in bars
    stub = [b for b in bars if b[0] == 0.0 and b[1] > 0]
    assert stub == [(0.0, 0.8, None)]  # visible, though nothing left the funnel
    assert "0 %\n0/4" in [t.get_text() for t in ax.texts]
    plt.close(fig)
    results = {"BLF-CESN-WO": none, "PID": some, "zero": fallen}
    meta = {"episodes": 4, "randomize": 0.2, "transient": 2.0}
    path = montecarlo_figure(tmp_path, "BLFPendulum-v0", results, meta)
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
