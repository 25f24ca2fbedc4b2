"""Kinematic full-trajectory estimation (FTE): one sparse NLP over the whole trajectory.

The decision variables are the generalised coordinates of the skeleton at every frame (floating
base plus relative joint angles, joint limits as bounds). The cost is a robust reprojection term
per camera and keypoint plus the constant-acceleration motion prior. Solvers are built once per
problem structure (skeleton, number of frames, camera models) and reused: camera parameters,
detections, weights, segment dimensions and the frame rate are NLP parameters.
"""

from __future__ import annotations

import logging
import time
from dataclasses import asdict, dataclass, field, replace
from typing import Any

import casadi as ca
import numpy as np

from wildmotion.errors import SolverError
from wildmotion.estimation.costs import robust_loss, third_difference
from wildmotion.estimation.hessian import (
    BlockHessianAssembler,
    block_indices,
    sparse_dm,
    triu_hessian_function,
)
from wildmotion.estimation.initialise import initial_coordinates, triangulate
from wildmotion.estimation.kernels import function_kernel, hessian_kernel, skeleton_key
from wildmotion.estimation.nlp import (
    BANDED_PIVOT_ORDER,
    Block,
    SolveStats,
    VectorLayout,
    cached_function,
    cached_solver,
    combined_stats,
    frame_map,
    ipopt_options,
    ipopt_solver,
)
from wildmotion.model.cameras import (
    N_CAMERA_PARAMS,
    CameraRig,
    normalised_to_pixels,
    project_xyz,
)
from wildmotion.model.detections import used_detections
from wildmotion.model.skeleton import SegmentParameters, Skeleton
from wildmotion.model.validation import (
    AT_LEAST_ONE,
    COUNT,
    FRACTION,
    NON_NEGATIVE,
    POSITIVE,
    check_fields,
    optional,
)
from wildmotion.skeleton.kinematics import kinematic_functions, marker_positions

log = logging.getLogger(__name__)


#: Frames at the start of a window held at the previous window's solution
#: (:func:`fit_fte`'s ``hold``): the motion prior's third differences span four frames, so
#: three held frames give a window the history its first free frame is penalised against.
HELD_FRAMES = 3

#: Factor on the robust loss's thresholds of the inverse kinematics' retry (see
#: :func:`kinematic_start`): where the solve ends with most markers beyond the loss's linear
#: part (median distance over its middle threshold), they barely pull, and the priors alone
#: may have carried the body off (a model whose lengths differ from the first guess's spun
#: about the vertical); from a loss widened this much every marker pulls first.
IK_RETRY_LOSS_SCALE = 10.0


@dataclass(frozen=True)
class FteOptions:
    """Options of the kinematic FTE.

    Attributes
    ----------
    likelihood_threshold : float
        Detections with a likelihood at or below this are ignored (DeepLabCut's usual 0.5).
    loss_thresholds : tuple of float
        Robust loss thresholds ``(a, b, c)`` in units of the keypoint sigma.
    camera_weights : dict of str to float, optional
        Per-camera multiplier of the reprojection weights (default 1 for every camera).
    sigma_scale : float
        Multiplier of every keypoint sigma of the model.
    sigma_px : float, optional
        One detection sigma (px) for every keypoint, replacing the model's per-keypoint values.
    motion_prior_weight : float
        Multiplier of the constant-acceleration prior.
    pose_prior_weight : float
        Multiplier of the model's zero-mean pose prior (``pose_sd``; 0 disables it).
    inlier_px : float
        Triangulation: reprojection error under which a camera agrees with a point (px).
    ik_sigma_m : float
        Inverse kinematics: 3D point uncertainty (m).
    ik_max_iter : int
        Inverse kinematics: IPOPT iterations at most. The inverse kinematics is only the FTE's
        start, and the FTE converges to its own optimum: on the 11 shared trials, stopping it
        after 12 iterations (where it took 18-27 to converge) leaves every FTE position as it
        was (to a micrometre) and halves its iterations, for 3 more FTE iterations in all.
    gauss_newton_iterations : int
        IPOPT iterations with the positive semidefinite Gauss-Newton Hessian of the
        reprojection cost (:func:`reprojection_gauss_newton_hessian`) before the solve with the
        exact Hessian starts from their result. Far from the optimum the exact Hessian can be
        strongly indefinite (frames seen by few cameras, detections in the robust loss's
        tapering zone) and IPOPT then creeps with heavy regularisation; Gauss-Newton steps do
        not, but converge slowly at the end, where the exact Hessian is quick. Five steps
        reach the optimum of twenty on the 11 shared trials (and on synthetic rigs where some
        frames are seen by one or two cameras) in about half the iterations.
    max_iter : int
        IPOPT iteration limit.
    tol : float
        IPOPT convergence tolerance.
    window_frames : int
        Trials longer than this are fitted in overlapping windows of this many frames
        (:mod:`wildmotion.estimation.windows`), joined without seams, so that time and memory
        grow linearly with length and one solver serves every window; shorter trials are one
        problem. The K-FTE uses the same windows. 400: on a 1000-frame synthetic gallop the
        FTE took 35.7 s in 3 windows against 43.5 s in 7 of 200 (11.9 and 14.0 times a
        100-frame trial), the freeform K-FTE 332 against 356 s of CPU, at 1.4x the memory.
    window_overlap : int
        Frames that neighbouring windows share (at least; windows are spread evenly).
    uncertainty : bool
        Compute the per-frame standard deviations of the estimate (``<variable>_sd``, see
        :mod:`wildmotion.estimation.uncertainty`) after the fit.
    """

    likelihood_threshold: float = 0.5
    loss_thresholds: tuple[float, float, float] = (3.0, 10.0, 20.0)
    camera_weights: dict[str, float] | None = None
    sigma_scale: float = 1.0
    sigma_px: float | None = None
    motion_prior_weight: float = 1.0
    pose_prior_weight: float = 1.0
    inlier_px: float = 15.0
    ik_sigma_m: float = 0.03
    ik_max_iter: int = 12
    gauss_newton_iterations: int = 5
    max_iter: int = 1000
    tol: float = 1e-6
    window_frames: int = 400
    window_overlap: int = 50
    uncertainty: bool = True

    def __post_init__(self) -> None:
        check_fields(
            self,
            {
                "likelihood_threshold": FRACTION,
                "sigma_scale": POSITIVE,
                "sigma_px": optional(POSITIVE),
                "motion_prior_weight": NON_NEGATIVE,
                "pose_prior_weight": NON_NEGATIVE,
                "inlier_px": POSITIVE,
                "ik_sigma_m": POSITIVE,
                "ik_max_iter": AT_LEAST_ONE,
                "gauss_newton_iterations": COUNT,
                "max_iter": AT_LEAST_ONE,
                "tol": POSITIVE,
                "window_frames": AT_LEAST_ONE,
                "window_overlap": AT_LEAST_ONE,
            },
        )
        if not HELD_FRAMES < self.window_overlap < self.window_frames - HELD_FRAMES:
            raise ValueError(
                f"FteOptions.window_overlap: expected more than {HELD_FRAMES} and less than "
                f"window_frames - {HELD_FRAMES} frames, got window_frames "
                f"{self.window_frames}, window_overlap {self.window_overlap}"
            )
        a, b, c = self.loss_thresholds
        if not all(POSITIVE.test(v) for v in (a, b, c)) or not a <= b <= c:
            raise ValueError(
                "FteOptions.loss_thresholds: expected three increasing numbers > 0, got "
                f"{self.loss_thresholds!r}"
            )
        for camera, weight in (self.camera_weights or {}).items():
            if not NON_NEGATIVE.test(weight):
                raise ValueError(
                    f"FteOptions.camera_weights[{camera!r}]: expected a finite number >= 0, "
                    f"got {weight!r}"
                )

    def to_dict(self) -> dict[str, Any]:
        """Options as a plain dict (for provenance)."""
        return asdict(self)


