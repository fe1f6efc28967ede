"""The NMPC oracle: its CasADi model equals the numba physics, its constraints are the funnel, it
holds the paper scenarios, a failed solve falls back, and the benchmark runs it on its subset
only (cells not run read "not run")."""

import csv
import json
import math
import sys

import gymnasium as gym
import numpy as np
import pytest

import nsmooth_envs  # noqa: F401  (registers the ids)
from nsmooth import controllers
from nsmooth.agents.benchmark import run as benchmark
from nsmooth.agents.benchmark.plant import benchmark_plant
from nsmooth.agents.benchmark.report import format_cell
from nsmooth.agents.benchmark.run import Subset, run_scenario
from nsmooth_envs.evaluation import rollout
from nsmooth_envs.params import flatten, offsets, randomization_mask
from nsmooth_envs.plants import get_plant
from nsmooth_envs.scenarios import Scenario

PLANTS = {"pendulum": "BLFPendulum-v0", "scorbot": "BLFScorbot-v0"}


@pytest.fixture
def ca():
    return pytest.importorskip("casadi")


def _random_cases(plant: str, n: int, seed: int = 0):
    """States (angles ±1.5 rad, velocities ±8 rad/s, bristles ±0.08 rad; the first rows at rest),
    commands ±60 N·m (inside and outside the deadzones) and plants ±50 % around the nominal."""
    spec = get_plant(plant)
    rng = np.random.default_rng(seed)
    nominal = flatten(spec.params_cls())
    mask = randomization_mask(spec.params_cls, spec.randomized)
    p = np.tile(nominal, (n, 1))
    p[:, mask] *= 1.0 + 0.5 * rng.uniform(-1, 1, (n, int(mask.sum())))
    x = np.column_stack(
        [rng.uniform(-1.5, 1.5, (n, 2)), rng.uniform(-8, 8, (n, 2)), rng.uniform(-0.08, 0.08, (n, 2))]
    )
    x[:20, 2:4] = 0.0  # |v| = 0 exactly: LuGre's kink
    u = rng.uniform(-60, 60, (n, 2))
    u[20:40] = rng.uniform(-1.5, 1.5, (20, 2))  # inside every deadzone
    return x, u, p


@pytest.mark.parametrize("plant", PLANTS)
def test_casadi_model_equals_the_numba_physics(ca, plant):
    from nsmooth.controllers.nmpc import model

    x, u, p = _random_cases(plant, 2000)
    xs, us, ps = ca.SX.sym("x", 6), ca.SX.sym("u", 2), ca.SX.sym("p", p.shape[1])
    f = ca.Function("f", [xs, us, ps], [model.rates(plant, xs, us, ps)]).map(len(x))
    got = np.asarray(f(x.T, u.T, p.T)).T
    expected = get_plant(plant).derivatives(x, u, p)
    assert np.max(np.abs(got - expected)) <= 1e-9
    assert np.abs(expected).max() > 100  # the cases are not trivial


@pytest.mark.parametrize("plant", PLANTS)
def test_prediction_model_is_the_physics_after_the_exact_deadzone_inverse(ca, plant):
    """The NMPC's input is the applied torque: commanding its exact inverse gives that torque."""
    from nsmooth.controllers.nmpc import model

    x, _, p = _random_cases(plant, 200, seed=1)
    params = p[1]  # one randomized plant
    xs, ws, ps = ca.SX.sym("x", 6), ca.SX.sym("w", 2), ca.SX.sym("p", p.shape[1])
    f = ca.Function("f", [xs, ws, ps], [model.applied_rates(plant, xs, ws, ps)]).map(len(x))
    w = np.random.default_rng(2).uniform(-30, 30, (len(x), 2))
    at = offsets(model.PARAM_CLASSES[plant])
    joints = [model.joint_params(params, at.friction_sigma0, at.deadzone_dr, j) for j in range(2)]
    command = np.column_stack(
        [model.deadzone_inverse_exact(w[:, j], J.dr, J.dl, J.mr, J.ml) for j, J in enumerate(joints)]
    )
    got = np.asarray(f(x.T, w.T, params)).T
    expected = get_plant(plant).derivatives(x, command, params)
    np.testing.assert_allclose(got, expected, rtol=0, atol=1e-9)


