"""Per-frame uncertainty of a fit: a Laplace approximation at the optimum, calibrated.

What is computed
    For the FTE and the K-FTE, the standard deviation of every coordinate ``q`` (and so of
    every joint angle), every marker and foot position and, for the K-FTE, every joint torque
    and GRF component, per frame (:class:`Uncertainty`).

Why a Laplace approximation (and not a parametric bootstrap)
    The fit is one maximum a posteriori problem whose cost is, term by term, a negative
    log-likelihood (the reprojection term ``rho(|r|^2 / sigma^2)`` with ``rho(s) = s / 2`` for
    inliers) plus negative log-priors (motion, pose, torque, slack and GRF-rate penalties).
    Its curvature at the optimum is therefore the precision of a Gaussian approximation of the
    posterior, and it costs one factorisation of a matrix the solver already works with. A
    bootstrap over detection noise would refit the trial tens of times (a K-FTE fit is seconds
    to minutes), far beyond the budget of 30 % on top of the fit, and would only see the noise
    the bootstrap draws (not the prior's share of the uncertainty, which is what makes the GRF
    of several feet down indeterminate).

How
    1. The precision ``H`` is the Gauss-Newton Hessian of the cost at the solution: the
       reprojection term through each detection's robust weight (``rho'``; detections in the
       loss's flat part carry no information, the tapering part none of its negative
       curvature), the quadratic priors exactly, and for the K-FTE ``2 J^T W J`` of the
       torque and slack penalties (``J`` the Jacobian of the inverse dynamics in the three
       frames' coordinates and the GRF) and the GRF-rate penalty. Positive semidefinite by
       construction, it is the Hessian of the Lagrangian without the constraint curvature.
    2. Fixed variables (GRF outside the contact windows, held frames) have no variance.
    3. Bounds and constraints (joint limits, the GRF's ``Fz >= 0``, the friction pyramid as a
       two-sided bound on each horizontal component, the foot on the ground, no slip):
       restricting ``H`` to the tangent space of the active ones would give them zero
       variance, which is wrong for a posterior cut by a bound. Along each constraint's
       gradient ``a`` the posterior is a Gaussian of variance ``s^2 = a^T Sigma a`` cut to
       the constraint's interval, tilted by its multiplier ``lambda`` (the slope of the log
       density at a bound that holds the estimate): ``exp(lambda t - t^2 / (2 s^2))`` on
       ``lo <= t <= hi``. Its second moment about the estimate (:func:`truncated_moment`: a
       half-normal at a bound without force, an exponential of scale ``1 / lambda`` at one
       that holds it firmly, uniform between two close bounds, such as the pyramid's faces
       for feet that push against each other) becomes the variance along ``a``: ``H`` gets
       ``delta a a^T``, ``delta = 1 / m - 1 / s^2``. The reported sd is then a
       root-mean-square distance from the estimate; the +-1 and +-2 sd intervals of a
       one-sided posterior hold 68-76 % and 94-95 % of it.
    4. The GRF prior's own bounds (the sinusoidal prior's band around a profile regressed on
       other cheetahs) shape the estimate but are no measurement, and are left out: the sd
       of the GRF is what the detections, the equations of motion and the physical
       constraints determine. Counted as hard bounds, the band's edges claimed to know the
       GRF to a few newtons, and on the shared force plates held 16-21 % of the measured
       forces inside +-2 sd (now 53-67 %; ``benchmarks/uncertainty_calibration.py``).
    5. ``H`` is block tridiagonal in groups of three frames (the motion prior's third
       differences couple frames up to three apart, the dynamics three consecutive frames),
       so the covariance blocks of every group and of neighbouring groups come from one
       forward and one backward block recursion (selected inversion, :class:`BandedCovariance`):
       linear in the frames, no dense inverse.
    6. The delta method carries them to the markers, the feet, the torques and the GRF.

Calibration of the scale
    The keypoint sigmas of the model are assumptions; the detections' actual scatter is
    measured instead. Per keypoint, the median of the normalised squared residuals ``e^2``
    of the used detections (robust to the outliers the loss rejects) against its value
    under the model, ``2 ln 2 (1 - p / 2n)`` for a 2-D Gaussian residual, ``p`` the
    effective number of parameters ``tr(Sigma H_data)`` and ``n`` the detections, gives the
    keypoint's variance scale (:attr:`Uncertainty.noise_scale`; about 1 on the synthetic
    gallops, 7-13 on the shared DeepLabCut detections); the reprojection term is evaluated
    with ``sigma sqrt(scale)``. The motion and pose priors are scaled the same way by what
    the estimate shows of them (:func:`_prior_scale`, empirical Bayes: the prior's terms at
    the estimate against their expectation; 1.4-1.8 on the shared kinetic trials). The
    torque, slack and GRF-rate weights are taken as stated (the method's assumptions). The
    approximation sees only what the cost models: it does not know of errors of the camera
    calibration, the body model (masses, inertias) or the contact windows, which is why the
    K-FTE's GRF bands miss force plates that its estimate misses by more than the bands
    (see the benchmark's floor columns).
"""

from __future__ import annotations

import functools
import time
from dataclasses import dataclass, replace
from typing import Any

import casadi as ca
import numpy as np
import scipy.sparse as sp
from scipy.linalg import lapack
from scipy.sparse.linalg import spsolve
from scipy.special import erfcx
from threadpoolctl import ThreadpoolController

from wildmotion.estimation.fte import (
    FteOptions,
    Optimum,
    cached_reprojection_hessian,
    prior_cost,
    prior_hessian,
    prior_parameters,
    reprojection_parameters,
)
from wildmotion.estimation.kfte import (
    KfteLayout,
    KfteOptions,
    _fixed_parameters,
    dynamics_jacobian_kernel,
    frame_dynamics_inputs,
    kfte_layout,
    track_rotation,
)
from wildmotion.estimation.nlp import cached_function
from wildmotion.estimation.priors import GrfQuadratic
from wildmotion.model.cameras import CameraRig
from wildmotion.model.skeleton import SegmentParameters, Skeleton
from wildmotion.skeleton.kinematics import foot_positions, kinematic_functions

#: Frames per group of the block tridiagonal precision: the motion prior's third differences
#: couple coordinates of frames up to three apart, so groups of three frames couple only
#: their neighbours.
FRAMES_PER_GROUP = 3

#: Detections of a keypoint below which its noise scale is the trial's (all keypoints).
MIN_KEYPOINT_DETECTIONS = 20


@functools.cache
def _blas_controller() -> ThreadpoolController:
    """The process's thread pools, found once (a search costs milliseconds)."""
    return ThreadpoolController()


def _one_blas_thread() -> Any:
    """A context in which BLAS runs on one thread: its blocks are small, threads only contend."""
    return _blas_controller().limit(limits=1, user_api="blas")


