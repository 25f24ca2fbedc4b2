"""Cost terms of the trajectory optimisation, each usable with numpy and CasADi."""

from __future__ import annotations

from typing import Any

import casadi as ca
import numpy as np


def robust_loss(e2: Any, a: float = 3.0, b: float = 10.0, c: float = 20.0) -> Any:
    """Redescending robust loss of a squared, sigma-normalised residual ``e2 = (|r| / sigma)^2``.

    Piecewise and continuously differentiable in ``e = sqrt(e2)``:

    - ``e <= a``: ``e^2 / 2`` (Gaussian inliers),
    - ``a < e <= b``: ``a e - a^2 / 2`` (linear, as Huber),
    - ``b < e <= c``: ``a b - a^2/2 + a (c - b)/2 (1 - ((c - e)/(c - b))^2)`` (tapering),
    - ``e > c``: constant ``a b - a^2/2 + a (c - b)/2`` (gross outliers have no influence).

    This is the piecewise form of the reference's logistic-blended loss (thresholds in sigma,
    defaults 3, 10, 20); it is exactly quadratic near zero, so it has no kink there. The loss is
    applied to the Euclidean pixel residual of a detection, not to u and v separately.
    """
    symbolic = isinstance(e2, ca.SX | ca.MX)
    sqrt = ca.sqrt if symbolic else np.sqrt
    where = ca.if_else if symbolic else np.where
    e = sqrt(where(e2 > a * a, e2, a * a))  # only used where e > a: no kink, no NaN gradient
    plateau = a * b - a * a / 2
    taper = plateau + a * (c - b) / 2 * (1 - ((c - e) / (c - b)) ** 2)
    outer = where(e <= b, a * e - a * a / 2, where(e <= c, taper, plateau + a * (c - b) / 2))
    return where(e2 <= a * a, e2 / 2, outer)


def third_difference(q: Any, fps: Any) -> Any:
    """Per-frame change of acceleration ``(q_k - 3 q_{k-1} + 3 q_{k-2} - q_{k-3}) fps^2``.

    With implicit-Euler integration of a constant-acceleration model (the reference's motion
    model), this is the process noise ``a_k`` of ``qdd_k = qdd_{k-1} + a_k``. ``q`` has frames
    along its last axis (CasADi: columns); returns ``n_frames - 3`` columns.
    """
    n = q.shape[1]
    if n < 4:
        raise ValueError("the constant-acceleration prior needs at least 4 frames")
    return (q[:, 3:] - 3 * q[:, 2 : n - 1] + 3 * q[:, 1 : n - 2] - q[:, : n - 3]) * fps**2