@dataclass(frozen=True)
class Optimum:
    """The NLP's bounds and multipliers at a solution (what its Laplace approximation needs).

    ``lbx``, ``ubx`` the variable bounds (equal for fixed variables), ``lam_x`` and ``lam_g``
    IPOPT's multipliers of the bounds and of the constraints (``lam_g`` empty without
    constraints), ``lbg``, ``ubg`` the constraints' bounds (None without constraints), in the
    NLP's variable and constraint order.
    """

    lbx: np.ndarray
    ubx: np.ndarray
    lam_x: np.ndarray
    lam_g: np.ndarray
    lbg: np.ndarray | None = None
    ubg: np.ndarray | None = None


@dataclass
class FteResult:
    """Result of :func:`fit_fte` (``optimum``: the last solve's bounds and multipliers)."""

    q: np.ndarray
    positions: np.ndarray
    initial_points: np.ndarray
    stats: SolveStats
    ik_stats: SolveStats
    timings: dict[str, float] = field(default_factory=dict)
    optimum: Optimum | None = None


def prior_cost(qmat: Any, motion_w: Any, pose_w: Any, fps: Any) -> Any:
    """Constant-acceleration motion prior plus the zero-mean pose prior (CasADi).

    Parameters
    ----------
    qmat : casadi.SX or casadi.MX
        Coordinates ``(n_dof, N)``, one column per frame.
    motion_w, pose_w : casadi.SX, casadi.MX or numpy.ndarray
        ``(n_dof,)`` weights (1/sd, 0 for none) of the two priors (see :func:`prior_weights`).
    fps : casadi symbol or float
        Frame rate (Hz).
    """
    motion_w, pose_w = (ca.DM(w) if isinstance(w, np.ndarray) else w for w in (motion_w, pose_w))
    acc = third_difference(qmat, fps)
    motion = ca.sumsqr(acc * ca.repmat(motion_w, 1, acc.shape[1]))
    return motion + ca.sumsqr(qmat * ca.repmat(pose_w, 1, qmat.shape[1]))


def prior_hessian(n_dof: int, n_frames: int) -> tuple[ca.Function, np.ndarray, np.ndarray]:
    """Upper-triangular Hessian of :func:`prior_cost` over a whole trajectory.

    ``(Q, motion_w, pose_w, fps) -> nonzeros`` with their rows and columns in ``vec(Q)``, as
    :func:`~wildmotion.estimation.hessian.triu_hessian_function` (the prior is quadratic, so
    the values do not depend on ``Q``). Each coordinate's prior couples only its own values at
    frames up to 3 apart: the entry of frames ``i <= j`` is ``2 motion_w^2 fps^4 (D^T D)_ij +
    2 pose_w^2 [i = j]`` with ``D`` the third-difference matrix, laid out here with numpy (a
    symbolic Hessian of the whole trajectory took seconds to build at 1000 frames).
    """
    if n_frames < 4:
        raise ValueError("the constant-acceleration prior needs at least 4 frames")
    diff = np.zeros((n_frames - 3, n_frames))
    for k, coef in enumerate((-1.0, 3.0, -3.0, 1.0)):
        diff[np.arange(n_frames - 3), np.arange(n_frames - 3) + k] = coef
    band = diff.T @ diff  # (N, N), zero beyond 3 frames apart
    i = np.concatenate([np.arange(n_frames - k) for k in range(4)])
    j = np.concatenate([np.arange(k, n_frames) for k in range(4)])  # frame pairs i <= j <= i + 3
    # one entry per coordinate and frame pair, coordinates fastest
    dof = np.tile(np.arange(n_dof), i.size)
    fi, fj = np.repeat(i, n_dof), np.repeat(j, n_dof)
    rows, cols = fi * n_dof + dof, fj * n_dof + dof
    entries = np.arange(rows.size)
    diagonal = np.flatnonzero(fi == fj)
    motion = sparse_dm(entries, dof, np.repeat(band[i, j], n_dof), (rows.size, n_dof))
    pose = sparse_dm(diagonal, dof[diagonal], np.ones(diagonal.size), (rows.size, n_dof))
    q = ca.MX.sym("Q", n_dof, n_frames)
    motion_w, pose_w = ca.MX.sym("motion_w", n_dof), ca.MX.sym("pose_w", n_dof)
    fps = ca.MX.sym("fps")
    values = ca.mtimes(motion, 2 * motion_w**2 * fps**4) + ca.mtimes(pose, 2 * pose_w**2)
    fn = ca.Function("prior_hess", [q, motion_w, pose_w, fps], [ca.densify(values)])
    return fn, rows.astype(np.int64), cols.astype(np.int64)