@dataclass
class Uncertainty:
    """Standard deviations of a fit's variables, per frame (same units as the variables).

    Attributes
    ----------
    q_sd : numpy.ndarray
        ``(N, n_dof)`` (m for the base position, rad for the angles).
    position_sd : numpy.ndarray
        ``(N, n_markers, 3)`` marker positions (m).
    foot_position_sd : numpy.ndarray
        ``(N, n_feet, 3)`` the feet's contact points (m).
    torque_sd : numpy.ndarray or None
        ``(N, n_joint_angles)`` joint torques (N m), NaN at the end frames; K-FTE only.
    grf_sd : numpy.ndarray or None
        ``(N, n_feet, 3)`` GRF in world axes (N), NaN at the end frames; K-FTE only.
    grf_total_sd : numpy.ndarray or None
        ``(N, 3)`` the feet's summed GRF (N): with several feet down, smaller than the feet's
        own sd together where only the split between them is uncertain; K-FTE only.
    noise_scale : numpy.ndarray
        ``(n_markers,)`` variance of the detections' residuals over the model's (the
        calibration of the reprojection term's sigma; 1 where the model's sigma holds).
    prior_scale : dict of str to float
        Variance scale of the ``motion`` and ``pose`` priors found at the estimate (their
        calibration, :func:`_prior_scale`; 1 where the prior holds).
    effective_parameters : float
        ``tr(Sigma H_data)``: how many of the variables the detections determine.
    active_constraints : int
        Bounds and constraints whose truncation entered the covariance.
    time_s : float
        Wall time of the computation.
    """

    q_sd: np.ndarray
    position_sd: np.ndarray
    foot_position_sd: np.ndarray
    torque_sd: np.ndarray | None
    grf_sd: np.ndarray | None
    grf_total_sd: np.ndarray | None
    noise_scale: np.ndarray
    prior_scale: dict[str, float]
    effective_parameters: float
    active_constraints: int
    time_s: float

    def summary(self) -> dict[str, Any]:
        """What the estimate's ``uncertainty`` attribute records (plain numbers)."""
        return {
            "method": "laplace",
            "detection_noise_scale_median": float(np.median(self.noise_scale)),
            "detection_noise_scale": [float(v) for v in self.noise_scale],
            "prior_scale": {k: float(v) for k, v in self.prior_scale.items()},
            "effective_parameters": float(self.effective_parameters),
            "active_constraints": int(self.active_constraints),
            "time_s": float(self.time_s),
        }


def truncated_second_moment(x: np.ndarray) -> np.ndarray:
    """Second moment about 0 of ``exp(-x u - u^2 / 2)`` on ``u >= 0``, normalised (closed form).

    ``1 + x^2 - x r(x)`` with ``r`` the inverse Mills ratio of the standard normal at ``x``
    (``sqrt(2 / pi) / erfcx(x / sqrt(2))``): 1 at ``x = 0`` (a half-normal), ``2 / x^2`` for
    large ``x`` (an exponential of rate ``x``). The one-sided case of
    :func:`truncated_moment`, which tests compare with it.

    Parameters
    ----------
    x : numpy.ndarray
        ``|lambda| s`` (>= 0): the bound's multiplier times the sd along its gradient.

    Returns
    -------
    numpy.ndarray
        The moment, in ``(0, 1]``.
    """
    x = np.abs(np.asarray(x, dtype=float))
    large = x > 50.0
    xs = np.where(large, 1.0, x)
    mills = np.sqrt(2.0 / np.pi) / erfcx(xs / np.sqrt(2.0))
    small_value = 1.0 + xs * xs - xs * mills
    xl = np.where(large, x, 1.0)
    large_value = 2.0 / xl**2 - 10.0 / xl**4  # asymptotic series of the same expression
    return np.clip(np.where(large, large_value, small_value), 1e-300, 1.0)


#: Points of the quadrature of :func:`truncated_moment`, and how far (in log density) it
#: reaches from the density's highest point.
_QUADRATURE_POINTS = 801
_QUADRATURE_REACH = 40.0

#: Distance (in sd) of both bounds from the tilted Gaussian's mean beyond which
#: :func:`truncated_moment` is the Gaussian's own (the mass cut off is below 1e-15).
_UNCUT_SD = 8.0


def truncated_moment(lam: np.ndarray, s2: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Second moment about 0 of ``exp(lam t - t^2 / (2 s2))`` on ``lo <= t <= hi``.

    The posterior along one constraint (or bound) of the Laplace approximation: ``t`` the
    change of the constrained value from the estimate, ``s2`` its variance without the
    constraint, ``lam`` the constraint's multiplier (IPOPT's sign: positive where the
    upper bound holds it), ``[lo, hi]`` (``lo <= 0 <= hi``, infinite for none) where the
    constraint lets it go. Gaussian (``s2``) far from both bounds, half-normal at a bound
    without force, exponential at a bound that holds it firmly, uniform between two close
    bounds. Computed by quadrature over the part of the interval within
    ``_QUADRATURE_REACH`` of the log density's maximum (vectorised over the arguments);
    ``s2 + mu^2`` (``mu = lam s2``) where both bounds are ``_UNCUT_SD`` sd or more from
    ``mu``.

    Returns
    -------
    numpy.ndarray
        ``E[t^2]``.
    """
    arrays = np.broadcast_arrays(*(np.asarray(v, dtype=float) for v in (lam, s2, lo, hi)))
    lam, s2, lo, hi = (a.ravel() for a in arrays)
    s2 = np.maximum(s2, 1e-300)
    mu = lam * s2
    out = s2 + mu**2
    cut = np.minimum(mu - lo, hi - mu) < _UNCUT_SD * np.sqrt(s2)
    if np.any(cut):
        out[cut] = _quadrature_moment(mu[cut], s2[cut], lo[cut], hi[cut])
    return out.reshape(arrays[0].shape)


def _quadrature_moment(
    mu: np.ndarray, s2: np.ndarray, lo: np.ndarray, hi: np.ndarray
) -> np.ndarray:
    """:func:`truncated_moment` by Simpson's rule, for 1-D arrays (``mu = lam s2``)."""
    top = np.clip(mu, lo, hi)  # the density's highest point in the interval
    slope = np.abs(mu - top) / s2
    reach = 2 * _QUADRATURE_REACH / (slope + np.sqrt(slope**2 + 2 * _QUADRATURE_REACH / s2))
    left = np.maximum(lo, top - reach)
    right = np.minimum(hi, top + reach)
    grid = np.linspace(0.0, 1.0, _QUADRATURE_POINTS)
    t = left[..., None] + (right - left)[..., None] * grid
    log_p = -((t - mu[..., None]) ** 2) / (2 * s2[..., None])
    simpson = np.where(np.arange(_QUADRATURE_POINTS) % 2 == 1, 4.0, 2.0)
    simpson[[0, -1]] = 1.0  # Simpson's rule: the density is largest at a bound, if cut
    weight = simpson * np.exp(log_p - log_p.max(axis=-1, keepdims=True))
    moment = np.sum(weight * t**2, axis=-1) / np.sum(weight, axis=-1)
    return np.where(right > left, moment, 0.0)


