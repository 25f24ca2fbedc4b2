"""Refine recovered cameras jointly with the animal's full trajectory (the paper's approach).

:func:`refine_with_trajectory` solves one CasADi/IPOPT problem whose decision variables are the
skeleton coordinates of every frame and the pose (and optionally the focal length) of each
camera to recover, with the kinematic FTE cost: the robust reprojection term over all cameras
(:func:`wildmotion.estimation.fte.reprojection_cost_function`) plus the FTE motion and pose
priors. The known cameras are fixed, so the world frame and scale stay theirs. The 3D keypoints
are thereby tied to a rigid multibody skeleton with constant segment lengths moving smoothly,
instead of being free per frame as in the bundle adjustment of
:func:`wildmotion.calibration.from_animal.recover_cameras`, which gives the starting poses.

Each recovered camera's orientation is ``cayley(a) @ R0`` (``a`` a Gibbs vector, 0 at the start,
smooth everywhere) and its centre is a variable, so that ``t = -R c``; the focal length is
``f0 exp(s)``.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import casadi as ca
import numpy as np

from wildmotion.errors import CalibrationError, SolverError
from wildmotion.estimation.fte import (
    FteOptions,
    coordinate_bounds,
    fit_fte,
    prior_cost,
    prior_weights,
    reprojection_cost_function,
    reprojection_weights,
)
from wildmotion.estimation.nlp import frame_map, ipopt_options
from wildmotion.model.cameras import CameraRig
from wildmotion.model.detections import view_errors
from wildmotion.model.geometry import cayley_rotation
from wildmotion.model.skeleton import SegmentParameters, Skeleton
from wildmotion.skeleton.kinematics import marker_positions

log = logging.getLogger(__name__)


@dataclass
class TrajectoryRefinement:
    """Outcome of :func:`refine_with_trajectory`.

    Attributes
    ----------
    q : numpy.ndarray
        ``(N, n_dof)`` skeleton coordinates at the solution.
    positions : numpy.ndarray
        ``(N, M, 3)`` marker positions (m) at the solution.
    median_px : dict of str to float
        Per camera, the median reprojection error (px) of its used detections at the solution.
    initial_median_px : dict of str to float
        The same at the start (starting cameras, initial trajectory).
    focal_px : dict of str to float
        Focal length ``fx`` (px) of each recovered camera.
    status : str
        IPOPT's return status.
    iterations : int
        IPOPT iterations.
    objective : float
        Final cost.
    timings : dict of str to float
        Seconds spent: ``initial_fte_s`` (FTE on the known cameras), ``build_s``, ``solve_s``.
    """

    q: np.ndarray
    positions: np.ndarray
    median_px: dict[str, float] = field(default_factory=dict)
    initial_median_px: dict[str, float] = field(default_factory=dict)
    focal_px: dict[str, float] = field(default_factory=dict)
    status: str = ""
    iterations: int = 0
    objective: float = float("nan")
    timings: dict[str, float] = field(default_factory=dict)

    def lines(self) -> list[str]:
        """A short human-readable summary."""
        out = [
            f"trajectory refinement: {self.status} in {self.iterations} IPOPT iterations, "
            + ", ".join(f"{k} {v:.1f}" for k, v in self.timings.items())
        ]
        for name, med in self.median_px.items():
            out.append(
                f"{name}: median reprojection error {self.initial_median_px[name]:.2f} -> "
                f"{med:.2f} px"
            )
        return out


def median_errors(
    rig: CameraRig,
    positions: np.ndarray,
    detections: np.ndarray,
    likelihood: np.ndarray,
    threshold: float = 0.5,
) -> dict[str, float]:
    """Median reprojection error (px) per camera of the detections above ``threshold``.

    Parameters
    ----------
    rig : CameraRig
        Cameras, in the order of the view axis of ``detections``.
    positions : numpy.ndarray
        ``(N, M, 3)`` 3D keypoints (m).
    detections : numpy.ndarray
        ``(N, C, M, 2)`` pixels.
    likelihood : numpy.ndarray
        ``(N, C, M)`` confidences.
    threshold : float
        Detections with a likelihood above it count.

    Returns
    -------
    dict of str to float
        NaN for a camera without such detections.
    """
    residual = rig.project(positions).transpose(1, 0, 2, 3) - detections
    errors = view_errors(residual, likelihood, threshold, rig.names)
    return {name: float(np.median(e)) if e.size else float("nan") for name, e in errors.items()}


def refine_with_trajectory(
    skeleton: Skeleton,
    params: SegmentParameters,
    rig: CameraRig,
    detections: np.ndarray,
    likelihood: np.ndarray,
    fps: float,
    unknown: Sequence[str],
    q0: np.ndarray | None = None,
    options: FteOptions | None = None,
    estimate_focal: bool = False,
    max_iter: int = 500,
    verbose: bool = False,
) -> tuple[CameraRig, TrajectoryRefinement]:
    """Refine the poses of ``unknown`` cameras jointly with the FTE of the whole trajectory.

    Parameters
    ----------
    skeleton : Skeleton
        Body model; ``detections`` are in its marker order.
    params : SegmentParameters
        The subject's segment dimensions.
    rig : CameraRig
        All cameras; the poses of the ``unknown`` ones are the starting point (e.g. from
        :func:`~wildmotion.calibration.from_animal.recover_cameras`), the others stay fixed.
    detections : numpy.ndarray
        ``(N, C, M, 2)`` pixels, NaN where missing, synchronised across cameras.
    likelihood : numpy.ndarray
        ``(N, C, M)`` detection confidences.
    fps : float
        Frame rate (Hz).
    unknown : sequence of str
        Cameras to refine.
    q0 : numpy.ndarray, optional
        ``(N, n_dof)`` starting coordinates; default: the FTE of the known cameras alone.
    options : FteOptions, optional
        FTE cost options (loss thresholds, sigmas, camera weights, priors).
    estimate_focal : bool
        Also refine each unknown camera's focal length (aspect ratio kept).
    max_iter : int
        IPOPT iteration limit.
    verbose : bool
        Print IPOPT's per-iteration log.

    Returns
    -------
    rig : CameraRig
        The rig with the refined cameras.
    refinement : TrajectoryRefinement
        Trajectory, per-camera errors and solver statistics.

    Raises
    ------
    CalibrationError
        If a name is not a camera of the rig, no camera is fixed, or the shapes disagree.
    SolverError
        If IPOPT fails (neither converged nor stopped at an acceptable point).
    """
    options = options or FteOptions()
    unknown = list(unknown)
    moving, known = _moving_and_known(rig, unknown)
    detections, likelihood = _checked_detections(rig, detections, likelihood)
    timings: dict[str, float] = {}
    if q0 is None:
        t0 = time.perf_counter()
        q0 = _known_cameras_fte(skeleton, params, rig, known, detections, likelihood, fps, options)
        timings["initial_fte_s"] = time.perf_counter() - t0
    q0 = np.asarray(q0, dtype=float)
    if q0.shape != (len(detections), skeleton.n_dof):
        raise CalibrationError(
            f"q0 must have shape ({len(detections)}, {skeleton.n_dof}), got {q0.shape}"
        )
    problem = _CameraTrajectory(
        skeleton, params, rig, moving, detections, likelihood, fps, options, estimate_focal
    )
    sol, stats = _solve(problem, q0, max_iter, verbose, timings)
    x = np.asarray(sol["x"]).ravel()
    q, new_rig = problem.unpack(x)
    result = problem.refinement(q0, q, new_rig, unknown)
    result.status = str(stats.get("return_status", "unknown"))
    result.iterations = int(stats.get("iter_count", -1))
    result.objective = float(sol["f"])
    result.timings = timings
    log.info("refinement: %s in %d iterations", result.status, result.iterations)
    return new_rig, result


def _moving_and_known(rig: CameraRig, unknown: list[str]) -> tuple[list[int], list[int]]:
    """Rig indices of the cameras to refine and of those that stay fixed."""
    names = rig.names
    missing = [n for n in unknown if n not in names]
    if missing or not unknown:
        raise CalibrationError(f"cameras to refine {unknown} must be among the rig's {names}")
    moving = [names.index(n) for n in unknown]
    known = [i for i in range(len(names)) if i not in moving]
    if not known:
        raise CalibrationError("at least one camera must stay fixed to define the world frame")
    return moving, known


def _checked_detections(
    rig: CameraRig, detections: np.ndarray, likelihood: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Detections ``(N, C, M, 2)`` and likelihoods ``(N, C, M)`` as floats, shapes checked."""
    detections = np.asarray(detections, dtype=float)
    likelihood = np.asarray(likelihood, dtype=float)
    if (
        detections.ndim != 4
        or detections.shape[1] != len(rig)
        or likelihood.shape != detections.shape[:3]
    ):
        raise CalibrationError(
            f"detections {detections.shape} and likelihood {likelihood.shape} do not match the "
            f"{len(rig)} cameras"
        )
    return detections, likelihood