@pytest.mark.parametrize("plant", PLANTS)
def test_the_horizon_constraints_are_the_funnel_bounds(ca, plant):
    """The bounds (and the reference) the problem holds at its nodes are what the env observes
    at ``t + k h`` (both branches: the pendulum starts with e > 0 on both joints, the arm with
    e < 0 on joint 1), and a node exactly on ``(1 − margin)`` of the upper bound makes that
    constraint row exactly zero."""
    env = gym.make(PLANTS[plant])
    ctrl = controllers.make("NMPC", env)
    names = env.unwrapped.obs_names
    cols = {f: [names.index(f"{f}_{i}") for i in range(2)] for f in ("yd", "yd_dot", "upper", "lower")}
    obs, _ = env.reset()
    for _ in range(37):
        obs, *_ = env.step(np.zeros(2))
    horizon = ctrl.horizon(obs[None])[0]
    later = []
    for _ in range(ctrl.config.horizon):
        for _ in range(ctrl.config.hold):
            seen, *_ = env.step(np.zeros(2))
        later.append(seen)
    later = np.array(later)
    yd, yd_dot, upper, lower = (later[:, cols[f]] for f in ("yd", "yd_dot", "upper", "lower"))
    assert np.any(lower > -upper)  # not a symmetric funnel: the branch matters
    for k, expected in enumerate((yd, yd_dot, upper, lower)):
        np.testing.assert_allclose(horizon[:, 2 * k : 2 * k + 2], expected, rtol=0, atol=1e-12)
    # the problem's constraint rows on a trajectory that sits on β·upper at every node
    ocp, beta = ctrl.ocp, 1.0 - ctrl.config.margin
    primal = np.zeros(ocp.n_var)
    nodes = primal[: 6 * (ocp.N + 1)].reshape(ocp.N + 1, 6)
    nodes[1:, :2] = yd + beta * upper
    nodes[1:, 2:4] = yd_dot
    params = np.concatenate([nodes[0], np.zeros(4), horizon.ravel()])
    g = np.asarray(ocp.nlp(primal, params)[1]).ravel()[ocp.n_equalities :].reshape(ocp.N, 2, 2)
    np.testing.assert_allclose(g[:, 0], 0.0, atol=1e-12)  # on the (shrunk) upper bound
    assert np.all(g[:, 1] < -1.0)  # far from the lower one (rows are in half-widths)


@pytest.mark.parametrize("plant", PLANTS)
def test_nmpc_holds_the_paper_scenario_inside_the_funnel(ca, plant):
    """The first 2 s, the whole transient (over the full 10 s, stated in controllers/oracles.py:
    0 violating steps on both plants; max ξ is about ξ(0), 0.83 on the pendulum and 0.75 on the
    arm (the arm's shoulder, pulled by gravity before the first torque acts, rises from 0.400 to
    0.408); steady RMS 5.5e-5 rad and 4e-7 rad)."""
    env = gym.make(PLANTS[plant], episode_seconds=2.0)
    ctrl = controllers.make("NMPC", env)
    m = rollout(ctrl, env, transient=1.0).metrics
    xi0 = np.abs(np.asarray(get_plant(plant).q0)) / np.asarray(env.unwrapped.funnel.psi0)
    assert m["violation_steps"][0] == 0 and not m["failed"][0]
    np.testing.assert_allclose(m["max_xi"][0], xi0, atol=0.01)  # the largest ξ is about ξ(0)
    assert np.max(m["rms_e_ss"]) < 1e-3
    summary = ctrl.solve_summary()
    assert summary["solves"] == 200 and summary["failures"] == 0
    assert summary["extrapolated"] == 0 and np.isfinite(summary["median_ms"])


def test_a_failed_solve_falls_back_without_an_exception(ca, monkeypatch):
    env = gym.make("BLFPendulum-v0", episode_seconds=0.4)
    ctrl = controllers.make("NMPC", env)
    real = ctrl.ocp.solve
    calls = {"n": 0}

    def flaky(*args):
        calls["n"] += 1
        if calls["n"] == 1:
            return real(*args)
        if calls["n"] % 2:
            raise RuntimeError("evaluation failed")
        plan = real(*args)
        plan.ok = False  # as an unconverged solve
        return plan

    monkeypatch.setattr(ctrl.ocp, "solve", flaky)
    result = rollout(ctrl, env, record=True)
    assert not result.metrics["failed"][0] and not result.errors
    assert np.all(np.isfinite(result.traces["u"]))
    summary = ctrl.solve_summary()
    assert summary["solves"] == 40 and summary["failures"] == 39
    # the first plan covers 15 intervals; after it the computed-torque PD holds
    assert summary["fallback_solves"] == 40 - 15
    assert ctrl.statuses["raised RuntimeError"] == 19


def test_nmpc_is_available_and_names_the_mpc_extra_without_casadi(monkeypatch):
    assert "NMPC" in controllers.available()
    for module in [m for m in sys.modules if m.startswith("nsmooth.controllers.nmpc")]:
        monkeypatch.delitem(sys.modules, module)
    monkeypatch.setitem(sys.modules, "casadi", None)  # import casadi raises ImportError
    with pytest.raises(ImportError, match=r"nsmooth-envs\[mpc\]"):
        controllers.make("NMPC", gym.make("BLFPendulum-v0"))