def reprojection_cost_function(
    skeleton: Skeleton, models: tuple[str, ...], thresholds: tuple[float, float, float]
) -> ca.Function:
    """Per-frame robust reprojection cost ``(q, cams, y, w, length, radius) -> cost``.

    ``cams`` is ``(N_CAMERA_PARAMS, C)``, ``y`` the ``(2, C*M)`` detections (camera-major) and
    ``w`` their ``(1, C*M)`` weights (camera weight / keypoint sigma; 0 ignores a detection).
    """
    n_dof, n_links, n_mk, n_cam = (
        skeleton.n_dof,
        len(skeleton.links),
        len(skeleton.markers),
        len(models),
    )
    fk = kinematic_functions(skeleton).markers
    q = ca.SX.sym("q", n_dof)
    cams = ca.SX.sym("cams", N_CAMERA_PARAMS, n_cam)
    y = ca.SX.sym("y", 2, n_cam * n_mk)
    w = ca.SX.sym("w", 1, n_cam * n_mk)
    length = ca.SX.sym("length", n_links)
    radius = ca.SX.sym("radius", n_links)
    pts = fk(q, length, radius)
    cost = 0
    for c, model in enumerate(models):
        u, v = project_xyz(pts[0, :], pts[1, :], pts[2, :], cams[:, c], model)
        cols = slice(c * n_mk, (c + 1) * n_mk)
        e2 = ((u - y[0, cols]) ** 2 + (v - y[1, cols]) ** 2) * w[0, cols] ** 2
        cost += ca.sum2(robust_loss(e2, *thresholds))
    return ca.Function("reprojection_cost", [q, cams, y, w, length, radius], [cost])


def _detection_derivatives(
    model: str, thresholds: tuple[float, float, float], gauss_newton: bool
) -> ca.Function:
    """Derivatives of one detection's robust cost in the camera's coordinates.

    ``(xc, cam, y, w) -> (g, B)``: for the point ``xc`` (3, camera frame), the camera's
    parameters, the detection ``y`` (2) and its weight ``w``, the gradient ``g`` (3) and the
    Hessian ``B`` (3 x 3) of ``rho(w^2 |r|^2)``, ``r`` the pixel residual. With
    ``gauss_newton``, ``B`` is the positive semidefinite part ``P^T (2 rho' w^2 I + 4
    max(rho'', 0) w^4 r r^T) P`` (``P = d pixel / d xc``) of
    :func:`reprojection_gauss_newton_hessian`; otherwise it is exact.
    """
    xc, cam = ca.SX.sym("xc", 3), ca.SX.sym("cam", N_CAMERA_PARAMS)
    y, w = ca.SX.sym("y", 2), ca.SX.sym("w")
    u, v = normalised_to_pixels(xc[0] / xc[2], xc[1] / xc[2], cam, model)
    r = ca.vertcat(u - y[0], v - y[1])
    s_sym = ca.SX.sym("s")
    d1 = ca.gradient(robust_loss(s_sym, *thresholds), s_sym)
    rho = ca.Function("loss_derivatives", [s_sym], [d1, ca.gradient(d1, s_sym)])
    rho1, rho2 = rho(ca.sumsqr(r) * w**2)
    jac = ca.jacobian(ca.vertcat(u, v), xc)  # (2, 3)
    ds = 2 * w**2 * ca.mtimes(jac.T, r)  # gradient of s = w^2 |r|^2
    if gauss_newton:
        middle = 2 * rho1 * w**2 * ca.SX.eye(2) + 4 * ca.fmax(rho2, 0) * w**4 * ca.mtimes(r, r.T)
        hess = ca.mtimes(jac.T, ca.mtimes(middle, jac))
    else:
        curvature = r[0] * ca.hessian(u, xc)[0] + r[1] * ca.hessian(v, xc)[0]
        hess = 2 * rho1 * w**2 * (ca.mtimes(jac.T, jac) + curvature) + rho2 * ca.mtimes(ds, ds.T)
    return ca.Function("detection_derivatives", [xc, cam, y, w], [rho1 * ds, hess])