class BandedCovariance:
    """Covariance blocks of a Gaussian with a block tridiagonal precision (selected inversion).

    Parameters
    ----------
    precision : scipy.sparse.spmatrix
        ``(n, n)`` symmetric positive semidefinite precision over all variables.
    group : numpy.ndarray
        ``(n,)`` group of every variable; the precision may couple only equal or
        neighbouring groups.
    free : numpy.ndarray
        ``(n,)`` bool, False for fixed variables (no variance).

    Raises
    ------
    ValueError
        If the precision couples groups further apart.
    """

    def __init__(self, precision: sp.spmatrix, group: np.ndarray, free: np.ndarray) -> None:
        group = np.asarray(group, dtype=np.int64)
        free_index = np.flatnonzero(free)
        order = free_index[np.argsort(group[free_index], kind="stable")]
        _, starts, sizes = np.unique(group[order], return_index=True, return_counts=True)
        self.slot = np.full(group.size, -1, dtype=np.int64)  # group number of each free variable
        self.place = np.full(group.size, -1, dtype=np.int64)  # its position within the group
        self.slot[order] = np.repeat(np.arange(sizes.size), sizes)
        self.place[order] = np.arange(order.size) - np.repeat(starts, sizes)
        h = sp.csr_matrix(precision)
        h.sum_duplicates()  # a no-op on the sums of sparse matrices that build it
        h = h.tocoo()
        sr, sc = self.slot[h.row], self.slot[h.col]
        keep = (sr >= 0) & (sc >= 0)
        if np.any(np.abs(sr - sc)[keep] > 1):
            raise ValueError("the precision couples variables of groups more than one apart")
        sr, sc, values = sr[keep], sc[keep], h.data[keep]
        pr, pc = self.place[h.row[keep]], self.place[h.col[keep]]
        # the blocks, each in the corner of a block of the largest size (zeros elsewhere), the
        # diagonal ones then those below them in one array (and a last zero for fixed ones)
        self._width = width = int(sizes.max(initial=0))
        self._groups = n_groups = sizes.size
        n_blocks = max(2 * n_groups - 1, 0)
        store = np.zeros(n_blocks * width * width + 1)
        store[self._flat(sr, sc, pr, pc)] = values
        blocks = store[:-1].reshape(n_blocks, width, width)
        diag, low = blocks[:n_groups], blocks[n_groups:]
        inv_diag, inv_low = _selected_inverse(
            [diag[g, :m, :m] for g, m in enumerate(sizes)],
            [low[g, : sizes[g + 1], : sizes[g]] for g in range(n_groups - 1)],
        )
        for g, block in enumerate(inv_diag):
            diag[g, : sizes[g], : sizes[g]] = block
        for g, block in enumerate(inv_low):
            low[g, : sizes[g + 1], : sizes[g]] = block
        self._store, self._zero = store, store.size - 1  # diag and low are views of it

    def _flat(self, sr: np.ndarray, sc: np.ndarray, pr: np.ndarray, pc: np.ndarray) -> np.ndarray:
        """Where entry (row group ``sr``, place ``pr``; column ``sc``, ``pc``) is stored.

        Groups at most one apart: the diagonal block, the block below it (the upper one as
        its transpose).
        """
        w, n_groups = self._width, self._groups
        diag = (sr * w + pr) * w + pc
        below = (n_groups + sc) * w * w + pr * w + pc
        above = (n_groups + sr) * w * w + pc * w + pr
        return np.where(sr == sc, diag, np.where(sr > sc, below, above))

    def entries(self, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
        """``Sigma[rows, cols]`` element by element (variables at most one group apart).

        ``rows`` and ``cols`` broadcast together; fixed variables give 0.
        """
        rows, cols = np.asarray(rows, np.int64), np.asarray(cols, np.int64)
        sr, sc = self.slot[rows], self.slot[cols]
        ok = (sr >= 0) & (sc >= 0)
        if np.any(np.abs(sr - sc)[ok] > 1):
            raise ValueError("covariance asked of variables more than one group apart")
        flat = self._flat(sr, sc, self.place[rows], self.place[cols])
        return self._store[np.where(ok, flat, self._zero)]

    def blocks(self, index: np.ndarray) -> np.ndarray:
        """``(K, m, m)`` covariances of the variables ``index[:, k]`` (``index`` ``(m, K)``)."""
        columns = np.asarray(index, dtype=np.int64).T
        return self.entries(columns[:, :, None], columns[:, None, :])

    def block(self, index: np.ndarray) -> np.ndarray:
        """Covariance of the variables ``index`` (within two neighbouring groups; fixed: 0)."""
        return self.blocks(np.asarray(index).ravel()[:, None])[0]

    def trace_product(self, matrix: sp.spmatrix) -> float:
        """``tr(Sigma M)`` for a symmetric ``M`` coupling only neighbouring groups."""
        m = sp.coo_matrix(matrix)
        m.sum_duplicates()
        return float(np.sum(m.data * self.entries(m.row, m.col)))

    def variance(self) -> np.ndarray:
        """``(n,)`` marginal variances (0 for fixed variables)."""
        index = np.arange(self.slot.size)
        return self.entries(index, index)


def _inverse_psd(matrix: np.ndarray) -> np.ndarray:
    """Inverse of a symmetric matrix, eigenvalues below ``1e-12`` of the largest clipped.

    By Cholesky where the matrix is well conditioned (the usual case; its lower triangle
    read), else through the eigenvalues of its symmetric part.
    """
    factor, info = lapack.dpotrf(matrix, lower=True, clean=True)
    diag = np.abs(np.diag(factor))
    if info == 0 and diag.min(initial=1.0) > 1e-6 * diag.max(initial=1.0):
        lower, info = lapack.dpotri(factor, lower=True)  # the upper triangle stays zero
        if info == 0:
            inverse = lower + lower.T
            np.fill_diagonal(inverse, np.diag(lower))
            return inverse
    vals, vecs = np.linalg.eigh((matrix + matrix.T) / 2)
    floor = max(float(vals.max(initial=0.0)), 1e-300) * 1e-12
    return (vecs / np.maximum(vals, floor)) @ vecs.T


def _selected_inverse(
    diag: list[np.ndarray], low: list[np.ndarray]
) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Diagonal and first sub-diagonal blocks of the inverse of a block tridiagonal matrix.

    ``diag[i]`` are the diagonal blocks, ``low[i]`` the block below ``diag[i]``
    (``A[i+1, i]``). Forward: ``S_0 = D_0``, ``S_i = D_i - G_{i-1} L_{i-1}^T`` with ``G_i =
    L_i S_i^-1``; backward: ``X_{i+1,i} = -X_{i+1,i+1} G_i``, ``X_ii = S_i^-1 - G_i^T
    X_{i+1,i}``.
    """
    n = len(diag)
    if n == 0:
        return [], []
    s_inv: list[np.ndarray] = []
    gain: list[np.ndarray] = []
    schur = diag[0]
    for i in range(n):
        s_inv.append(_inverse_psd(schur))
        if i + 1 < n:
            gain.append(low[i] @ s_inv[i])
            schur = diag[i + 1] - gain[i] @ low[i].T
    out_diag: list[np.ndarray] = [np.empty(0)] * n
    out_low: list[np.ndarray] = [np.empty(0)] * (n - 1)
    out_diag[-1] = s_inv[-1]
    for i in range(n - 2, -1, -1):
        below = -out_diag[i + 1] @ gain[i]
        out_low[i] = below
        block = s_inv[i] - gain[i].T @ below
        out_diag[i] = (block + block.T) / 2
    return out_diag, out_low


class _Triplets:
    """Symmetric sparse matrix entries collected from blocks, summed on :meth:`matrix`."""

    def __init__(self, n: int) -> None:
        self.n = n
        self.rows: list[np.ndarray] = []
        self.cols: list[np.ndarray] = []
        self.vals: list[np.ndarray] = []

    def add_upper(self, values: np.ndarray, rows: np.ndarray, cols: np.ndarray) -> None:
        """Add upper-triangle entries (each off-diagonal one stands for both halves)."""
        r, c, v = (np.asarray(a).ravel("F") for a in (rows, cols, values))
        off = r != c
        self.rows += [r, c[off]]
        self.cols += [c, r[off]]
        self.vals += [v, v[off]]

    def add_dense(self, blocks: np.ndarray, index: np.ndarray) -> None:
        """Add ``blocks[k]`` (``(m, m)``) at the variables ``index[:, k]``, for every ``k``."""
        m = index.shape[0]
        r = np.repeat(index.T[:, :, None], m, axis=2)
        c = np.repeat(index.T[:, None, :], m, axis=1)
        self.rows.append(r.ravel())
        self.cols.append(c.ravel())
        self.vals.append(np.asarray(blocks).ravel())

    def matrix(self) -> sp.csr_matrix:
        """The summed ``(n, n)`` matrix."""
        if not self.rows:
            return sp.csr_matrix((self.n, self.n))
        return sp.coo_matrix(
            (np.concatenate(self.vals), (np.concatenate(self.rows), np.concatenate(self.cols))),
            shape=(self.n, self.n),
        ).tocsr()


def _jacobian_functions(skeleton: Skeleton) -> tuple[ca.Function, ca.Function]:
    """``(q, length, radius) -> d vec(points) / dq`` of the markers and of the feet."""

    def build() -> tuple[ca.Function, ca.Function]:
        kin = kinematic_functions(skeleton)
        out = []
        for name, fn in (("markers", kin.markers), ("feet", kin.feet)):
            q, length, radius = fn.sx_in()
            jac = ca.jacobian(ca.vec(fn(q, length, radius)), q)
            out.append(ca.Function(f"{name}_jacobian", [q, length, radius], [jac]))
        return out[0], out[1]

    return cached_function(("uncertainty_jacobians", skeleton.name), skeleton, build)


@dataclass(frozen=True)
class Constraints:
    """``K`` bounds or constraints of the NLP on ``m`` variables each, linearised at the solution.

    ``index`` ``(m, K)`` the variables each involves, ``gradient`` ``(K, m)`` its derivative
    in them, ``lam`` ``(K,)`` its multiplier (IPOPT's sign), ``lo`` and ``hi`` ``(K,)`` how
    far the constrained value may move down and up (``lo <= 0 <= hi``; infinite where
    unbounded). See :func:`_truncation`.
    """

    index: np.ndarray
    gradient: np.ndarray
    lam: np.ndarray
    lo: np.ndarray
    hi: np.ndarray

    @classmethod
    def from_bounds(
        cls,
        index: np.ndarray,
        gradient: np.ndarray,
        lam: np.ndarray,
        value: np.ndarray,
        lower: np.ndarray,
        upper: np.ndarray,
    ) -> Constraints:
        """Those of the constrained ``value`` ``(K,)`` with bounds ``lower``, ``upper``.

        Bounds at or beyond ``1e19`` in size are none; constraints with neither are left out.
        """
        value, lower, upper = (np.asarray(v, dtype=float).ravel() for v in (value, lower, upper))
        lo = np.where(lower > -1e19, np.minimum(lower - value, 0.0), -np.inf)
        hi = np.where(upper < 1e19, np.maximum(upper - value, 0.0), np.inf)
        keep = np.isfinite(lo) | np.isfinite(hi)
        lam = np.asarray(lam, dtype=float).ravel()
        return cls(index[:, keep], gradient[keep], lam[keep], lo[keep], hi[keep])


@dataclass
class _Prior:
    """A quadratic prior term ``sum e^2`` of the cost: its Hessian, value and term count."""

    name: str
    hessian: sp.csr_matrix
    cost: float
    terms: int


@dataclass
class _Problem:
    """The precision's pieces and the structure shared by the FTE and the K-FTE."""

    n: int
    q_index: np.ndarray  # (n_dof, N)
    group: np.ndarray
    free: np.ndarray
    rest: sp.csr_matrix  # the dynamics and GRF penalties (K-FTE): neither data nor priors
    constraints: list[Constraints]
    priors: list[_Prior]


def _reprojection_precision(
    skeleton: Skeleton,
    rig: CameraRig,
    values: dict[str, np.ndarray],
    q: np.ndarray,
    q_index: np.ndarray,
    n: int,
    thresholds: tuple[float, float, float],
    scale: np.ndarray,
) -> sp.csr_matrix:
    """Gauss-Newton precision ``(n, n)`` of the detections, weights over ``sqrt(scale)``."""
    n_frames = q.shape[0]
    n_mk = len(skeleton.markers)
    fn, r, c = cached_reprojection_hessian(skeleton, rig.models, thresholds, gauss_newton=True)
    weights = values["detection_weights"].reshape(n_frames, len(rig), n_mk)
    weights = (weights / np.sqrt(scale)[None, None, :]).reshape(1, -1)
    hess = np.asarray(
        fn.map(n_frames)(
            q.T,
            values["cameras"],
            values["detections"],
            weights,
            values["length"],
            values["radius"],
        )
    )  # (nnz, N)
    acc = _Triplets(n)
    acc.add_upper(hess, q_index[r, :], q_index[c, :])
    return acc.matrix()


def _residuals(
    rig: CameraRig, positions: np.ndarray, detections: np.ndarray, weights: np.ndarray
) -> np.ndarray:
    """Normalised squared residuals ``(N, C, M)`` of the used detections, NaN elsewhere."""
    projected = np.moveaxis(rig.project(positions), 0, 1)  # (N, C, M, 2)
    e2 = np.sum((projected - detections) ** 2, axis=-1) * weights**2
    return np.where((weights > 0) & np.isfinite(e2), e2, np.nan)


def _noise_scale(e2: np.ndarray, effective: float, outer: float) -> np.ndarray:
    """Per-marker variance scale of the detections from their median residual.

    ``e2`` ``(N, C, M)`` normalised squared residuals (NaN: unused); ``outer`` the robust
    loss's last threshold (beyond it a detection has no influence and is left out);
    ``effective`` the effective number of parameters. A 2-D Gaussian residual of unit
    variance has ``median(e2) = 2 ln 2``, shrunk by ``1 - p / 2n`` by the fit.
    """
    used = np.isfinite(e2) & (e2 <= outer**2)
    n_used = int(used.sum())
    if n_used == 0:
        return np.ones(e2.shape[-1])
    shrink = max(1.0 - effective / (2.0 * n_used), 0.05)
    expected = 2.0 * np.log(2.0) * shrink
    overall = float(np.median(e2[used])) / expected
    out = np.full(e2.shape[-1], overall)
    for m in range(e2.shape[-1]):
        values = e2[..., m][used[..., m]]
        if values.size >= MIN_KEYPOINT_DETECTIONS:
            out[m] = float(np.median(values)) / expected
    return np.clip(out, 1e-6, None)


def _covariance(
    problem: _Problem,
    data: sp.csr_matrix,
    prior_scale: dict[str, float],
    extra: sp.csr_matrix | None = None,
) -> BandedCovariance:
    precision = problem.rest + data
    for prior in problem.priors:
        precision = precision + prior.hessian / prior_scale.get(prior.name, 1.0)
    if extra is not None:
        precision = precision + extra
    return BandedCovariance(precision, problem.group, problem.free)


def _prior_scale(cov: BandedCovariance, priors: list[_Prior]) -> dict[str, float]:
    """Variance scale of each prior from its terms at the estimate (empirical Bayes).

    A prior ``sum e^2`` says ``e ~ N(0, 1/2)``; at the estimate its ``n`` terms keep
    ``(n - p) / 2`` on average, ``p = tr(Sigma H_prior)`` the dimensions it determines. The
    scale ``2 cost / (n - p)`` is above 1 where the motion is rougher (or the pose further
    from the model's zero pose) than the prior allows: its precision is divided by it. A
    prior is never made stronger than stated (the scale is at least 1): a motion smoother
    than the prior allows is no draw from it (a gallop is a smooth, structured path), and
    tightening the prior on it narrowed the bands of the synthetic gallops below their
    errors (freeform K-FTE joint angles: 58/86 % inside +-1/+-2 sd became 49/78 %).
    """
    out = {}
    for prior in priors:
        if prior.terms == 0:
            continue
        determined = cov.trace_product(prior.hessian)
        dof = max(prior.terms - determined, 0.05 * prior.terms)
        out[prior.name] = float(np.clip(2.0 * prior.cost / dof, 1.0, 1e2))
    return out


def _truncation(
    cov: BandedCovariance, constraints: list[Constraints], n: int
) -> tuple[sp.csr_matrix, int]:
    """The rank-one precisions ``delta a a^T`` of the bounds and constraints.

    Along each constraint's gradient ``a`` the Gaussian of variance ``s^2 = a^T Sigma a`` is
    cut to the constraint's interval and tilted by its multiplier; ``delta = 1 / m - 1 / s^2``
    with ``m`` the cut posterior's second moment about the estimate
    (:func:`truncated_moment`), so that ``m`` is the variance along ``a`` (exactly so for
    one constraint; several are added independently). Constraints that cut nothing
    (``m >= s^2``) are left out. Returns the matrix and how many entered it.
    """
    acc = _Triplets(n)
    count = 0
    for batch in constraints:
        gradient = batch.gradient
        s2 = np.einsum("ki,kij,kj->k", gradient, cov.blocks(batch.index), gradient)
        ok = s2 > 0
        s2_ok = np.where(ok, s2, 1.0)
        moment = truncated_moment(batch.lam, s2_ok, batch.lo, batch.hi)
        delta = np.where(ok & (moment > 0), 1.0 / np.maximum(moment, 1e-300) - 1.0 / s2_ok, 0.0)
        cut = delta > 1e-6 / s2_ok
        outer = gradient[cut, :, None] * gradient[cut, None, :]
        acc.add_dense(delta[cut, None, None] * outer, batch.index[:, cut])
        count += int(cut.sum())
    return acc.matrix(), count


def _bound_constraints(
    optimum: Optimum | None, free: np.ndarray, x: np.ndarray
) -> list[Constraints]:
    """The free variables' finite bounds (``1e20`` and beyond: none) as constraints."""
    if optimum is None:
        return []
    index = np.flatnonzero(free)
    return [
        Constraints.from_bounds(
            index[None, :],
            np.ones((index.size, 1)),
            optimum.lam_x[index],
            x[index],
            optimum.lbx[index],
            optimum.ubx[index],
        )
    ]


def _solve(
    problem: _Problem,
    skeleton: Skeleton,
    rig: CameraRig,
    values: dict[str, np.ndarray],
    q: np.ndarray,
    positions: np.ndarray,
    detections: np.ndarray,
    thresholds: tuple[float, float, float],
) -> tuple[BandedCovariance, np.ndarray, dict[str, float], float, int]:
    """Calibrated, truncated covariance.

    Returns it, the noise scale, the prior scales, ``p`` and the constraints that cut it.
    """
    n_mk = len(skeleton.markers)
    weights = values["detection_weights"].reshape(q.shape[0], len(rig), n_mk)
    e2 = _residuals(rig, positions, detections, weights)
    ones = np.ones(n_mk)
    args = (skeleton, rig, values, q, problem.q_index, problem.n, thresholds)
    data = _reprojection_precision(*args, ones)
    cov = _covariance(problem, data, {})
    scale = _noise_scale(e2, cov.trace_product(data), thresholds[2])
    data = _reprojection_precision(*args, scale)
    cov = _covariance(problem, data, {})
    prior_scale = _prior_scale(cov, problem.priors)
    if any(v != 1.0 for v in prior_scale.values()):  # else the covariance is the same
        cov = _covariance(problem, data, prior_scale)
    truncation, count = _truncation(cov, problem.constraints, problem.n)
    if count:
        cov = _covariance(problem, data, prior_scale, truncation)
    return cov, scale, prior_scale, cov.trace_product(data), count


def _point_jacobians(jac_fn: ca.Function, q: np.ndarray, params: SegmentParameters) -> np.ndarray:
    """``(N, 3 n_points, n_dof)`` Jacobians of the points of ``jac_fn`` at every frame."""
    n_frames, n_dof = q.shape
    jac = np.asarray(jac_fn.map(n_frames)(q.T, params.length, params.radius))
    return jac.reshape(jac.shape[0], n_dof, n_frames, order="F").transpose(2, 0, 1)


def _point_sd(jac: np.ndarray, cov: BandedCovariance, q_index: np.ndarray) -> np.ndarray:
    """``(N, n_points, 3)`` sd of points with Jacobians ``jac`` (delta method)."""
    out = np.sum((jac @ cov.blocks(q_index)) * jac, axis=-1)
    return np.sqrt(np.maximum(out, 0.0)).reshape(jac.shape[0], -1, 3)


def fte_uncertainty(
    skeleton: Skeleton,
    params: SegmentParameters,
    rig: CameraRig,
    detections: np.ndarray,
    likelihood: np.ndarray,
    fps: float,
    q: np.ndarray,
    positions: np.ndarray,
    options: FteOptions | None = None,
    optimum: Optimum | None = None,
) -> Uncertainty:
    """Per-frame sd of a kinematic FTE solution (see the module docstring).

    Parameters
    ----------
    skeleton, params, rig, detections, likelihood, fps, options
        As given to :func:`~wildmotion.estimation.fte.fit_fte`.
    q : numpy.ndarray
        ``(N, n_dof)`` the solution.
    positions : numpy.ndarray
        ``(N, n_markers, 3)`` its marker positions.
    optimum : Optimum, optional
        The solve's bounds and multipliers (:attr:`FteResult.optimum`); without them no
        variable is fixed and no bound truncates the posterior.

    Returns
    -------
    Uncertainty
        Without torques and GRF.
    """
    t0 = time.perf_counter()
    options = options or FteOptions()
    with _one_blas_thread():
        out = _fte_uncertainty(
            skeleton, params, rig, detections, likelihood, fps, q, positions, options, optimum
        )
    out.time_s = time.perf_counter() - t0
    return out


def _fte_uncertainty(
    skeleton: Skeleton,
    params: SegmentParameters,
    rig: CameraRig,
    detections: np.ndarray,
    likelihood: np.ndarray,
    fps: float,
    q: np.ndarray,
    positions: np.ndarray,
    options: FteOptions,
    optimum: Optimum | None,
) -> Uncertainty:
    n_frames, n_dof = q.shape
    n = n_frames * n_dof
    q_index = np.arange(n).reshape(n_frames, n_dof).T
    free = np.ones(n, dtype=bool) if optimum is None else optimum.lbx < optimum.ubx
    priors = _priors(prior_parameters(skeleton, options, fps), fps, q, n)
    group = np.repeat(np.arange(n_frames) // FRAMES_PER_GROUP, n_dof)
    constraints = _bound_constraints(optimum, free, q.ravel())
    problem = _Problem(n, q_index, group, free, sp.csr_matrix((n, n)), constraints, priors)
    values = reprojection_parameters(skeleton, params, rig, detections, likelihood, options)
    cov, scale, prior_scale, effective, count = _solve(
        problem, skeleton, rig, values, q, positions, detections, options.loss_thresholds
    )
    markers, feet = _jacobian_functions(skeleton)
    q_sd = np.sqrt(cov.variance()[q_index.T])
    return Uncertainty(
        q_sd=q_sd,
        position_sd=_point_sd(_point_jacobians(markers, q, params), cov, q_index),
        foot_position_sd=_point_sd(_point_jacobians(feet, q, params), cov, q_index),
        torque_sd=None,
        grf_sd=None,
        grf_total_sd=None,
        noise_scale=scale,
        prior_scale=prior_scale,
        effective_parameters=effective,
        active_constraints=count,
        time_s=0.0,
    )


def _priors(prior: dict[str, Any], fps: float, q: np.ndarray, n: int) -> list[_Prior]:
    """The motion and the pose prior over ``vec(Q)`` (the first variables) at ``q``.

    ``prior`` holds the weights ``motion_prior`` and ``pose_prior`` of
    :func:`~wildmotion.estimation.fte.prior_parameters`; each prior's Hessian is
    :func:`~wildmotion.estimation.fte.prior_hessian` with the other's weights 0, its value
    :func:`~wildmotion.estimation.fte.prior_cost`'s.
    """
    n_frames, n_dof = q.shape
    fn, r, c = prior_hessian(n_dof, n_frames)
    motion_w = np.asarray(prior["motion_prior"], dtype=float).ravel()
    pose_w = np.asarray(prior["pose_prior"], dtype=float).ravel()
    zero = np.zeros(n_dof)
    out = []
    for name, (mw, pw) in (("motion", (motion_w, zero)), ("pose", (zero, pose_w))):
        vals = np.asarray(fn(q.T, mw, pw, fps)).ravel()
        acc = _Triplets(n)
        acc.add_upper(vals, r, c)
        cost = float(prior_cost(q.T, mw, pw, fps))
        weights = mw if name == "motion" else pw
        frames = n_frames - 3 if name == "motion" else n_frames
        out.append(_Prior(name, acc.matrix(), cost, int(np.count_nonzero(weights)) * frames))
    return out


def _physical_grf_bounds(
    optimum: Optimum, free: np.ndarray, f_index: np.ndarray, contact: np.ndarray
) -> tuple[np.ndarray, Optimum]:
    """The GRF's free variables and bounds without the GRF prior's own.

    A prior's band (the sinusoidal prior's +-20 % around a profile from other animals) shapes
    the estimate but is no measurement: the sd describes what the detections, the equations
    of motion and the physical constraints determine. So each foot's GRF is free in its
    contact windows, its vertical force bounded by 0 (with its multiplier where that was the
    solve's bound), the horizontal ones only by the friction pyramid.
    """
    free = free.copy()
    down = np.repeat(np.asarray(contact, dtype=bool)[1:-1], 3, axis=1).T  # (3 nf, inner)
    free[f_index] = down
    lbx, ubx = optimum.lbx.copy(), optimum.ubx.copy()
    lam_x = optimum.lam_x.copy()
    vertical = f_index[2::3].ravel()
    at_zero = lbx[vertical] <= 0
    lam_x[f_index.ravel()] = 0.0
    lam_x[vertical] = np.where(at_zero, np.minimum(optimum.lam_x[vertical], 0.0), 0.0)
    lbx[f_index.ravel()], ubx[f_index.ravel()] = -1e20, 1e20
    lbx[vertical] = 0.0
    return free, replace(optimum, lbx=lbx, ubx=ubx, lam_x=lam_x)


def _add_rate_precision(acc: _Triplets, f_index: np.ndarray, weight: float) -> None:
    """The GRF-rate penalty ``weight sum |f_k+1 - f_k|^2``: ``2 weight`` times its graph."""
    a, b = f_index[:, :-1], f_index[:, 1:]
    block = 2 * weight * np.array([[1.0, -1.0], [-1.0, 1.0]])
    pairs = np.stack([a.ravel(), b.ravel()])  # (2, pairs)
    acc.add_dense(np.broadcast_to(block, (pairs.shape[1], 2, 2)), pairs)


def _add_quadratic_precision(acc: _Triplets, f_index: np.ndarray, quadratic: GrfQuadratic) -> None:
    """A prior's quadratic GRF cost ``f^T Q f - 2 b^T f``: ``2 Q`` at the interior frames."""
    inner = f_index.shape[1]
    diag = quadratic.diag[1:-1].reshape(inner, -1).T  # (3 n_feet, inner), as f_index
    off = quadratic.off[1:-2].reshape(inner - 1, -1).T
    ii = f_index.ravel()
    acc.add_dense(2 * diag.ravel()[:, None, None], ii[None, :])
    a, b = f_index[:, :-1].ravel(), f_index[:, 1:].ravel()
    blocks = 2 * off.ravel()[:, None, None] * np.array([[0.0, 1.0], [1.0, 0.0]])
    acc.add_dense(blocks, np.stack([a, b]))


def _grf_prior(quadratic: GrfQuadratic, f_index: np.ndarray, f_block: np.ndarray, n: int) -> _Prior:
    """A prior's quadratic GRF cost as a :class:`_Prior`, so that its scale is calibrated too.

    ``f^T Q f - 2 b^T f`` is the Gaussian ``(f - m)^T Q (f - m)``, ``Q m = b``, less a
    constant; its value at the estimate ``f_block`` ``(3 n_feet, N - 2)`` and its terms (the
    forces it acts on) are those of the prior. A learned prior's weight chosen for the
    estimate's error, not as a variance, shows there as a scale above 1.
    """
    acc = _Triplets(n)
    _add_quadratic_precision(acc, f_index, quadratic)
    hessian = acc.matrix()
    inner = f_index.shape[1]
    linear = quadratic.linear[1:-1].reshape(inner, -1).T.ravel()
    index = f_index.ravel()
    support = np.flatnonzero(hessian.diagonal()[index] > 0)
    if support.size == 0:
        return _Prior("grf", hessian, 0.0, 0)
    sub = sp.csc_matrix(hessian[index[support]][:, index[support]]) / 2  # Q
    f = f_block.ravel()[support]
    mean = spsolve(sub, linear[support])
    value = float((f - mean) @ (sub @ (f - mean)))
    return _Prior("grf", hessian, value, int(support.size))


def _contact_constraint_terms(
    skeleton: Skeleton,
    layout: KfteLayout,
    optimum: Optimum,
    q: np.ndarray,
    grf_bw: np.ndarray,
    params: SegmentParameters,
    feet_jacobian: np.ndarray,
    fps: float,
    friction: float,
) -> list[Constraints]:
    """The K-FTE's constraints (:func:`kfte_layout`), linearised at the solution.

    The foot heights (a foot's z at one frame) and horizontal speeds (two frames) with their
    bounds; the friction pyramid as a two-sided bound on each horizontal GRF component of a
    foot (``|f_x| <= mu f_z``, track axes; its two faces' multipliers combined), so that a
    force the pyramid alone bounds (feet pushing against each other) is cut on both sides.
    ``grf_bw`` ``(N, n_feet, 3)`` in body weights and track axes; ``feet_jacobian`` ``(N, 3
    n_feet, n_dof)`` (:func:`_point_jacobians`).
    """
    if optimum.lbg is None or optimum.ubg is None:
        return []
    n_frames, n_dof = q.shape
    split = layout.constraints.split
    lam, lbg, ubg = (
        split(np.asarray(v, dtype=float)) for v in (optimum.lam_g, optimum.lbg, optimum.ubg)
    )
    q_index, f_index = layout.variables.indices("q"), layout.variables.indices("grf")
    feet = foot_positions(skeleton, q, params)  # (N, n_feet, 3)
    n_feet = feet.shape[1]
    jac = feet_jacobian.reshape(n_frames, n_feet, 3, n_dof).transpose(2, 1, 3, 0)
    # (axis, foot, dof, frame)
    out = [
        Constraints.from_bounds(
            np.tile(q_index, n_feet),
            jac[2].transpose(0, 2, 1).reshape(-1, n_dof),
            lam["foot_height"],
            feet[:, :, 2].T,
            lbg["foot_height"],
            ubg["foot_height"],
        )
    ]
    pairs = np.tile(np.vstack([q_index[:, :-1], q_index[:, 1:]]), n_feet)  # frames k, k + 1
    for axis, name in enumerate(("foot_speed_x", "foot_speed_y")):
        along = jac[axis].transpose(0, 2, 1)  # (foot, frame, dof)
        gradient = fps * np.concatenate([-along[:, :-1], along[:, 1:]], axis=2)
        speed = fps * np.diff(feet[:, :, axis], axis=0).T
        out.append(
            Constraints.from_bounds(
                pairs, gradient.reshape(-1, 2 * n_dof), lam[name], speed, lbg[name], ubg[name]
            )
        )
    faces = lam["friction"]  # (4, frames x feet): mu fz - fx, mu fz + fx, mu fz - fy, mu fz + fy
    frame, foot = np.divmod(np.arange(faces.shape[1]), n_feet)
    force = grf_bw[frame + 1, foot]  # (K, 3)
    for axis in (0, 1):
        # faces mu fz - f >= 0 (an upper bound of f) and mu fz + f >= 0 (a lower one)
        bound = friction * force[:, 2]
        out.append(
            Constraints.from_bounds(
                f_index[3 * foot + axis, frame][None, :],
                np.ones((frame.size, 1)),
                faces[2 * axis + 1] - faces[2 * axis],
                force[:, axis],
                -bound,
                bound,
            )
        )
    return out


def kfte_uncertainty(
    skeleton: Skeleton,
    params: SegmentParameters,
    rig: CameraRig,
    detections: np.ndarray,
    likelihood: np.ndarray,
    fps: float,
    q: np.ndarray,
    positions: np.ndarray,
    grf_bw: np.ndarray,
    contact: np.ndarray,
    heading: np.ndarray,
    body_weight: float,
    options: KfteOptions | None = None,
    optimum: Optimum | None = None,
    grf_quadratic: GrfQuadratic | None = None,
) -> Uncertainty:
    """Per-frame sd of a K-FTE solution, torques and GRF included (see the module docstring).

    Parameters
    ----------
    skeleton, params, rig, detections, likelihood, fps, options
        As given to :func:`~wildmotion.estimation.kfte.fit_kfte`.
    q, positions : numpy.ndarray
        ``(N, n_dof)`` the solution and ``(N, n_markers, 3)`` its markers.
    grf_bw : numpy.ndarray
        ``(N, n_feet, 3)`` its GRF in body weights and track axes (end frames unused).
    contact : numpy.ndarray
        ``(N, n_feet)`` where a foot may carry load (elsewhere its GRF is fixed at 0).
    heading : numpy.ndarray
        The track frame's running direction (:func:`~wildmotion.estimation.kfte.track_rotation`).
    body_weight : float
        N.
    optimum : Optimum, optional
        The solve's bounds and multipliers (:attr:`KfteResult.optimum`); without them the
        GRF outside contact is fixed and no bound or constraint truncates the posterior.
    grf_quadratic : GrfQuadratic, optional
        The GRF prior's quadratic cost of the trial (:attr:`KfteResult.grf_quadratic`).

    Returns
    -------
    Uncertainty
        Torque and GRF sd NaN at the two end frames.
    """
    t0 = time.perf_counter()
    options = options or KfteOptions()
    with _one_blas_thread():
        out = _kfte_uncertainty(
            skeleton,
            params,
            rig,
            (detections, likelihood, fps),
            (q, positions, grf_bw, contact, heading, body_weight),
            options,
            optimum,
            grf_quadratic,
        )
    out.time_s = time.perf_counter() - t0
    return out


def _kfte_uncertainty(
    skeleton: Skeleton,
    params: SegmentParameters,
    rig: CameraRig,
    inputs: tuple[np.ndarray, np.ndarray, float],
    solution: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, float],
    options: KfteOptions,
    optimum: Optimum | None,
    grf_quadratic: GrfQuadratic | None,
) -> Uncertainty:
    detections, likelihood, fps = inputs
    q, positions, grf_bw, contact, heading, body_weight = solution
    n_frames, n_dof = q.shape
    n_feet = len(skeleton.feet)
    inner = n_frames - 2
    layout = kfte_layout(skeleton, n_frames, rig.models)
    n = layout.variables.size
    q_index, f_index = layout.variables.indices("q"), layout.variables.indices("grf")
    fixed = _fixed_parameters(skeleton, params, rig, detections, likelihood, fps, heading, options)
    if optimum is None:
        free = np.ones(n, dtype=bool)
        down = np.repeat(np.asarray(contact, dtype=bool)[1:-1], 3, axis=1).T  # (3 nf, inner)
        free[f_index[~down]] = False
    else:
        free = optimum.lbx < optimum.ubx
    priors = _priors(fixed, fps, q, n)
    f_in = grf_bw[1:-1]
    dyn_jac = dynamics_jacobian_kernel(skeleton)
    tau, jac = dyn_jac.map(inner)(*frame_dynamics_inputs(q, f_in, params, fps, heading))
    nz = 3 * n_dof + 3 * n_feet
    jac = np.asarray(jac).reshape(n_dof, nz, inner, order="F").transpose(2, 0, 1)
    weights = np.r_[np.full(6, options.slack_weight), np.full(n_dof - 6, options.torque_weight)]
    z_index = np.vstack([q_index[:, :-2], q_index[:, 1:-1], q_index[:, 2:], f_index])
    acc = _Triplets(n)
    acc.add_dense(2 * (jac.transpose(0, 2, 1) * weights) @ jac, z_index)
    _add_rate_precision(acc, f_index, float(fixed["grf_rate_weight"]))
    if grf_quadratic is not None:
        priors.append(_grf_prior(grf_quadratic, f_index, f_in.reshape(inner, -1).T, n))
    rest = acc.matrix()
    frame_of = np.empty(n, dtype=np.int64)
    frame_of[q_index] = np.arange(n_frames)[None, :]
    frame_of[f_index] = np.arange(1, n_frames - 1)[None, :]
    x = layout.variables.pack({"q": q.T, "grf": f_in.reshape(inner, -1).T})
    if optimum is not None:
        free, optimum = _physical_grf_bounds(optimum, free, f_index, contact)
    constraints = _bound_constraints(optimum, free, x)
    markers, feet = _jacobian_functions(skeleton)
    feet_jacobian = _point_jacobians(feet, q, params)
    if optimum is not None:
        constraints += _contact_constraint_terms(
            skeleton,
            layout,
            optimum,
            q,
            grf_bw,
            params,
            feet_jacobian,
            fps,
            float(options.friction),
        )
    group = frame_of // FRAMES_PER_GROUP
    problem = _Problem(n, q_index, group, free, rest, constraints, priors)
    cov, scale, prior_scale, effective, count = _solve(
        problem, skeleton, rig, fixed, q, positions, detections, options.fte.loss_thresholds
    )
    variance = cov.variance()
    torque_sd = np.full((n_frames, n_dof - 6), np.nan)
    grf_sd = np.full((n_frames, n_feet, 3), np.nan)
    total_sd = np.full((n_frames, 3), np.nan)
    rot = track_rotation(np.asarray(heading, dtype=float))
    summed = np.tile(rot, (1, n_feet))  # world sum of the feet's track-frame forces
    j_tau = jac[:, 6:]
    torque_var = np.sum((j_tau @ cov.blocks(z_index)) * j_tau, axis=-1)
    torque_sd[1:-1] = np.sqrt(np.maximum(torque_var, 0))
    s_all = cov.blocks(f_index)  # (inner, 3 n_feet, 3 n_feet)
    for j in range(n_feet):
        s_f = s_all[:, 3 * j : 3 * j + 3, 3 * j : 3 * j + 3]
        grf_sd[1:-1, j] = np.sqrt(np.maximum(np.einsum("ab,kbc,ac->ka", rot, s_f, rot), 0))
    total_var = np.einsum("ab,kbc,ac->ka", summed, s_all, summed, optimize=True)
    total_sd[1:-1] = np.sqrt(np.maximum(total_var, 0))
    return Uncertainty(
        q_sd=np.sqrt(variance[q_index.T]),
        position_sd=_point_sd(_point_jacobians(markers, q, params), cov, q_index),
        foot_position_sd=_point_sd(feet_jacobian, cov, q_index),
        torque_sd=torque_sd * body_weight,
        grf_sd=grf_sd * body_weight,
        grf_total_sd=total_sd * body_weight,
        noise_scale=scale,
        prior_scale=prior_scale,
        effective_parameters=effective,
        active_constraints=count,
        time_s=0.0,
    )