def test_nmpc_overrides_and_refusals(ca):
    env = gym.make("BLFScorbot-v0")
    ctrl = controllers.make("NMPC", env, horizon=8, solver="ipopt")
    assert ctrl.config.horizon == 8 and ctrl.ocp.N == 8 and ctrl.tau[-1] == pytest.approx(0.08)
    with pytest.raises(ValueError, match="solver"):
        controllers.make("NMPC", env, solver="magic")
    with pytest.raises(ValueError, match="latency"):
        controllers.make("NMPC", gym.make("BLFScorbot-v0", action_delay=1))
    with pytest.raises(TypeError, match="NMPCConfig fields"):
        controllers.make("NMPC", env, horizn=8)


def test_a_saved_nmpc_resumes_where_it_was(ca, tmp_path):
    env = gym.make("BLFScorbot-v0")
    ctrl = controllers.make("NMPC", env, horizon=6)
    obs, _ = env.reset()
    for _ in range(13):
        obs, *_ = env.step(ctrl.predict(obs)[0])
    copy = controllers.load(ctrl.save(tmp_path / "nmpc"))
    assert type(copy).__name__ == "NMPC" and copy.config == ctrl.config
    for _ in range(8):  # across a solve (step 20)
        u, _ = ctrl.predict(obs)
        np.testing.assert_allclose(copy.predict(obs)[0], u, rtol=0, atol=1e-9)
        obs, *_ = env.step(u)


# --- the benchmark's subsets -----------------------------------------------------------------


def _tiny() -> list[Scenario]:
    short = {"episode_seconds": 0.2}
    return [
        Scenario("paper", "short", 3, seed_base=60_000, env_kwargs=short, transient=0.1),
        Scenario(
            "other",
            "short, spread",
            2,
            seed_base=61_000,
            env_kwargs={**short, "param_spread": 0.2},
            transient=0.1,
        ),
    ]


def test_a_contender_outside_its_subset_is_not_run_and_capped_inside(tmp_path):
    subsets = {"PD": Subset(("paper",), 2, "a test subset")}
    cells = run_scenario("BLFPendulum-v0", _tiny()[0], ["PD", "zero"], subsets=subsets)
    assert cells["PD"]["status"] == "run" and cells["PD"]["episodes"] == 2 and cells["PD"]["episodes_of"] == 3
    assert cells["zero"]["episodes"] == 3 and "episodes_of" not in cells["zero"]
    other = run_scenario("BLFPendulum-v0", _tiny()[1], ["PD", "zero"], subsets=subsets)
    assert other["PD"]["status"] == "not run" and other["PD"]["violating"] is None
    assert other["PD"]["failed"] is None and math.isnan(other["PD"]["share"])
    assert "a test subset" in other["PD"]["reason"] and other["zero"]["status"] == "run"
    assert format_cell(other["PD"]) == "*not run*"


def test_the_leaderboard_says_not_run_and_the_solve_time(ca, tmp_path):
    out = tmp_path / "pendulum"
    result, _ = benchmark_plant(
        "pendulum",
        out,
        _tiny(),
        ["NMPC", "PD"],
        suite="tiny",
        subsets={"NMPC": Subset(("paper",), 1, "offline oracle")},
    )
    cell = result.cells["NMPC"]["paper"]
    assert cell["status"] == "run" and cell["episodes"] == 1 and cell["median_solve_ms"] > 0
    assert result.cells["NMPC"]["other"]["status"] == "not run"
    md = (out / "leaderboard.md").read_text()
    assert "*not run*" in md and "## Subsets" in md and "offline oracle" in md and "solve " in md
    rows = {r[0]: r for r in csv.reader((out / "leaderboard.csv").open())}
    header = rows["contender"]
    assert rows["NMPC"][header.index("other:status")] == "not run"
    assert float(rows["NMPC"][header.index("paper:median_solve_ms")]) > 0
    assert math.isnan(float(rows["PD"][header.index("paper:median_solve_ms")]))
    data = json.loads((out / "leaderboard.json").read_text())
    assert data["subsets"]["NMPC"]["scenarios"] == ["paper"]
    assert data["cells"]["NMPC"]["other"]["status"] == "not run"


def test_a_contender_whose_extra_is_missing_is_not_run(monkeypatch):
    real = benchmark.controller_factory

    def factory(name):
        def missing(env):
            raise ImportError("NMPC needs CasADi: pip install 'nsmooth-envs[mpc]'")

        return missing if name == "PD" else real(name)

    monkeypatch.setattr(benchmark, "controller_factory", factory)
    cells = run_scenario("BLFPendulum-v0", _tiny()[0], ["PD", "zero"], subsets={})
    assert cells["PD"]["status"] == "not run" and "[mpc]" in cells["PD"]["reason"]
    assert cells["zero"]["status"] == "run"