def reprojection_hessian(
    skeleton: Skeleton,
    models: tuple[str, ...],
    thresholds: tuple[float, float, float],
    gauss_newton: bool = False,
) -> tuple[ca.Function, np.ndarray, np.ndarray]:
    """Upper-triangular Hessian of :func:`reprojection_cost_function` with respect to ``q``.

    Assembled through the markers: with ``p_m(q)`` the markers, ``J_m`` their Jacobians and,
    per marker, ``g_m`` and ``A_m`` the gradient and Hessian of its detections' costs with
    respect to its position (each camera's :func:`_detection_derivatives` turned into world
    axes), the Hessian is ``sum_m J_m^T A_m J_m + d2/dq2 (sum_m g_m . p_m(q))``. Equal to
    :func:`~wildmotion.estimation.hessian.triu_hessian_function` of the cost (to rounding) in
    under half the operations. With ``gauss_newton``, the Gauss-Newton Hessian of
    :func:`reprojection_gauss_newton_hessian` (the first term, with the PSD part of each
    detection's Hessian). Returns the function (inputs of the cost), and the nonzeros' rows
    and columns as :func:`~wildmotion.estimation.hessian.triu_hessian_function`.
    """
    cost = reprojection_cost_function(skeleton, models, thresholds)
    q, cams, y, w, length, radius = cost.sx_in()
    n_mk = len(skeleton.markers)
    fk = kinematic_functions(skeleton).markers
    pts = fk(q, length, radius)  # (3, M)
    grad = ca.SX.zeros(3, n_mk)
    blocks = [ca.SX.zeros(3, 3) for _ in range(n_mk)]
    for c, model in enumerate(models):
        rot = ca.reshape(cams[9:18, c], 3, 3).T  # world to camera, row-major in the parameters
        xc = ca.mtimes(rot, pts) + ca.repmat(cams[18:21, c], 1, n_mk)
        cols = slice(c * n_mk, (c + 1) * n_mk)
        det = _detection_derivatives(model, thresholds, gauss_newton).map(n_mk)
        g, b = det(xc, cams[:, c], y[:, cols], w[0, cols])
        grad += ca.mtimes(rot.T, g)
        for m in range(n_mk):
            blocks[m] += ca.mtimes(rot.T, ca.mtimes(b[:, 3 * m : 3 * m + 3], rot))
    jac = ca.jacobian(ca.vec(pts), q)  # (3M, n_dof)
    hess = ca.mtimes(jac.T, ca.mtimes(ca.diagcat(*blocks), jac))
    if not gauss_newton:
        g_sym = ca.SX.sym("g", 3 * n_mk)
        fk_curvature = ca.Function(
            "marker_curvature",
            [q, length, radius, g_sym],
            [ca.hessian(ca.dot(g_sym, ca.vec(fk(q, length, radius))), q)[0]],
        )
        hess += fk_curvature(q, length, radius, ca.vec(grad))
    upper = ca.triu(hess)
    rows, cols = upper.sparsity().get_triplet()
    name = "reprojection_gn_hess" if gauss_newton else "reprojection_hess"
    fn = ca.Function(name, cost.sx_in(), [upper.nz[:]])
    return fn, np.asarray(rows, dtype=np.int64), np.asarray(cols, dtype=np.int64)


def reprojection_gauss_newton_hessian(
    skeleton: Skeleton, models: tuple[str, ...], thresholds: tuple[float, float, float]
) -> tuple[ca.Function, np.ndarray, np.ndarray]:
    """Positive semidefinite Gauss-Newton Hessian of :func:`reprojection_cost_function`.

    Per detection with residual ``r`` (px), weight ``w`` and ``s = w^2 |r|^2``, the cost
    ``rho(s)`` has the Hessian ``J^T (2 rho'(s) w^2 I + 4 rho''(s) w^4 r r^T) J`` plus terms in
    the second derivatives of the projection, which are dropped; ``rho''`` is clipped at 0, so
    the tapering and flat parts of the robust loss add no negative curvature. Returns the
    function (same inputs as the cost) of the upper triangle's nonzeros and their rows and
    columns, as :func:`~wildmotion.estimation.hessian.triu_hessian_function` (assembled through
    the markers, :func:`reprojection_hessian`).
    """
    return reprojection_hessian(skeleton, models, thresholds, gauss_newton=True)


def cached_reprojection_hessian(
    skeleton: Skeleton,
    models: tuple[str, ...],
    thresholds: tuple[float, float, float],
    gauss_newton: bool = False,
) -> tuple[ca.Function, np.ndarray, np.ndarray]:
    """:func:`reprojection_hessian`, built once per model, lens models and thresholds."""
    key = ("reprojection_hessian", skeleton.name, models, thresholds, gauss_newton)
    name = "reprojection_gn_hess" if gauss_newton else "reprojection_hess"
    return cached_function(
        key,
        skeleton,
        lambda: hessian_kernel(
            name,
            (skeleton_key(skeleton), models, thresholds),
            lambda: reprojection_hessian(skeleton, models, thresholds, gauss_newton),
        ),
    )


def cached_reprojection_cost(
    skeleton: Skeleton, models: tuple[str, ...], thresholds: tuple[float, float, float]
) -> ca.Function:
    """:func:`reprojection_cost_function`, built (or loaded compiled) once per structure."""
    key = ("reprojection_cost", skeleton.name, models, thresholds)
    return cached_function(
        key,
        skeleton,
        lambda: function_kernel(
            "reprojection_cost",
            (skeleton_key(skeleton), models, thresholds),
            lambda: reprojection_cost_function(skeleton, models, thresholds),
            reverse=True,
        ),
    )


def fte_kernels(
    skeleton: Skeleton, models: tuple[str, ...], thresholds: tuple[float, float, float]
) -> list[ca.Function]:
    """The per-frame functions of the FTE's solves and uncertainty (see :mod:`.kernels`)."""
    ik_cost, (ik_hessian, _, _) = _ik_kernels(skeleton, thresholds)
    return [
        ik_cost,
        ik_hessian,
        cached_reprojection_cost(skeleton, models, thresholds),
        *(cached_reprojection_hessian(skeleton, models, thresholds, gn)[0] for gn in (False, True)),
    ]


@dataclass
class ReprojectionSymbols:
    """MX symbols of the reprojection part of a trajectory NLP and its cost.

    ``params`` has one symbol per block of :func:`reprojection_layout`, in its order (the
    order of :func:`reprojection_cost_function`'s inputs after ``q``).
    """

    params: dict[str, ca.MX]
    cost: ca.MX


def reprojection_layout(skeleton: Skeleton, models: tuple[str, ...], n_frames: int) -> VectorLayout:
    """Parameter blocks of :func:`reprojection_term` over ``n_frames`` frames.

    In the order of :func:`reprojection_cost_function`'s inputs after ``q``: camera parameters
    ``(N_CAMERA_PARAMS, C)``, detections ``(2, N*C*M)`` and their weights ``(1, N*C*M)``
    (frame-, then camera-major), link lengths and radii.
    """
    n_links = len(skeleton.links)
    n_cols = len(models) * len(skeleton.markers) * n_frames
    return VectorLayout(
        [
            Block("cameras", N_CAMERA_PARAMS, len(models)),
            Block("detections", 2, n_cols),
            Block("detection_weights", 1, n_cols),
            Block("length", n_links),
            Block("radius", n_links),
        ]
    )


