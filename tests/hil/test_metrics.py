"""R^2 of paper eq. 15 against hand-computed cases."""

import numpy as np
import pytest
from vdyn.hil.metrics import r2, r2_corners, r2_mean, relative_mse, weighted_cost

from vdyn.errors import HilError

Y = [1.0, 2.0, 3.0, 4.0]  # mean 2.5, sum of squared deviations 5


@pytest.mark.parametrize("yhat, expected", [
    (Y, 1.0),
    ([2.5] * 4, 0.0),  # the mean: error as large as the variance
    ([1.0, 2.0, 3.0, 5.0], 1 - 1 / 5),  # one error of 1
    ([2.0, 3.0, 4.0, 5.0], 1 - 4 / 5),  # offset by 1 everywhere
    ([4.0, 3.0, 2.0, 1.0], 1 - 20 / 5),  # reversed: 9+1+1+9 = 20
])
def test_r2_hand_cases(yhat, expected):
    assert r2(Y, yhat) == pytest.approx(expected)
    assert relative_mse(Y, yhat) == pytest.approx(1 - expected)


def test_r2_corners_and_mean():
    y = np.array([Y, Y, Y, Y], float).T
    yhat = np.array([Y, [2.5] * 4, [1, 2, 3, 5], [2, 3, 4, 5]], float).T
    assert r2_corners(y, yhat) == pytest.approx([1.0, 0.0, 0.8, 0.2])
    assert r2_mean(y, yhat) == pytest.approx(0.5)


def test_r2_refuses_bad_input():
    with pytest.raises(HilError):
        r2([1.0, 1.0, 1.0], [1.0, 2.0, 3.0])  # constant truth: undefined
    with pytest.raises(HilError):
        r2([1.0, 2.0], [1.0, 2.0, 3.0])


def test_weighted_cost_eq14():
    costs = {"body_vel": 0.2, "tire_force_sweep": 0.4}
    assert weighted_cost(costs, {"body_vel": 1.0, "tire_force_sweep": 0.5}) == pytest.approx(1.0)
    with pytest.raises(HilError):
        weighted_cost(costs, {"wheel_vel": 1.0})
