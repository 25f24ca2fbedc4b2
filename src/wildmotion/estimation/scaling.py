"""Segment lengths measured on a recording: a template's links scaled to its detections.

``wildmotion model init`` measures a body on its own recording, as OpenSim users scale a
generic model on marker data, but on the 2D detections themselves: the kinematic FTE's cost
(robust reprojection of every detection in every camera, its motion and pose priors), summed
over the trials, with the links' lengths as variables too, one for each mirror pair (left and
right equal, :func:`mirror_groups`). Robust triangulation alone is not enough: where a rig
sees one side of the animal from far away (the shared kinetic trials' far-side cameras), the
triangulated points of that side are off by centimetres, while the FTE's fit of the whole
body through all the detections is not. A link that no marker measures keeps the template's
proportion to the rest of the body: each link's log-scale is pulled (weakly, by
:data:`SCALE_PRIOR_SD`) towards one common log-scale.

How well each length is determined is measured frame by frame: each frame's own best length
of a link (one Gauss-Newton step of that frame's cost from the common solution) gives a
distribution over the frames, summarised by its median, its robust spread (1.4826 times the
median absolute deviation) and the number of frames that see the link.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import casadi as ca
import numpy as np

from wildmotion.errors import SolverError
from wildmotion.estimation.fte import (
    FteOptions,
    coordinate_bounds,
    prior_cost,
    prior_weights,
    reprojection_cost_function,
    reprojection_parameters,
    reprojection_term,
)
from wildmotion.estimation.nlp import ipopt_options, ipopt_solver, stop_on_signals
from wildmotion.model.cameras import CameraRig
from wildmotion.model.detections import used_detections
from wildmotion.model.skeleton import SegmentParameters, Skeleton
from wildmotion.skeleton.kinematics import marker_positions

log = logging.getLogger(__name__)

#: Standard deviation of a link's log-scale about the common one (a weak pull: 30 %).
SCALE_PRIOR_SD = 0.3

_SIDES = {"l": "r", "r": "l", "L": "R", "R": "L"}


def mirror_groups(names: list[str]) -> list[tuple[int, ...]]:
    """Links grouped with their mirror image (one group per link without one).

    Two links mirror each other where their names differ in one character, ``l``/``r`` or
    ``L``/``R`` (``UFL``/``UFR``, ``l_thigh``/``r_thigh``).
    """
    index = {n: i for i, n in enumerate(names)}
    groups: list[tuple[int, ...]] = []
    seen: set[int] = set()
    for i, name in enumerate(names):
        if i in seen:
            continue
        mate = None
        for k, ch in enumerate(name):
            if ch in _SIDES:
                other = name[:k] + _SIDES[ch] + name[k + 1 :]
                if other in index and other != name:
                    mate = index[other]
                    break
        group = (i,) if mate is None or mate in seen else (i, mate)
        seen.update(group)
        groups.append(group)
    return groups


@dataclass
class TrialData:
    """What the length fit needs of one trial.

    Attributes
    ----------
    rig : CameraRig
        Its cameras.
    detections : numpy.ndarray
        ``(N, C, M, 2)`` pixels, NaN where missing.
    likelihood : numpy.ndarray
        ``(N, C, M)`` confidences.
    fps : float
        Frame rate (Hz).
    q_start : numpy.ndarray
        ``(N, n_dof)`` starting coordinates.
    """

    rig: CameraRig
    detections: np.ndarray
    likelihood: np.ndarray
    fps: float
    q_start: np.ndarray


@dataclass
class LengthFit:
    """Segment lengths fitted to triangulated keypoints.

    Attributes
    ----------
    length : numpy.ndarray
        ``(n_links,)`` lengths (m), mirror links equal.
    groups : list of tuple of int
        The links of each length (mirror pairs together).
    frame_median, spread : numpy.ndarray
        ``(n_groups,)`` the median and robust spread (1.4826 MAD) of the frames' own best
        lengths (m); NaN where no frame measures the group.
    n_frames : numpy.ndarray
        ``(n_groups,)`` frames that measure each group.
    measured : numpy.ndarray
        ``(n_groups,)`` whether the recording measures the group (else: the template's
        proportion).
    scale : float
        The common scale relative to the starting lengths.
    residual_px : float
        Median reprojection residual of the used detections (px).
    frames_used : int
        Frames of the fit.
    iterations : int
        IPOPT iterations.
    q : list of numpy.ndarray
        Each trial's fitted coordinates.
    """

    length: np.ndarray
    groups: list[tuple[int, ...]]
    frame_median: np.ndarray
    spread: np.ndarray
    n_frames: np.ndarray
    measured: np.ndarray
    scale: float
    residual_px: float
    frames_used: int
    iterations: int
    q: list[np.ndarray]


def initial_scale(skeleton: Skeleton, params: SegmentParameters, points: list[np.ndarray]) -> float:
    """A first overall scale of the model to the points.

    The points' spread about their centre over the model's (at zero angles), the median over
    the frames (1 where no frame has 3 points).
    """
    rest = marker_positions(skeleton, np.zeros((1, skeleton.n_dof)), params)[0]
    ratios = []
    for frame in (f for p in points for f in p):
        seen = np.isfinite(frame).all(axis=1)
        if seen.sum() < 3:
            continue
        obs = frame[seen] - frame[seen].mean(axis=0)
        mod = rest[seen] - rest[seen].mean(axis=0)
        ratios.append(np.sqrt((obs**2).sum() / max((mod**2).sum(), 1e-12)))
    return float(np.median(ratios)) if ratios else 1.0


def fit_segment_lengths(
    skeleton: Skeleton,
    base: SegmentParameters,
    radius_fraction: np.ndarray,
    trials: list[TrialData],
    options: FteOptions | None = None,
    max_iter: int = 300,
) -> LengthFit:
    """Fit the links' lengths, and every frame's pose, to the trials' 2D detections.

    The kinematic FTE's cost (robust reprojection of every detection, the constant
    acceleration and pose priors: :func:`wildmotion.estimation.fte.reprojection_term`,
    :func:`wildmotion.estimation.fte.prior_cost`), summed over the trials, with one length per
    mirror group shared by all of them as a variable too, plus the weak pull of each group's
    log-scale towards the common one (:data:`SCALE_PRIOR_SD`).

    Parameters
    ----------
    skeleton : Skeleton
        The template, its markers those of the trials.
    base : SegmentParameters
        The starting lengths (their proportions are also the prior's).
    radius_fraction : numpy.ndarray
        ``(n_links,)`` each link's radius over its length (offsets may use the radius).
    trials : list of TrialData
        Each trial's rig, detections, likelihoods, frame rate and starting coordinates (e.g.
        its FTE with the starting lengths).
    options : FteOptions, optional
        The FTE's options (likelihood threshold, sigmas, loss, priors).
    max_iter : int
        IPOPT iterations at most.

    Returns
    -------
    LengthFit
        The lengths and how well each is determined.

    Raises
    ------
    SolverError
        If the fit fails.
    """
    options = options or FteOptions()
    n_links, n_dof = len(skeleton.links), skeleton.n_dof
    groups = mirror_groups(skeleton.link_names)
    n_groups = len(groups)
    member = np.zeros((n_links, n_groups))
    for g, links in enumerate(groups):
        member[list(links), g] = 1.0
    length0 = np.asarray(base.length, dtype=float)
    rho = np.asarray(radius_fraction, dtype=float)
    us = ca.MX.sym("u", n_groups)
    w = ca.MX.sym("w")
    lengths = ca.DM(length0) * ca.exp(ca.DM(member) @ us)
    radii = ca.DM(rho) * lengths
    motion, pose = np.split(prior_weights(skeleton, options), 2)
    thresholds = options.loss_thresholds
    q_syms, cost, x0, lbx, ubx, frame_data = [], 0, [], [], [], []
    lower, upper = coordinate_bounds(skeleton, 1)
    for k, trial in enumerate(trials):
        n = trial.q_start.shape[0]
        qk = ca.MX.sym(f"q{k}", n_dof, n)
        values = reprojection_parameters(
            skeleton, base, trial.rig, trial.detections, trial.likelihood, options
        )
        given = {
            name: ca.MX(ca.DM(values[name]))
            for name in ("cameras", "detections", "detection_weights")
        }
        given.update(length=lengths, radius=radii)
        cost += reprojection_term(
            skeleton, qk, trial.rig.models, thresholds, given, twice_differentiable=True
        ).cost
        cost += prior_cost(qk, motion, pose, trial.fps)
        q_syms.append(qk)
        x0.append(np.clip(trial.q_start, lower, upper).ravel())
        lbx.append(np.tile(lower, n))
        ubx.append(np.tile(upper, n))
        frame_data.append((values, trial.rig.models))
    cost += ca.sumsqr(us - w) / SCALE_PRIOR_SD**2
    x = ca.vertcat(*[ca.vec(q) for q in q_syms], us, w)
    solver = ipopt_solver(
        "segment_lengths", {"x": x, "f": cost}, ipopt_options(max_iter, 1e-6, False)
    )
    x_start = np.concatenate([*x0, np.zeros(n_groups + 1)])
    with stop_on_signals():
        sol = solver(
            x0=x_start,
            lbx=np.concatenate([*lbx, np.full(n_groups + 1, -2.0)]),
            ubx=np.concatenate([*ubx, np.full(n_groups + 1, 2.0)]),
        )
    stats = solver.stats()
    status = str(stats.get("return_status", ""))
    log.debug("segment length fit: %s after %s iterations", status, stats.get("iter_count"))
    if not stats.get("success") and status not in (
        "Solved_To_Acceptable_Level",
        "Maximum_Iterations_Exceeded",
    ):
        raise SolverError(f"the segment length fit did not converge ({status})")
    xs = np.asarray(sol["x"]).ravel()
    u_fit, w_fit = xs[-n_groups - 1 : -1], float(xs[-1])
    length = length0 * np.exp(member @ u_fit)
    fitted = SegmentParameters(base.subject, length, base.mass, rho * length)

    # per-frame determination: one Gauss-Newton step of each frame's own reprojection cost
    q_fit, offset = [], 0
    for trial in trials:
        size = trial.q_start.size
        q_fit.append(xs[offset : offset + size].reshape(trial.q_start.shape))
        offset += size
    own: list[list[np.ndarray]] = [[] for _ in range(n_groups)]
    u_sym = ca.SX.sym("u", n_groups)
    for q_k, (values, models) in zip(q_fit, frame_data, strict=True):
        per_frame = reprojection_cost_function(skeleton, models, thresholds)
        q1 = ca.SX.sym("q", n_dof)
        cams = ca.SX.sym("cams", *values["cameras"].shape)
        n_cols = len(models) * len(skeleton.markers)
        y = ca.SX.sym("y", 2, n_cols)
        wt = ca.SX.sym("w", 1, n_cols)
        ls = ca.DM(length0) * ca.exp(ca.DM(member) @ u_sym)
        c = per_frame(q1, cams, y, wt, ls, ca.DM(rho) * ls)
        terms = ca.Function(
            "frame_terms",
            [q1, u_sym, cams, y, wt],
            [ca.gradient(c, u_sym), ca.diag(ca.hessian(c, u_sym)[0])],
        )
        n = q_k.shape[0]
        grads, diags = terms.map(n)(
            q_k.T,
            ca.repmat(ca.DM(u_fit), 1, n),
            ca.repmat(ca.DM(values["cameras"]), 1, n),
            values["detections"],
            values["detection_weights"],
        )
        grads, diags = np.asarray(grads), np.asarray(diags)
        for g in range(n_groups):
            h = diags[g]
            useful = h > 1e-9
            own[g].append(length[groups[g][0]] * np.exp(-grads[g, useful] / h[useful]))
    frame_median = np.full(n_groups, np.nan)
    spread = np.full(n_groups, np.nan)
    counts = np.zeros(n_groups, dtype=int)
    for g in range(n_groups):
        values_g = np.concatenate(own[g]) if own[g] else np.zeros(0)
        values_g = values_g[np.isfinite(values_g)]
        counts[g] = values_g.size
        if values_g.size:
            frame_median[g] = float(np.median(values_g))
            spread[g] = float(1.4826 * np.median(np.abs(values_g - np.median(values_g))))
    residuals = []
    for trial, q_k in zip(trials, q_fit, strict=True):
        pixels = trial.rig.project(marker_positions(skeleton, q_k, fitted))  # (C, N, M, 2)
        used = used_detections(trial.detections, trial.likelihood, options.likelihood_threshold)
        err = np.linalg.norm(np.moveaxis(pixels, 0, 1) - trial.detections, axis=-1)
        residuals.append(err[used])
    return LengthFit(
        length=length,
        groups=groups,
        frame_median=frame_median,
        spread=spread,
        n_frames=counts,
        measured=counts > 0,
        scale=float(np.exp(w_fit)),
        residual_px=float(np.median(np.concatenate(residuals))),
        frames_used=sum(t.q_start.shape[0] for t in trials),
        iterations=int(stats.get("iter_count", 0)),
        q=q_fit,
    )