def reprojection_term(
    skeleton: Skeleton,
    qmat: ca.MX,
    models: tuple[str, ...],
    thresholds: tuple[float, float, float],
    params: dict[str, ca.MX] | None = None,
    twice_differentiable: bool = False,
) -> ReprojectionSymbols:
    """Sum of the per-frame reprojection costs over the frames (columns) of ``qmat``.

    Its parameters are the blocks of :func:`reprojection_layout`, taken from ``params`` (the
    symbols of a larger layout that contains them) or new symbols; their numeric values are
    :func:`reprojection_parameters`. The per-frame cost is the cached kernel, compiled where
    the cache has it, with first derivatives only (the NLPs given their Hessian); an NLP left
    to CasADi's own Hessian asks for ``twice_differentiable``: the symbolic function.
    """
    n_frames = qmat.shape[1]
    symbols = reprojection_layout(skeleton, models, n_frames).symbols(params)
    if twice_differentiable:
        cost_function = reprojection_cost_function(skeleton, models, thresholds)
    else:
        cost_function = cached_reprojection_cost(skeleton, models, thresholds)
    per_frame = frame_map(cost_function, n_frames)
    cost = ca.sum2(per_frame(qmat, *symbols.values()))
    return ReprojectionSymbols(symbols, cost)


def reprojection_parameters(
    skeleton: Skeleton,
    params: SegmentParameters,
    rig: CameraRig,
    detections: np.ndarray,
    likelihood: np.ndarray,
    options: FteOptions,
) -> dict[str, np.ndarray]:
    """Numeric values of the blocks of :func:`reprojection_layout`, by block name."""
    weights = reprojection_weights(skeleton, rig, likelihood, detections, options)
    y = np.where(weights[..., None] > 0, detections, 0.0)
    return {
        "cameras": rig.params().T,
        "detections": y.reshape(-1, 2).T,
        "detection_weights": weights.reshape(1, -1),
        "length": params.length,
        "radius": params.radius,
    }


def prior_layout(n_dof: int) -> VectorLayout:
    """Parameter blocks of :func:`prior_cost`: motion and pose prior weights, frame rate."""
    return VectorLayout([Block("motion_prior", n_dof), Block("pose_prior", n_dof), Block("fps")])


def prior_parameters(skeleton: Skeleton, options: FteOptions, fps: float) -> dict[str, Any]:
    """Numeric values of the blocks of :func:`prior_layout` (:func:`prior_weights`, ``fps``)."""
    motion, pose = np.split(prior_weights(skeleton, options), 2)
    return {"motion_prior": motion, "pose_prior": pose, "fps": fps}


def fte_parameter_layout(
    skeleton: Skeleton, models: tuple[str, ...], n_frames: int
) -> VectorLayout:
    """Parameter vector of the FTE's NLP: :func:`reprojection_layout`, :func:`prior_layout`."""
    return reprojection_layout(skeleton, models, n_frames) + prior_layout(skeleton.n_dof)


def _reprojection_solver(
    skeleton: Skeleton,
    n_frames: int,
    models: tuple[str, ...],
    thresholds: tuple[float, float, float],
    ipopt: dict[str, Any],
    gauss_newton: bool = False,
) -> ca.Function:
    qmat = ca.MX.sym("Q", skeleton.n_dof, n_frames)
    layout = fte_parameter_layout(skeleton, models, n_frames)
    symbols = layout.symbols()
    reproj = reprojection_term(skeleton, qmat, models, thresholds, symbols)
    prior = (symbols["motion_prior"], symbols["pose_prior"], symbols["fps"])
    f = reproj.cost + prior_cost(qmat, *prior)
    p = layout.stack(symbols)
    frame_hessian = cached_reprojection_hessian(skeleton, models, thresholds, gauss_newton)
    hess = _trajectory_hessian(qmat, p, frame_hessian, list(reproj.params.values()), prior)
    nlp = {"x": ca.vec(qmat), "p": p, "f": f}
    return ipopt_solver("fte", nlp, dict(ipopt, hess_lag=hess))


def add_trajectory_hessians(
    asm: BlockHessianAssembler,
    qmat: ca.MX,
    lam_f: ca.MX,
    frame_hessian: tuple[ca.Function, np.ndarray, np.ndarray],
    frame_params: list[ca.MX],
    prior_params: tuple[ca.MX, ca.MX, ca.MX],
) -> None:
    """Add ``lam_f`` times the Hessians of a per-frame cost and of :func:`prior_cost` to ``asm``.

    ``frame_hessian`` is the per-frame Hessian in :func:`triu_hessian_function` form (inputs
    ``(q_k, *frame_params)``), ``qmat`` the ``(n_dof, N)`` coordinates, stacked first in the
    decision variables as ``vec(qmat)``. CasADi's automatic Hessian of the mapped graph would
    need minutes and GBs on long trials (see :mod:`wildmotion.estimation.hessian`).
    """
    n_dof, n_frames = qmat.shape
    q_index = np.arange(n_dof * n_frames).reshape(n_frames, n_dof).T
    fn, r, c = frame_hessian
    asm.add(lam_f * frame_map(fn, n_frames)(qmat, *frame_params), *block_indices(r, c, q_index))
    prior_h, r, c = prior_hessian(n_dof, n_frames)
    asm.add(lam_f * prior_h(qmat, *prior_params), r, c)


def _trajectory_hessian(
    qmat: ca.MX,
    p: ca.MX,
    frame_hessian: tuple[ca.Function, np.ndarray, np.ndarray],
    frame_params: list[ca.MX],
    prior_params: tuple[ca.MX, ca.MX, ca.MX],
) -> ca.Function:
    """IPOPT's ``hess_lag`` for a per-frame cost plus the prior over ``vec(qmat)``."""
    x = ca.vec(qmat)
    lam_f = ca.MX.sym("lam_f")
    lam_g = ca.MX.sym("lam_g", 0)
    asm = BlockHessianAssembler(x.numel())
    add_trajectory_hessians(asm, qmat, lam_f, frame_hessian, frame_params, prior_params)
    return ca.Function("nlp_hess_l", [x, p, lam_f, lam_g], [asm.assemble()])