def _nmpc_rollout(compiled, **overrides):
    env = gym.make_vec("BLFPendulum-v0", 2, episode_seconds=0.3, param_spread=0.2)
    try:
        policy = controllers.make("NMPC", env, horizon=2, rk4_steps=1, compiled=compiled, **overrides)
        return policy, rollout(policy, env, seed=[4, 5], record=True)
    finally:
        env.close()


def test_the_compiled_solver_gives_the_interpreted_plans_bitwise_and_is_found_again(
    ca, tmp_path, monkeypatch
):
    """``compiled=True``: the SQP on a C library built once (a small problem, to keep the test
    short; at ``-O1`` too: no flag may change the arithmetic), the same torques and metrics bit for
    bit as the interpreted solver; a second policy loads the cached library without building it,
    and one whose cached file does not load builds it again, once (a library this process has
    loaded is never written over: a new file takes its name)."""
    from nsmooth.controllers.nmpc import compiled as cg

    if cg._compiler() is None:
        pytest.skip("no C compiler")
    monkeypatch.setenv("NSMOOTH_CACHE_DIR", str(tmp_path))
    solvers = "nsmooth.controllers.nmpc.policy._SOLVERS"
    default, optimised = cg.FLAGS, ("-O1", *cg.FLAGS[1:])

    def same(a, b):
        for key, value in a.traces.items():
            assert np.array_equal(value, b.traces[key], equal_nan=True), key
        for key, value in a.metrics.items():
            assert np.array_equal(value, b.metrics[key], equal_nan=key != "termination_reason"), key

    monkeypatch.setattr(solvers, {})
    plain, interpreted = _nmpc_rollout(False)
    assert not plain.ocp.compiled
    for flags in (default, optimised):
        monkeypatch.setattr(cg, "FLAGS", flags)
        monkeypatch.setattr(solvers, {})
        fast, compiled = _nmpc_rollout(True)
        assert fast.ocp.compiled
        same(interpreted, compiled)
    libraries = sorted(tmp_path.iterdir())  # one whole library per flag set, no temporary left
    assert len(libraries) == 2 and all(
        p.name.startswith("nmpc_sqpmethod-") and p.suffix == ".so" for p in libraries
    )
    built = {p: p.stat().st_mtime_ns for p in libraries}
    real_build, builds = cg._build, []
    monkeypatch.setattr(cg, "_build", lambda *a: builds.append(a) or real_build(*a))
    monkeypatch.setattr(cg, "FLAGS", default)
    monkeypatch.setattr(solvers, {})
    again, _ = _nmpc_rollout(True)
    assert again.ocp.compiled and not builds and {p: p.stat().st_mtime_ns for p in libraries} == built

    def damaged_first(compiler, source, library):  # a cached file that does not load: rebuilt once
        builds.append(library)
        if len(builds) == 1:
            library.write_bytes(b"not a library")
        else:
            real_build(compiler, source, library)

    monkeypatch.setattr(cg, "_build", damaged_first)
    monkeypatch.setattr(cg, "FLAGS", (*default, "-g0"))  # a library this process has not loaded
    monkeypatch.setattr(solvers, {})
    rebuilt, result = _nmpc_rollout(True)
    assert rebuilt.ocp.compiled and len(builds) == 2 and builds[0] == builds[1]
    same(interpreted, result)


def test_without_a_working_compiler_the_solver_runs_interpreted_and_says_so(ca, tmp_path, monkeypatch):
    from nsmooth.controllers.nmpc import compiled as cg

    monkeypatch.setenv("NSMOOTH_CACHE_DIR", str(tmp_path))
    monkeypatch.setattr("nsmooth.controllers.nmpc.policy._SOLVERS", {})
    monkeypatch.setattr(cg, "_compiler", lambda: None)
    with pytest.warns(UserWarning, match="no C compiler"):
        policy, _ = _nmpc_rollout(True)
    assert not policy.ocp.compiled
    monkeypatch.setattr("nsmooth.controllers.nmpc.policy._SOLVERS", {})
    monkeypatch.setattr(cg, "_compiler", lambda: "/bin/false")
    with pytest.warns(UserWarning, match="could not be built"):
        policy, result = _nmpc_rollout(True)
    assert not policy.ocp.compiled and not result.metrics["failed"].any()
    assert not list(tmp_path.iterdir())  # nothing half-written left in the cache
    with pytest.raises(ValueError, match="compiled must be True or False"):
        controllers.make("NMPC", gym.make("BLFPendulum-v0"), compiled="yes")
