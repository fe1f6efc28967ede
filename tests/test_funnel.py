"""The funnel's sign convention and the paper's numbers at t = 0 (docs/model.md#funnel)."""

import numpy as np
import pytest

from nsmooth_envs.funnel import FunnelParams, bounds, branch_from_error, margin, psi, violation, xi
from nsmooth_envs.plants import get_plant

PENDULUM_FUNNEL = get_plant("pendulum").funnel


def _bounds(funnel, t, e0):
    f = funnel.as_array()
    return bounds(t, branch_from_error(np.asarray(e0, float)), f[:, 0], f[:, 1], f[:, 2], f[:, 3])


def test_psi_decays_from_psi0_to_psi_ss():
    value, rate = psi(np.array([0.0, 50.0]), 1.0, 0.01, 1.0)
    np.testing.assert_allclose(value, [1.0, 0.01], atol=1e-12)
    assert rate[0] == pytest.approx(-0.99)


def test_branch_follows_sign_of_initial_error():
    upper, lower, _, _ = _bounds(PENDULUM_FUNNEL, 0.0, [0.87, -0.1])
    # e(0) >= 0: wide side up (upper = psi, lower = -M psi); e(0) < 0: mirrored [A6]
    np.testing.assert_allclose(upper, [np.pi / 3, 0.2 * np.pi / 2])
    np.testing.assert_allclose(lower, [-0.2 * np.pi / 3, -np.pi / 2])


def test_positive_margin_means_inside_and_xi_below_one():
    upper, lower = np.full(7, 1.0), np.full(7, -0.5)
    e = np.array([-0.6, -0.5, -0.25, 0.0, 0.5, 1.0, 1.2])
    inside = margin(e, upper, lower) > 0
    np.testing.assert_array_equal(inside, [False, False, True, True, True, False, False])
    np.testing.assert_array_equal(~violation(e, upper, lower), inside)
    np.testing.assert_allclose(xi(e, upper, lower), [1.2, 1.0, 0.5, 0.0, 0.5, 1.0, 1.2])


def test_paper_pendulum_initial_xi_is_inside():
    e0 = np.array([np.pi / 3.6, np.pi / 4])
    upper, lower, _, _ = _bounds(PENDULUM_FUNNEL, 0.0, e0)
    np.testing.assert_allclose(xi(e0, upper, lower), [0.8333333333, 0.5])


@pytest.mark.parametrize(
    "kwargs",
    [
        dict(psi0=(0.1, 0.1), psi_ss=(0.2, 0.2), M=0.5, a=1.0),
        dict(psi0=(1, 1), psi_ss=(0.1, 0.1), M=0.0, a=1.0),
        dict(psi0=(1, 1), psi_ss=(-0.1, 0.1), M=0.5, a=1.0),
    ],
)
def test_invalid_funnel_is_rejected(kwargs):
    with pytest.raises(ValueError):
        FunnelParams(**kwargs)