def _ik_cost_function(skeleton: Skeleton, thresholds: tuple[float, float, float]) -> ca.Function:
    """Per-frame robust distance of the markers to 3D targets ``(q, target, w, length, radius)``."""
    n_dof, n_links, n_mk = skeleton.n_dof, len(skeleton.links), len(skeleton.markers)
    fk = kinematic_functions(skeleton).markers
    q = ca.SX.sym("q", n_dof)
    target = ca.SX.sym("target", 3, n_mk)
    w = ca.SX.sym("w", 1, n_mk)
    length = ca.SX.sym("length", n_links)
    radius = ca.SX.sym("radius", n_links)
    e2 = ca.sum1((fk(q, length, radius) - target) ** 2) * w**2
    return ca.Function(
        "ik_cost", [q, target, w, length, radius], [ca.sum2(robust_loss(e2, *thresholds))]
    )


def _ik_kernels(
    skeleton: Skeleton, thresholds: tuple[float, float, float]
) -> tuple[ca.Function, tuple[ca.Function, np.ndarray, np.ndarray]]:
    """The inverse kinematics' per-frame cost and its Hessian, built (and compiled) once."""
    key = (skeleton_key(skeleton), thresholds)

    def build() -> tuple[ca.Function, tuple[ca.Function, np.ndarray, np.ndarray]]:
        cost = function_kernel(
            "ik_cost", key, lambda: _ik_cost_function(skeleton, thresholds), reverse=True
        )
        hessian = hessian_kernel(
            "ik_cost_hess",
            key,
            lambda: triu_hessian_function(_ik_cost_function(skeleton, thresholds), 1),
        )
        return cost, hessian

    return cached_function(("ik_kernels", skeleton.name, thresholds), skeleton, build)


def _ik_solver(
    skeleton: Skeleton, n_frames: int, thresholds: tuple[float, float, float], ipopt: dict[str, Any]
) -> ca.Function:
    n_dof, n_links, n_mk = skeleton.n_dof, len(skeleton.links), len(skeleton.markers)
    per_frame, frame_hessian = _ik_kernels(skeleton, thresholds)
    qmat = ca.MX.sym("Q", n_dof, n_frames)
    p_t = ca.MX.sym("T", 3, n_mk * n_frames)
    p_w = ca.MX.sym("W", 1, n_mk * n_frames)
    p_len = ca.MX.sym("length", n_links)
    p_rad = ca.MX.sym("radius", n_links)
    p_prior = ca.MX.sym("prior", n_dof)
    p_pose = ca.MX.sym("pose", n_dof)
    p_fps = ca.MX.sym("fps")
    frame_params = [p_t, p_w, p_len, p_rad]
    data = ca.sum2(frame_map(per_frame, n_frames)(qmat, *frame_params))
    f = data + prior_cost(qmat, p_prior, p_pose, p_fps)
    p = ca.vertcat(ca.vec(p_t), ca.vec(p_w), p_len, p_rad, p_prior, p_pose, p_fps)
    hess = _trajectory_hessian(qmat, p, frame_hessian, frame_params, (p_prior, p_pose, p_fps))
    nlp = {"x": ca.vec(qmat), "p": p, "f": f}
    return ipopt_solver("ik", nlp, dict(ipopt, hess_lag=hess))


def coordinate_bounds(skeleton: Skeleton, n_frames: int) -> tuple[np.ndarray, np.ndarray]:
    """Joint-limit bounds of the stacked coordinates of ``n_frames`` frames (inf as 1e20)."""
    lb = np.tile(skeleton.lower, n_frames)
    ub = np.tile(skeleton.upper, n_frames)
    return np.where(np.isfinite(lb), lb, -1e20), np.where(np.isfinite(ub), ub, 1e20)


def _inverse_sd(sd: np.ndarray, scale: float) -> np.ndarray:
    return np.where(sd > 0, np.sqrt(scale) / np.where(sd > 0, sd, 1.0), 0.0)


def _clip_to_bounds(q: np.ndarray, skeleton: Skeleton) -> np.ndarray:
    margin = 1e-3
    lo, hi = skeleton.lower + margin, skeleton.upper - margin
    return np.clip(q, np.minimum(lo, hi), np.maximum(lo, hi))


def _held_frames(skeleton: Skeleton, hold: np.ndarray | None, n_frames: int) -> np.ndarray:
    """``hold`` checked as ``(k, n_dof)`` finite coordinates of at most ``n_frames`` frames."""
    if hold is None:
        return np.zeros((0, skeleton.n_dof))
    held = np.asarray(hold, dtype=float)
    if (
        held.ndim != 2
        or held.shape[1] != skeleton.n_dof
        or held.shape[0] > n_frames
        or not np.isfinite(held).all()
    ):
        raise ValueError(
            f"hold must be (k, {skeleton.n_dof}) finite coordinates of at most {n_frames} "
            f"frames, got shape {held.shape}"
        )
    return held


def _continue_from(q: np.ndarray, held: np.ndarray, skeleton: Skeleton) -> np.ndarray:
    """``q`` with its first frames replaced by ``held`` and unbounded angles continuing them.

    An angle without limits (the base yaw) is only known modulo a turn in a start computed
    from one window's points: it is moved by the whole turns that bring it nearest the last
    held frame, so that the solve does not unwind a turn across the window.
    """
    k = held.shape[0]
    if k == 0:
        return q
    out = q.copy()
    angles = np.arange(skeleton.n_dof) >= 3  # base position first, then angles
    free = angles & ~np.isfinite(skeleton.lower) & ~np.isfinite(skeleton.upper)
    turns = np.round((held[-1] - out[k - 1]) / (2 * np.pi))
    out[:, free] += 2 * np.pi * turns[free]
    out[:k] = held
    return out


def reprojection_weights(
    skeleton: Skeleton,
    rig: CameraRig,
    likelihood: np.ndarray,
    detections: np.ndarray,
    options: FteOptions,
) -> np.ndarray:
    """Weight ``(N, C, M)`` of each detection: camera weight / keypoint sigma, 0 if unused."""
    cam_w = np.array([(options.camera_weights or {}).get(n, 1.0) for n in rig.names])
    sigma = (
        skeleton.marker_sigma
        if options.sigma_px is None
        else np.full(len(skeleton.markers), options.sigma_px)
    )
    sigma = sigma * options.sigma_scale
    used = used_detections(detections, likelihood, options.likelihood_threshold)
    return np.where(used, cam_w[None, :, None] / sigma[None, None, :], 0.0)


