"""Robust loss and motion prior."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from wildmotion.estimation.costs import robust_loss, third_difference


def test_robust_loss_pieces():
    e = np.array([0.0, 1.0, 3.0, 5.0, 10.0, 15.0, 20.0, 50.0])
    rho = robust_loss(e**2)
    expected = [0.0, 0.5, 4.5, 3 * 5 - 4.5, 30 - 4.5, 25.5 + 15 * (1 - 0.25), 40.5, 40.5]
    np.testing.assert_allclose(rho, expected, atol=1e-12)


def test_robust_loss_is_continuously_differentiable():
    for t in (3.0, 10.0, 20.0):
        lo, hi = t - 1e-7, t + 1e-7
        d_lo = (robust_loss((lo + 1e-9) ** 2) - robust_loss(lo**2)) / 1e-9
        d_hi = (robust_loss((hi + 1e-9) ** 2) - robust_loss(hi**2)) / 1e-9
        assert d_lo == pytest.approx(d_hi, abs=1e-4)
        assert robust_loss(lo**2) == pytest.approx(robust_loss(hi**2), abs=1e-5)


def test_robust_loss_numpy_and_casadi_agree():
    x = ca.SX.sym("x")
    f = ca.Function("f", [x], [robust_loss(x)])
    g = ca.Function("g", [x], [ca.gradient(robust_loss(x), x)])
    for e2 in (0.0, 0.3, 8.0, 30.0, 150.0, 399.0, 1e4):
        assert float(f(e2)) == pytest.approx(float(robust_loss(np.float64(e2))), abs=1e-12)
        assert np.isfinite(float(g(e2)))


def test_third_difference_of_cubic_is_constant():
    fps = 100.0
    t = np.arange(10) / fps
    q = np.stack([2.0 * t**3 - t + 1.0, t**2])
    acc = third_difference(q, fps)
    # q''' = 12 for 2 t^3; a_k = q''' * h, i.e. the change of acceleration per frame
    np.testing.assert_allclose(acc[0], 12.0 / fps, rtol=1e-9)
    np.testing.assert_allclose(acc[1], 0.0, atol=1e-9)
    assert acc.shape == (2, 7)
    with pytest.raises(ValueError, match="at least 4 frames"):
        third_difference(q[:, :3], fps)
