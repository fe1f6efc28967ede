"""The plant registry and what a plant's spec carries: a new plant works or is refused by name."""

import dataclasses

import numpy as np
import pytest

from nsmooth_envs import TrackingEnv
from nsmooth_envs.plants import PLANTS, get_plant, per_plant
from nsmooth_envs.references import REFERENCE_NAMES
from nsmooth_envs.render import draw_frame


@pytest.fixture
def toy_plant(monkeypatch):
    """A third plant registered the way a new plant module would be (the pendulum's equations
    under a new name), without branches in the compiled switches."""
    spec = dataclasses.replace(get_plant("pendulum"), name="toy", plant_id=len(PLANTS))
    monkeypatch.setitem(PLANTS, "toy", spec)
    return spec


def test_a_plant_without_compiled_branches_is_refused_by_name(toy_plant):
    with pytest.raises(ValueError, match="plant 'toy' has no branch in the compiled switches"):
        TrackingEnv(plant="toy")


def test_what_the_spec_carries_works_for_a_new_plant(toy_plant):
    params = toy_plant.params_cls()
    assert toy_plant.nominal_inertia(params) == (0.5, 0.625)  # the pendulum's J (docs/model.md#pendulum)
    assert {name: toy_plant.make_reference(name) for name in REFERENCE_NAMES}["paper"] is toy_plant.reference
    frame = draw_frame(toy_plant, params, np.array([0.3, -0.2]), None, 1.0)
    assert frame.shape == (300, 480, 3) and (frame != frame[0, 0]).any()


def test_a_per_plant_table_names_the_missing_plant():
    with pytest.raises(ValueError, match=r"no paper gains for plant 'toy'; known: pendulum, scorbot"):
        per_plant({"pendulum": 1, "scorbot": 2}, "toy", "paper gains")


def test_unknown_plant_and_reference_raise_with_the_known_names():
    with pytest.raises(ValueError, match=r"unknown plant 'toy'; available: \['pendulum', 'scorbot'\]"):
        get_plant("toy")
    with pytest.raises(ValueError, match="unknown reference 'ramp'"):
        get_plant("scorbot").make_reference("ramp")


@pytest.mark.parametrize("plant", sorted(PLANTS))
def test_holding_torques_hold_the_plant_still(plant):
    """The spec's holding torques cancel the static part of the dynamics: at rest, with the
    deadzone crossed by the commanded torque's own inverse, the accelerations vanish."""
    spec = get_plant(plant)
    params = dataclasses.replace(
        spec.params_cls(),
        deadzone=dataclasses.replace(spec.params_cls().deadzone, dr=(0.0, 0.0), dl=(0.0, 0.0)),
    )
    q = np.array([[0.3, -0.2], [-0.1, 0.25]])
    u = spec.holding_torques(q, params)
    x = np.concatenate([q, np.zeros((2, 4))], axis=1)
    np.testing.assert_allclose(spec.derivatives(x, u, params)[:, 2:4], 0.0, atol=1e-12)


@pytest.mark.parametrize("plant", sorted(PLANTS))
@pytest.mark.parametrize("name", REFERENCE_NAMES)
def test_reference_derivatives_match_finite_differences(plant, name):
    reference = get_plant(plant).make_reference(name)
    coefficients = reference.sample(np.random.default_rng(3), 10.0)
    t = np.linspace(0.013, 9.7, 157)  # off the waypoints' knots, where the quintic is smooth
    h = 1e-5
    y_plus, y_dot_plus, _ = reference.evaluate(t + h, coefficients)
    y_minus, y_dot_minus, _ = reference.evaluate(t - h, coefficients)
    _, y_dot, y_ddot = reference.evaluate(t, coefficients)
    scale = max(1.0, float(np.max(np.abs(y_ddot))))
    np.testing.assert_allclose(y_dot, (y_plus - y_minus) / (2 * h), atol=1e-6 * scale)
    np.testing.assert_allclose(y_ddot, (y_dot_plus - y_dot_minus) / (2 * h), atol=1e-5 * scale)
    assert np.ptp(y_dot) > 0.1  # a moving reference, not a constant that passes trivially


def test_the_holding_switch_refuses_a_plant_it_has_no_branch_for():
    """A third plant reaching the compiled holding torques is refused, not given the arm's."""
    from nsmooth_envs.plants import PLANTS, _holding_rows

    q, out = np.zeros((1, 2)), np.zeros((1, 2))
    p = np.zeros(64)
    with pytest.raises(ValueError, match="no branch for this plant_id"):
        _holding_rows(len(PLANTS), q, p, out)


def test_every_registered_env_id_is_a_plants_own():
    """The env ids are read from the plants' specs, both ways."""
    import nsmooth_envs
    from nsmooth_envs.plants import PLANTS

    assert sorted(nsmooth_envs.ENV_IDS) == sorted(spec.env_id for spec in PLANTS.values())
    for name, spec in PLANTS.items():
        assert nsmooth_envs.env_id_of(name) == spec.env_id and nsmooth_envs.plant_of(spec.env_id) == name
    with pytest.raises(ValueError, match="unknown plant 'third'; available: pendulum, scorbot"):
        nsmooth_envs.env_id_of("third")