def _inverse_kinematics(
    skeleton: Skeleton,
    params: SegmentParameters,
    points: np.ndarray,
    q0: np.ndarray,
    prior_w: np.ndarray,
    fps: float,
    lbx: np.ndarray,
    ubx: np.ndarray,
    options: FteOptions,
    verbose: bool,
) -> tuple[np.ndarray, SolveStats]:
    """Coordinates fitted to triangulated points ``(N, M, 3)``, from ``q0``, under the priors."""
    n_frames = points.shape[0]
    thresholds, tol = options.loss_thresholds, options.tol
    max_iter = min(options.ik_max_iter, options.max_iter)
    key = ("ik", skeleton.name, n_frames, thresholds, max_iter, tol, verbose)
    ipopt = ipopt_options(max_iter, tol, verbose, BANDED_PIVOT_ORDER)
    ik = cached_solver(key, skeleton, lambda: _ik_solver(skeleton, n_frames, thresholds, ipopt))
    finite = np.isfinite(points).all(axis=-1)
    target = np.where(finite[..., None], points, 0.0)
    w_ik = np.where(finite, 1.0 / options.ik_sigma_m, 0.0)
    p_ik = np.concatenate(
        [
            target.transpose(2, 0, 1).reshape(3, -1).ravel("F"),
            w_ik.ravel(),
            params.length,
            params.radius,
            prior_w,
            [fps],
        ]
    )
    x, stats = ik.solve(q0.ravel(), p_ik, lbx, ubx)
    if stats.status == "Maximum_Iterations_Exceeded":  # by design: it is the FTE's start
        log.info("inverse kinematics: stopped after %d iterations (ik_max_iter)", max_iter)
    else:
        log.info("inverse kinematics: %s in %d iterations", stats.status, stats.iterations)
    return x, stats


def kinematic_start(
    skeleton: Skeleton,
    params: SegmentParameters,
    rig: CameraRig,
    detections: np.ndarray,
    likelihood: np.ndarray,
    fps: float,
    options: FteOptions,
    verbose: bool = False,
    held: np.ndarray | None = None,
    points: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, SolveStats, dict[str, float]]:
    """The FTE's start: robust triangulation, then inverse kinematics of the points.

    ``held`` ``(k, n_dof)`` holds the first ``k`` frames (see :func:`fit_fte`'s ``hold``);
    ``points`` is the triangulation where it is already made (see :func:`fit_fte`).
    Returns the coordinates ``(N, n_dof)``, the triangulated points ``(N, M, 3)``, the inverse
    kinematics' statistics and the timings (``triangulation_s``, ``ik_build_s``,
    ``ik_solve_s``).
    """
    n_frames = detections.shape[0]
    held = np.zeros((0, skeleton.n_dof)) if held is None else held
    t0 = time.perf_counter()
    points = _triangulated(rig, detections, likelihood, options, points)
    timings = {"triangulation_s": time.perf_counter() - t0}
    lbx, ubx = coordinate_bounds(skeleton, n_frames)
    lbx[: held.size] = ubx[: held.size] = held.ravel()
    q0 = _clip_to_bounds(initial_coordinates(skeleton, points, params), skeleton)
    q0 = _continue_from(q0, held, skeleton)
    prior_w = prior_weights(skeleton, options)

    def solve(start: np.ndarray, opts: FteOptions) -> tuple[np.ndarray, SolveStats]:
        x, stats = _inverse_kinematics(
            skeleton, params, points, start, prior_w, fps, lbx, ubx, opts, verbose
        )
        return x.reshape(n_frames, skeleton.n_dof), stats

    q_ik, ik_stats = solve(q0, options)
    runs = [ik_stats]
    median = _median_marker_distance(skeleton, params, q_ik, points)
    if median > options.loss_thresholds[1] * options.ik_sigma_m:
        log.info(
            "inverse kinematics ended %.0f mm (median) from the triangulated points, where the "
            "robust loss no longer pulls most markers; solved again from a widened loss",
            1000 * median,
        )
        scale = IK_RETRY_LOSS_SCALE
        wide = replace(options, loss_thresholds=tuple(scale * t for t in options.loss_thresholds))
        q_wide, wide_stats = solve(q0, wide)
        q_ik, ik_stats = solve(q_wide, options)
        runs += [wide_stats, ik_stats]
    timings["ik_build_s"] = sum(r.build_time_s for r in runs)
    timings["ik_solve_s"] = sum(r.solve_time_s for r in runs)
    return q_ik, points, ik_stats, timings


def _triangulated(
    rig: CameraRig,
    detections: np.ndarray,
    likelihood: np.ndarray,
    options: FteOptions,
    points: np.ndarray | None,
) -> np.ndarray:
    """``points`` where given (checked for shape), else the detections' triangulation."""
    if points is None:
        return triangulate(
            rig, detections, likelihood, options.likelihood_threshold, options.inlier_px
        )
    expected = (detections.shape[0], detections.shape[2], 3)
    if points.shape != expected:
        raise ValueError(
            f"points must be {expected} (frames x markers x 3), got shape {points.shape}"
        )
    return points


def _median_marker_distance(
    skeleton: Skeleton, params: SegmentParameters, q: np.ndarray, points: np.ndarray
) -> float:
    """Median distance (m) of the model's markers at ``q`` from the triangulated points."""
    distance = np.linalg.norm(marker_positions(skeleton, q, params) - points, axis=-1)
    return float(np.nanmedian(distance))