def _known_cameras_fte(
    skeleton: Skeleton,
    params: SegmentParameters,
    rig: CameraRig,
    known: list[int],
    detections: np.ndarray,
    likelihood: np.ndarray,
    fps: float,
    options: FteOptions,
) -> np.ndarray:
    """Coordinates ``(N, n_dof)`` of the FTE with the fixed cameras alone (the starting point)."""
    known_rig = CameraRig([rig[i] for i in known])
    log.info("FTE of the known cameras %s", ", ".join(known_rig.names))
    first = fit_fte(
        skeleton, params, known_rig, detections[:, known], likelihood[:, known], fps, options
    )
    return first.q


@dataclass
class _CameraTrajectory:
    """The joint NLP: every frame's coordinates, the moving cameras' poses (and focal lengths).

    Its variables are ``vec(Q)`` (``n_dof x N``), then per moving camera a Gibbs vector ``a``
    (rotation ``cayley(a) @ R0``) and a centre ``c`` (``t = -R c``), then (with
    ``estimate_focal``) a log focal scale ``s`` (``f = f0 exp(s)``).
    """

    skeleton: Skeleton
    params: SegmentParameters
    rig: CameraRig
    moving: list[int]
    detections: np.ndarray
    likelihood: np.ndarray
    fps: float
    options: FteOptions
    estimate_focal: bool

    @property
    def n_frames(self) -> int:
        return len(self.detections)

    @property
    def n_camera_variables(self) -> int:
        return (7 if self.estimate_focal else 6) * len(self.moving)

    def nlp(self) -> dict[str, ca.MX]:
        """The CasADi NLP ``{"x": variables, "f": FTE cost}``."""
        n_mov = len(self.moving)
        qmat = ca.MX.sym("Q", self.skeleton.n_dof, self.n_frames)
        gibbs = ca.MX.sym("a", 3, n_mov)
        centre = ca.MX.sym("c", 3, n_mov)
        log_focal = ca.MX.sym("s", 1, n_mov)
        cost = self._cost(qmat, self._camera_matrix(gibbs, centre, log_focal))
        parts = [ca.vec(qmat), ca.vec(gibbs), ca.vec(centre)]
        if self.estimate_focal:
            parts.append(ca.vec(log_focal))
        return {"x": ca.vertcat(*parts), "f": cost}

    def _camera_matrix(self, gibbs: ca.MX, centre: ca.MX, log_focal: ca.MX) -> ca.MX:
        """Camera parameters ``(N_CAMERA_PARAMS, C)``: fixed columns, symbolic moving ones."""
        base = self.rig.params().T  # (N_CAMERA_PARAMS, C)
        columns = []
        for c in range(len(self.rig)):
            if c not in self.moving:
                columns.append(ca.DM(base[:, c]))
                continue
            j = self.moving.index(c)
            rot = cayley_rotation(gibbs[:, j]) @ ca.DM(self.rig[c].rotation)
            head = ca.DM(base[:9, c])
            if self.estimate_focal:
                scale = ca.exp(log_focal[0, j])
                head = ca.vertcat(head[0] * scale, head[1] * scale, head[2:])
            columns.append(ca.vertcat(head, ca.reshape(rot.T, 9, 1), -rot @ centre[:, j]))
        return ca.horzcat(*columns)

    def _cost(self, qmat: ca.MX, cams: ca.MX) -> ca.MX:
        """The FTE cost: robust reprojection over all cameras, motion and pose priors."""
        skeleton, rig, options = self.skeleton, self.rig, self.options
        weights = reprojection_weights(skeleton, rig, self.likelihood, self.detections, options)
        y = np.where(weights[..., None] > 0, self.detections, 0.0).reshape(-1, 2).T
        per_frame = reprojection_cost_function(skeleton, rig.models, options.loss_thresholds)
        reproj = frame_map(per_frame, self.n_frames)(
            qmat,
            cams,
            ca.DM(y),
            ca.DM(weights.reshape(1, -1)),
            ca.DM(self.params.length),
            ca.DM(self.params.radius),
        )
        priors = np.split(prior_weights(skeleton, options), 2)
        return ca.sum2(reproj) + prior_cost(qmat, *priors, self.fps)

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Lower and upper bounds of the variables: joint limits, cameras free."""
        lbq, ubq = coordinate_bounds(self.skeleton, self.n_frames)
        free = np.full(self.n_camera_variables, 1e20)
        return np.concatenate([lbq, -free]), np.concatenate([ubq, free])

    def initial(self, q0: np.ndarray) -> np.ndarray:
        """Starting point: ``q0`` and the cameras as given (``a = 0``, their centres, ``s = 0``)."""
        n_mov = len(self.moving)
        centres = np.stack([self.rig[c].center for c in self.moving], axis=1)
        return np.concatenate(
            [q0.ravel(), np.zeros(3 * n_mov), centres.ravel("F")]
            + ([np.zeros(n_mov)] if self.estimate_focal else [])
        )

    def unpack(self, x: np.ndarray) -> tuple[np.ndarray, CameraRig]:
        """Coordinates ``(N, n_dof)`` and the rig with the moving cameras at ``x``."""
        n_dof, n_mov = self.skeleton.n_dof, len(self.moving)
        q = x[: n_dof * self.n_frames].reshape(self.n_frames, n_dof)
        rest = x[n_dof * self.n_frames :]
        a = rest[: 3 * n_mov].reshape(n_mov, 3)
        c_out = rest[3 * n_mov : 6 * n_mov].reshape(n_mov, 3)
        out = list(self.rig.cameras)
        for j, c in enumerate(self.moving):
            cam = self.rig[c]
            rot = cayley_rotation(a[j]) @ cam.rotation
            matrix = cam.matrix.copy()
            if self.estimate_focal:
                scale = float(np.exp(rest[6 * n_mov + j]))
                matrix[0, 0] *= scale
                matrix[1, 1] *= scale
            out[c] = replace(cam, rotation=rot, translation=-rot @ c_out[j], matrix=matrix)
        return q, CameraRig(out)

    def refinement(
        self, q0: np.ndarray, q: np.ndarray, new_rig: CameraRig, unknown: list[str]
    ) -> TrajectoryRefinement:
        """The outcome (without solver statistics): positions, per-camera medians, focals."""
        positions = marker_positions(self.skeleton, q, self.params)
        start = marker_positions(self.skeleton, q0, self.params)
        threshold = self.options.likelihood_threshold
        det, lik = self.detections, self.likelihood
        before = median_errors(self.rig, start, det, lik, threshold)
        after = median_errors(new_rig, positions, det, lik, threshold)
        return TrajectoryRefinement(
            q=q,
            positions=positions,
            median_px={n: after[n] for n in unknown},
            initial_median_px={n: before[n] for n in unknown},
            focal_px={new_rig.names[c]: float(new_rig[c].matrix[0, 0]) for c in self.moving},
        )


def _solve(
    problem: _CameraTrajectory,
    q0: np.ndarray,
    max_iter: int,
    verbose: bool,
    timings: dict[str, float],
) -> tuple[dict[str, ca.DM], dict[str, object]]:
    """Build and run IPOPT from ``q0``; returns the solution and the solver statistics.

    Raises
    ------
    SolverError
        If IPOPT neither converged nor stopped at an acceptable point.
    """
    nlp = problem.nlp()
    lbx, ubx = problem.bounds()
    x0 = problem.initial(q0)
    t0 = time.perf_counter()
    solver = ca.nlpsol(
        "camera_trajectory", "ipopt", nlp, ipopt_options(max_iter, problem.options.tol, verbose)
    )
    timings["build_s"] = time.perf_counter() - t0
    log.info("joint trajectory and camera NLP: %d variables", x0.size)
    t0 = time.perf_counter()
    sol = solver(x0=x0, lbx=lbx, ubx=ubx)
    timings["solve_s"] = time.perf_counter() - t0
    stats = solver.stats()
    status = str(stats.get("return_status", "unknown"))
    if not (stats.get("success", False) or status == "Solved_To_Acceptable_Level"):
        raise SolverError(
            f"camera and trajectory refinement did not converge: IPOPT returned {status} after "
            f"{stats.get('iter_count', -1)} iterations"
        )
    return sol, stats