def fit_fte(
    skeleton: Skeleton,
    params: SegmentParameters,
    rig: CameraRig,
    detections: np.ndarray,
    likelihood: np.ndarray,
    fps: float,
    options: FteOptions | None = None,
    verbose: bool = False,
    initial_q: np.ndarray | None = None,
    hold: np.ndarray | None = None,
    points: np.ndarray | None = None,
) -> FteResult:
    """Kinematic FTE of one trial.

    Parameters
    ----------
    skeleton : Skeleton
        Body model; ``detections`` are in its marker order.
    params : SegmentParameters
        The subject's segment dimensions.
    rig : CameraRig
        Calibrated cameras.
    detections : numpy.ndarray
        ``(N, C, M, 2)`` pixels, NaN where missing.
    likelihood : numpy.ndarray
        ``(N, C, M)`` detection confidence.
    fps : float
        Frame rate (Hz).
    options : FteOptions, optional
        Estimator options.
    verbose : bool
        Print IPOPT's per-iteration log.
    initial_q : numpy.ndarray, optional
        ``(N, n_dof)`` coordinates to start from (a previous solution, or another tool's),
        clipped into the joint limits; the inverse kinematics is then skipped. By default
        the start is the inverse kinematics of the triangulated points.
    hold : numpy.ndarray, optional
        ``(k, n_dof)`` coordinates of the first ``k`` frames, held fixed while the others are
        solved for (the end of the previous window of
        :func:`~wildmotion.estimation.windows.fit_fte_windowed`). Unbounded angles of the
        start of the other frames are moved by whole turns to continue from them.
    points : numpy.ndarray, optional
        ``(N, M, 3)`` the detections' triangulation with ``options``' likelihood threshold
        and inlier distance, where it is already made
        (:func:`~wildmotion.estimation.initialise.triangulate`); by default it is made here.

    Returns
    -------
    FteResult
        Coordinates, marker positions, the triangulated initial points and solver statistics.

    Raises
    ------
    SolverError
        If IPOPT does not converge.
    ValueError
        If ``initial_q`` does not have one row of ``n_dof`` finite values per frame, or
        ``hold`` has more rows than frames or is not finite.
    """
    options = options or FteOptions()
    n_frames, n_cam, n_mk, _ = detections.shape
    if initial_q is not None:
        initial_q = np.asarray(initial_q, dtype=float)
        if initial_q.shape != (n_frames, skeleton.n_dof) or not np.isfinite(initial_q).all():
            raise ValueError(
                f"initial_q must be ({n_frames}, {skeleton.n_dof}) finite coordinates (frames x "
                f"the model's degrees of freedom), got shape {initial_q.shape}"
            )
    held = _held_frames(skeleton, hold, n_frames)
    lbx, ubx = coordinate_bounds(skeleton, n_frames)
    lbx[: held.size] = ubx[: held.size] = held.ravel()  # fixed variables: IPOPT drops them
    if initial_q is None:
        x_ik, points, ik_stats, timings = kinematic_start(
            skeleton, params, rig, detections, likelihood, fps, options, verbose, held, points
        )
        x_ik = x_ik.ravel()
    else:
        timings = {}
        t0 = time.perf_counter()
        points = _triangulated(rig, detections, likelihood, options, points)
        timings["triangulation_s"] = time.perf_counter() - t0
        x_ik = _continue_from(_clip_to_bounds(initial_q, skeleton), held, skeleton).ravel()
        ik_stats = SolveStats("skipped (initial_q given)", True, 0, float("nan"), 0.0, 0.0)
        timings["ik_build_s"] = timings["ik_solve_s"] = 0.0

    p = fte_parameter_layout(skeleton, rig.models, n_frames).pack(
        {
            **reprojection_parameters(skeleton, params, rig, detections, likelihood, options),
            **prior_parameters(skeleton, options, fps),
        }
    )
    x, stages, solver = x_ik, [], None
    stage_iterations = [options.gauss_newton_iterations, options.max_iter]
    for gauss_newton, max_iter in zip((True, False), stage_iterations, strict=True):
        if max_iter <= 0:
            continue
        key = (
            "fte",
            skeleton.name,
            n_frames,
            rig.models,
            gauss_newton,
            options.loss_thresholds,
            max_iter,
            options.tol,
            verbose,
        )
        solver = cached_solver(
            key,
            skeleton,
            lambda gn=gauss_newton, it=max_iter: _reprojection_solver(
                skeleton,
                n_frames,
                rig.models,
                options.loss_thresholds,
                ipopt_options(it, options.tol, verbose, BANDED_PIVOT_ORDER),
                gn,
            ),
        )
        x, stage = solver.solve(x, p, lbx, ubx)
        log.info(
            "FTE with the %s Hessian: %s in %d iterations",
            "Gauss-Newton" if gauss_newton else "exact",
            stage.status,
            stage.iterations,
        )
        stages.append(stage)
    stats = combined_stats(stages)
    timings["build_s"] = stats.build_time_s + ik_stats.build_time_s
    timings["solve_s"] = stats.solve_time_s + ik_stats.solve_time_s
    if not stats.success:
        raise SolverError(
            f"FTE did not converge: IPOPT returned {stats.status} after {stats.iterations} "
            f"iterations (max_iter={options.max_iter}); nothing was written"
        )
    q = x.reshape(n_frames, skeleton.n_dof)
    optimum = None
    if solver is not None and solver.multipliers is not None:
        optimum = Optimum(lbx, ubx, *solver.multipliers)
    return FteResult(
        q=q,
        positions=marker_positions(skeleton, q, params),
        initial_points=points,
        stats=stats,
        ik_stats=ik_stats,
        timings=timings,
        optimum=optimum,
    )


def prior_weights(skeleton: Skeleton, options: FteOptions) -> np.ndarray:
    """Weights of the motion prior then of the pose prior, ``(2 n_dof,)`` (1/sd, 0 if unused).

    Parameters
    ----------
    skeleton : Skeleton
        Body model (``motion_sd`` and ``pose_sd``).
    options : FteOptions
        Its ``motion_prior_weight`` and ``pose_prior_weight`` scale the two priors.

    Returns
    -------
    numpy.ndarray
        The values :func:`fit_fte` uses.
    """
    return np.concatenate(
        [
            _inverse_sd(skeleton.motion_sd, options.motion_prior_weight),
            _inverse_sd(skeleton.pose_sd, options.pose_prior_weight),
        ]
    )
