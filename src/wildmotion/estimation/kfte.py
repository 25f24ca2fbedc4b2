"""Kinetic full-trajectory estimation (K-FTE): kinematics, joint torques and GRF in one NLP.

Decision variables are the generalised coordinates at every frame and the ground reaction force
of every foot at every interior frame (in body weights, in the track frame of
:func:`track_rotation`: fore-aft along the running direction, lateral, up; so the prior and the
friction pyramid follow the run whatever the world axes). Velocities and accelerations are
central differences of the coordinates; the equations of motion are evaluated by inverse
dynamics at the interior frames, so the joint torques are functions of the trajectory and the
GRF, and the six unactuated base rows are the dynamics slack (penalised, weight 1e4 on body
weights squared, as the reference). Contact enters through bounds: forces only inside contact
windows, non-negative normal force, a friction pyramid, no slip of the stance foot and the foot
on the ground plane in stance (within a band) and above it in flight. The GRF prior is either
the reference's sinusoidal profile with a +-20 % band, or free (within the friction pyramid).
"""

from __future__ import annotations

import logging
import time
from dataclasses import asdict, dataclass, field, replace
from typing import Any, Literal

import casadi as ca
import numpy as np
from scipy.optimize import lsq_linear

from wildmotion.errors import SolverError
from wildmotion.estimation.contact import (
    Stance,
    contact_mask,
    infer_limb_roles,
    peak_vertical_force,
    sinusoidal_profile,
    stance_frames,
)
from wildmotion.estimation.fte import (
    FteOptions,
    add_trajectory_hessians,
    coordinate_bounds,
    prior_cost,
    prior_weights,
    reprojection_cost_function,
    reprojection_parameters,
    reprojection_term,
)
from wildmotion.estimation.hessian import (
    BlockHessianAssembler,
    block_indices,
    triu_hessian_function,
)
from wildmotion.estimation.nlp import (
    SolveStats,
    cached_solver,
    combined_stats,
    frame_map,
    ipopt_options,
)
from wildmotion.model.cameras import CameraRig
from wildmotion.model.skeleton import SegmentParameters, Skeleton
from wildmotion.skeleton.dynamics import centre_of_mass, dynamics_functions
from wildmotion.skeleton.kinematics import kinematic_functions, marker_positions

log = logging.getLogger(__name__)

GrfPrior = Literal["sinusoidal", "freeform"]

#: How far (body weights) the mean vertical GRF the bounds allow may miss 1 before
#: :func:`fit_kfte` warns (:func:`weight_support`): a trial of one stride can rise or fall a
#: little, and the sinusoidal prior's peaks come from other cheetahs.
WEIGHT_SUPPORT_TOLERANCE = 0.25

#: Fraction of a foot's stance frames with its vertical GRF on an edge of the sinusoidal band
#: from which :func:`fit_kfte` warns that the prior, not the motion, set that foot's force.
PRIOR_BOUND_WARNING = 0.5


@dataclass(frozen=True)
class KfteOptions:
    """Options of the K-FTE (on top of the kinematic :class:`FteOptions`).

    Attributes
    ----------
    friction : float
        Friction coefficient of the pyramid ``|F_fore-aft|, |F_lateral| <= mu Fz`` (track
        axes; the paper's 1.3).
    no_slip_speed : float
        Largest horizontal speed (m/s, per axis) of a stance foot.
    foot_band : float
        Stance: ``|z_foot - ground| <= foot_band``; flight: ``z_foot >= ground - foot_band`` (m).
    sinusoidal_band : float
        Relative band around the sinusoidal profile (0.2 = +-20 %).
    peak_grf_bw : dict of str to float, optional
        Peak vertical GRF (body weights) of the sinusoidal profile per foot, in place of the
        reference's speed regressions for galloping cheetahs
        (:func:`~wildmotion.estimation.contact.peak_vertical_force`): for another animal or
        gait, or where the peaks are known (e.g. from force plates of the same animal). Feet
        not named keep the regression.
    sinusoidal_zero_band_bw : float
        Half-width (body weights) of the band of a friction-polygon component whose profile is
        zero. The reference bounds each of its four horizontal components (fore, aft, left,
        right) by ``(0.8 v, 1.2 v)`` where the profile's component ``v`` is positive and by ``(-0.2,
        0.2)`` where it is zero; only the component along the profile's Fx is nonzero, so in
        stance ``Fx`` lies within ``+-(band |Fx| + zero_band)`` of the profile and ``Fy``
        within ``+-2 zero_band`` of 0 (both also within the friction pyramid).
    max_grf_bw : float
        Bound on every GRF component (body weights).
    torque_weight : float
        Weight of the squared joint torques in body-weight metres.
    slack_weight : float
        Weight of the squared dynamics slack (base rows, body weights).
    initial_slack_weight : float or None
        If set and below ``slack_weight``, a first solve with this slack weight gives the
        start of the final one. The kinematic initialisation is far from dynamically
        consistent; going there in two steps takes 80 instead of 190 IPOPT iterations on
        the kinetic trials, to the same optimum.
    grf_rate_weight : float
        Weight of the squared frame-to-frame change of the GRF (body weights): forces rise and
        fall smoothly, as force plates show, instead of absorbing marker noise as spikes. Too
        large a weight biases the impulse low (100 underestimated the vertical impulse of a
        synthetic gallop by 37 %; 10 by 3 %).
    motion_prior_scale : float
        Multiplier of ``fte.motion_prior_weight`` in the K-FTE: the equations of motion carry
        most of the smoothing there, so its constant-acceleration prior is weaker than the
        kinematic FTE's.
    retime_auto_contacts : bool
        Shift contact windows whose source is ``auto_detected`` (found on another
        reconstruction) by up to half their length to where the kinematic FTE has the foot
        down (:func:`~wildmotion.estimation.contact.retime_stance`); measured windows (e.g.
        ``force_plate``) are never moved.
    fte : FteOptions
        Options of the kinematic part (detection filter, reprojection cost, pose prior, the
        initial FTE) and the IPOPT iteration limit and tolerance of every solve.
    """

    friction: float = 1.3
    no_slip_speed: float = 1.0
    foot_band: float = 0.05
    sinusoidal_band: float = 0.2
    peak_grf_bw: dict[str, float] | None = None
    sinusoidal_zero_band_bw: float = 0.2
    max_grf_bw: float = 5.0
    torque_weight: float = 1.0
    slack_weight: float = 1e4
    initial_slack_weight: float | None = 1e2
    grf_rate_weight: float = 10.0
    motion_prior_scale: float = 0.1
    retime_auto_contacts: bool = True
    fte: FteOptions = field(default_factory=FteOptions)

    def to_dict(self) -> dict[str, Any]:
        """Options as a plain dict (for provenance)."""
        return asdict(self)


@dataclass
class KfteResult:
    """Result of :func:`fit_kfte` (forces in N, torques in N m; NaN at the two end frames).

    ``grf`` and ``profile`` are in world axes; ``heading`` is the unit horizontal running
    direction that set the track frame of the GRF variables (:func:`track_rotation`).
    ``prior_bound_frames`` (sinusoidal prior only) is :func:`prior_bound_frames` of the
    solution.
    """

    q: np.ndarray
    positions: np.ndarray
    grf: np.ndarray
    torque: np.ndarray
    slack: np.ndarray
    contact: np.ndarray
    profile: np.ndarray | None
    stances: list[Stance]
    body_weight: float
    speed: float
    heading: np.ndarray
    weight_support: tuple[float, float]
    prior_bound_frames: dict[str, dict[str, int]] | None
    stats: SolveStats
    timings: dict[str, float]


def _frame_functions(skeleton: Skeleton) -> tuple[ca.Function, ca.Function]:
    """Per-frame dynamics and the feet's kinematics.

    Dynamics: ``(q-, q, q+, f, length, mass, radius, fps, heading) -> (base, tau)``, with the
    GRF ``f`` (body weights) in the track frame of :func:`track_rotation` and the base rows
    and torques in body weights (metres).
    """
    n_dof, n_links, n_feet = skeleton.n_dof, len(skeleton.links), len(skeleton.feet)
    qm, q, qp = (ca.SX.sym(n, n_dof) for n in ("q_prev", "q", "q_next"))
    f = ca.SX.sym("f", 3, n_feet)
    length, mass, radius = (ca.SX.sym(n, n_links) for n in ("length", "mass", "radius"))
    fps = ca.SX.sym("fps")
    heading = ca.SX.sym("heading", 2)
    weight = ca.sum1(mass) * skeleton.gravity
    qd = (qp - qm) * fps / 2
    qdd = (qp - 2 * q + qm) * fps**2
    f_world = track_rotation(heading) @ f
    tau = dynamics_functions(skeleton).inverse_dynamics(
        q, qd, qdd, length, mass, radius, f_world * weight
    )
    dyn = ca.Function(
        "frame_dynamics",
        [qm, q, qp, f, length, mass, radius, fps, heading],
        [tau[:6] / weight, tau[6:] / weight],
        ["q_prev", "q", "q_next", "f", "length", "mass", "radius", "fps", "heading"],
        ["slack_bw", "torque_bwm"],
    )
    feet = kinematic_functions(skeleton).feet
    return dyn, feet


def track_rotation(heading: Any) -> Any:
    """Rotation from the track frame (fore-aft along ``heading``, left, up) to the world.

    Parameters
    ----------
    heading : numpy.ndarray or casadi.SX
        Unit horizontal running direction ``(hx, hy)`` in world axes.

    Returns
    -------
    numpy.ndarray or casadi.SX
        ``(3, 3)`` matrix whose columns are the track axes in world coordinates.
    """
    hx, hy = heading[0], heading[1]
    if isinstance(heading, ca.SX | ca.MX):
        return ca.vertcat(ca.horzcat(hx, -hy, 0), ca.horzcat(hy, hx, 0), ca.horzcat(0, 0, 1))
    return np.array([[hx, -hy, 0.0], [hy, hx, 0.0], [0.0, 0.0, 1.0]])


def running_heading(com_velocity: np.ndarray) -> np.ndarray:
    """Unit horizontal direction of the mean centre-of-mass velocity (``+x`` if at rest)."""
    mean = np.asarray(com_velocity, dtype=float)[:, :2].mean(axis=0)
    norm = float(np.linalg.norm(mean))
    return mean / norm if norm > 1e-6 else np.array([1.0, 0.0])


def _grf_rate_cost(fmat: Any, weight: Any) -> Any:
    """Penalty on the frame-to-frame change of every GRF component (body weights)."""
    return weight * ca.sumsqr(fmat[:, 1:] - fmat[:, :-1])


def _kfte_solver(
    skeleton: Skeleton,
    n_frames: int,
    models: tuple[str, ...],
    thresholds: tuple[float, float, float],
    ipopt: dict[str, Any],
) -> ca.Function:
    n_dof, n_links, n_feet = skeleton.n_dof, len(skeleton.links), len(skeleton.feet)
    inner = n_frames - 2
    qmat = ca.MX.sym("Q", n_dof, n_frames)
    fmat = ca.MX.sym("F", 3 * n_feet, inner)
    reproj = reprojection_term(skeleton, qmat, models, thresholds)
    p_len = reproj.params[3]
    p_rad = reproj.params[4]
    p_mass = ca.MX.sym("mass", n_links)
    p_prior = ca.MX.sym("prior", n_dof)
    p_pose = ca.MX.sym("pose", n_dof)
    p_fps = ca.MX.sym("fps")
    p_w = ca.MX.sym("weights", 3)  # torque, slack, GRF rate
    p_mu = ca.MX.sym("mu")
    p_heading = ca.MX.sym("heading", 2)
    dyn, feet = _frame_functions(skeleton)
    sx_in = dyn.sx_in()
    sx_w = ca.SX.sym("w", 2)
    slack_sx, tau_sx = dyn(*sx_in)
    frame_cost = ca.Function(
        "dynamics_cost",
        [*sx_in, sx_w],
        [sx_w[0] * ca.sumsqr(tau_sx) + sx_w[1] * ca.sumsqr(slack_sx)],
    )
    f_frames = ca.reshape(fmat, 3, n_feet * inner)
    dyn_inputs = (qmat[:, :-2], qmat[:, 1:-1], qmat[:, 2:], f_frames, p_len, p_mass, p_rad, p_fps)
    dyn_cost = frame_cost.map(inner, "serial")(*dyn_inputs, p_heading, p_w[:2])
    cost = (
        reproj.cost
        + prior_cost(qmat, p_prior, p_pose, p_fps)
        + ca.sum2(dyn_cost)
        + _grf_rate_cost(fmat, p_w[2])
    )
    # constraints: foot height (all frames), foot horizontal velocity (frames 1..N-1), friction
    foot = feet.map(n_frames, "serial")(qmat, p_len, p_rad)  # 3 x (n_feet * N)
    fz = ca.reshape(foot[2, :], n_feet, n_frames)
    fx = ca.reshape(foot[0, :], n_feet, n_frames)
    fy = ca.reshape(foot[1, :], n_feet, n_frames)
    vx = (fx[:, 1:] - fx[:, :-1]) * p_fps
    vy = (fy[:, 1:] - fy[:, :-1]) * p_fps
    grf = ca.reshape(fmat, 3, n_feet * inner)
    gx, gy, gz = grf[0, :], grf[1, :], grf[2, :]
    friction = ca.vertcat(p_mu * gz - gx, p_mu * gz + gx, p_mu * gz - gy, p_mu * gz + gy)
    g = ca.vertcat(ca.vec(fz), ca.vec(vx), ca.vec(vy), ca.vec(friction))
    p = ca.vertcat(
        *[ca.vec(s) for s in reproj.params], p_mass, p_prior, p_pose, p_fps, p_w, p_mu, p_heading
    )
    x = ca.vertcat(ca.vec(qmat), ca.vec(fmat))

    # exact Hessian of the Lagrangian from per-frame symbolic Hessians (see hessian.py)
    lam_f = ca.MX.sym("lam_f")
    lam_g = ca.MX.sym("lam_g", g.numel())
    n_q = n_dof * n_frames
    asm = BlockHessianAssembler(x.numel())
    q_index = np.arange(n_q).reshape(n_frames, n_dof).T  # (n_dof, N)

    dyn_h, r, c = triu_hessian_function(frame_cost, 4)
    f_index = n_q + np.arange(3 * n_feet * inner).reshape(inner, 3 * n_feet).T
    idx = np.vstack([q_index[:, :-2], q_index[:, 1:-1], q_index[:, 2:], f_index])
    vals = frame_map(dyn_h, inner)(*dyn_inputs, p_heading, p_w[:2])
    asm.add(lam_f * vals, *block_indices(r, c, idx))

    rep_h = triu_hessian_function(reprojection_cost_function(skeleton, models, thresholds), 1)
    add_trajectory_hessians(asm, qmat, lam_f, rep_h, reproj.params, (p_prior, p_pose, p_fps))

    f_sx = ca.SX.sym("F", 3 * n_feet, inner)
    w_sx = ca.SX.sym("w")
    rate_fn = ca.Function("grf_rate", [f_sx, w_sx], [_grf_rate_cost(f_sx, w_sx)])
    rate_h, r, c = triu_hessian_function(rate_fn, 1)
    asm.add(lam_f * rate_h(fmat, p_w[2]), r + n_q, c + n_q)

    q1 = ca.SX.sym("q", n_dof)
    mu = ca.SX.sym("mu", 3, n_feet)
    len_sx, rad_sx = ca.SX.sym("length", n_links), ca.SX.sym("radius", n_links)
    feet_lag = ca.Function(
        "feet_lagrangian", [q1, mu, len_sx, rad_sx], [ca.dot(mu, feet(q1, len_sx, rad_sx))]
    )
    feet_h, r, c = triu_hessian_function(feet_lag, 1)
    n_h, n_v = n_feet * n_frames, n_feet * (n_frames - 1)
    lam_h = ca.reshape(lam_g[:n_h], n_feet, n_frames)
    zero = ca.MX.zeros(n_feet, 1)
    mus = []
    for i in range(2):
        lam_v = ca.reshape(lam_g[n_h + i * n_v : n_h + (i + 1) * n_v], n_feet, n_frames - 1)
        mus.append(p_fps * (ca.horzcat(zero, lam_v) - ca.horzcat(lam_v, zero)))
    mu_all = ca.vertcat(*[ca.reshape(m, 1, n_feet * n_frames) for m in (*mus, lam_h)])
    vals = feet_h.map(n_frames, "serial")(qmat, mu_all, p_len, p_rad)
    asm.add(vals, *block_indices(r, c, q_index))

    hess = ca.Function("nlp_hess_l", [x, p, lam_f, lam_g], [asm.assemble()])
    opts = dict(ipopt, hess_lag=hess)
    return ca.nlpsol("kfte", "ipopt", {"x": x, "p": p, "f": cost, "g": g}, opts)


def check_peak_grf(skeleton: Skeleton, peaks: dict[str, float] | None) -> None:
    """Check given peak forces (``KfteOptions.peak_grf_bw``): feet of the model, positive.

    Raises
    ------
    ValueError
        Naming the unknown feet or the bad values.
    """
    peaks = peaks or {}
    unknown = sorted(set(peaks) - set(skeleton.foot_names))
    if unknown:
        raise ValueError(
            f"peak GRF given for unknown feet {unknown}; the model {skeleton.name!r} has "
            f"{skeleton.foot_names}"
        )
    bad = {foot: v for foot, v in peaks.items() if not (np.isfinite(v) and v > 0)}
    if bad:
        raise ValueError(f"peak GRF must be positive body weights, got {bad}")


def grf_profile(
    skeleton: Skeleton,
    stances: list[Stance],
    n_frames: int,
    speed: float,
    fps: float,
    peaks: dict[str, float] | None = None,
) -> np.ndarray:
    """Sinusoidal prior GRF ``(n_frames, n_feet, 3)`` in body weights, one profile per stance.

    The peak vertical force of a stance is ``peaks[foot]`` (body weights) where given, else
    the speed regression of its limb and role
    (:func:`~wildmotion.estimation.contact.peak_vertical_force`).

    In the track frame (:func:`track_rotation`): x along the run, so braking is along -x.

    The reference implementation profiles only the first stance of each foot; on a single
    stride that is the same, but over several strides it would leave the later stances without
    force, which no motion can satisfy. A window cut by the start or the end of the trial and
    shorter than the speed-based stance duration (:func:`stance_frames`) is taken to continue
    outside the trial to that duration, so the frames inside get their part of the half-sine
    rather than a whole one.
    """
    peaks = peaks or {}
    check_peak_grf(skeleton, peaks)
    out = np.zeros((n_frames, len(skeleton.feet), 3))
    expected = stance_frames(speed, fps)
    limbs = {f.name: f.limb for f in skeleton.feet}
    unpaired = sorted({s.foot for s in stances if limbs[s.foot] is None} - set(peaks))
    if unpaired:
        raise ValueError(
            f"feet {unpaired} of the model {skeleton.name!r} have no limb (fore or hind); the "
            "sinusoidal prior needs one for every foot in contact (set 'limb' in the model's "
            "[[feet]]) or its peak force (peak_grf_bw), or use the freeform GRF"
        )
    for s in stances:
        if s.foot not in peaks and s.role not in ("leading", "trailing"):
            raise ValueError(
                f"contact of {s.foot} (frames {s.start}-{s.end}) has no limb role "
                "(leading/trailing) and none could be inferred from the contact order; the "
                "sinusoidal prior needs one: set its 'role' in the metadata's contacts, give "
                "its peak force (peak_grf_bw), or use the freeform GRF"
            )
        start, end = s.start, s.end
        if end - start + 1 < expected and (start <= 0) != (end >= n_frames - 1):
            if start <= 0:
                start = end - expected + 1
            else:
                end = start + expected - 1
        if s.foot in peaks:
            peak = peaks[s.foot]
        else:
            peak = peak_vertical_force(speed, s.role, limbs[s.foot])
        fz, fx = sinusoidal_profile(start, end, n_frames, peak, braking_sign=-1.0)
        j = skeleton.foot_names.index(s.foot)
        out[:, j, 2] += fz
        out[:, j, 0] += fx
    return out


def running_speed(
    skeleton: Skeleton, params: SegmentParameters, q: np.ndarray, fps: float
) -> tuple[float, np.ndarray]:
    """Running speed as the reference takes it: the mean norm of the centre-of-mass velocity.

    Parameters
    ----------
    skeleton, params : Skeleton, SegmentParameters
        Body model and segment parameters.
    q : numpy.ndarray
        ``(n_frames, n_dof)`` coordinates (e.g. the kinematic FTE's).
    fps : float
        Frame rate.

    Returns
    -------
    speed : float
        Mean speed (m/s) that sets the stance duration and the sinusoidal prior's peaks.
    com_velocity : numpy.ndarray
        ``(n_frames - 1, 3)`` centre-of-mass velocity (m/s) from forward differences.
    """
    com = centre_of_mass(skeleton, q, params.length, params.mass, params.radius)
    com_velocity = np.diff(com, axis=0) * fps
    return float(np.mean(np.linalg.norm(com_velocity, axis=1))), com_velocity


def _grf_bounds(
    mask: np.ndarray, profile: np.ndarray | None, options: KfteOptions
) -> tuple[np.ndarray, np.ndarray]:
    """Bounds ``(n_frames, n_feet, 3)`` of the GRF in body weights (zero outside contact)."""
    big = options.max_grf_bw
    if profile is None:
        lo = np.where(mask[..., None], [-big, -big, 0.0], 0.0)
        hi = np.where(mask[..., None], [big, big, big], 0.0)
        return lo, hi
    # the sinusoidal band, with the reference's semantics (see KfteOptions)
    half = options.sinusoidal_band * np.abs(profile)
    half[..., :2] += [options.sinusoidal_zero_band_bw, 2.0 * options.sinusoidal_zero_band_bw]
    lo = np.where(mask[..., None], profile - half, 0.0)
    hi = np.where(mask[..., None], profile + half, 0.0)
    return lo, hi


def weight_support(lo: np.ndarray, hi: np.ndarray) -> tuple[float, float]:
    """Range of the mean vertical GRF the bounds allow over the interior frames (body weights).

    Over whole strides the mean vertical GRF is one body weight (the animal neither rises nor
    falls on average), so a range far from 1 means the contact schedule or the prior cannot
    carry the animal (e.g. stances missing from the metadata, or a prior made for another
    speed).

    Parameters
    ----------
    lo, hi : numpy.ndarray
        ``(n_frames, n_feet, 3)`` GRF bounds (body weights).

    Returns
    -------
    tuple of float
        Lowest and highest mean of the summed vertical GRF.
    """
    inner = slice(1, lo.shape[0] - 1)
    return float(lo[inner, :, 2].sum(axis=1).mean()), float(hi[inner, :, 2].sum(axis=1).mean())


def prior_bound_frames(
    fz: np.ndarray,
    lo: np.ndarray,
    hi: np.ndarray,
    mask: np.ndarray,
    foot_names: list[str],
    tol: float = 1e-3,
) -> dict[str, dict[str, int]]:
    """Per foot, its stance frames whose vertical GRF lies on the floor or ceiling of its band.

    Where most of a stance is on an edge, the band of the GRF prior set that foot's force
    rather than the motion: the motion asks for less (floor) or more (ceiling) than the prior.

    Parameters
    ----------
    fz, lo, hi : numpy.ndarray
        ``(n, n_feet)`` vertical GRF and its bounds (body weights).
    mask : numpy.ndarray
        ``(n, n_feet)`` frames where the foot may carry load.
    foot_names : list of str
        Names of the feet.
    tol : float
        Distance (body weights) from a bound that counts as on it.

    Returns
    -------
    dict
        ``{foot: {"floor": n, "ceiling": n, "stance": n}}`` for every foot with stance frames.
    """
    out = {}
    for j, foot in enumerate(foot_names):
        on = mask[:, j]
        if on.any():
            out[foot] = {
                "floor": int(np.sum(fz[on, j] <= lo[on, j] + tol)),
                "ceiling": int(np.sum(fz[on, j] >= hi[on, j] - tol)),
                "stance": int(on.sum()),
            }
    return out


def _initial_grf(
    dyn: ca.Function,
    q: np.ndarray,
    params: SegmentParameters,
    fps: float,
    heading: np.ndarray,
    lo: np.ndarray,
    hi: np.ndarray,
) -> np.ndarray:
    """GRF (BW, track frame) that best balances the base rows of the dynamics at every frame."""
    n_frames, n_feet = q.shape[0], lo.shape[1]
    f_sym = ca.SX.sym("f", 3, n_feet)
    q_syms = [ca.SX.sym(n, q.shape[1]) for n in ("a", "b", "c")]
    base = dyn(*q_syms, f_sym, params.length, params.mass, params.radius, fps, heading)[0]
    lin = ca.Function("lin", [*q_syms, f_sym], [base, ca.jacobian(base, ca.vec(f_sym))])
    out = np.zeros((n_frames, n_feet, 3))
    for k in range(1, n_frames - 1):
        b0, a = (np.asarray(v) for v in lin(q[k - 1], q[k], q[k + 1], np.zeros((3, n_feet))))
        free = (hi[k] - lo[k]).T.ravel() > 0  # column-major (3, n_feet) order of vec(f)
        if not free.any():
            continue
        lo_k, hi_k = lo[k].T.ravel()[free], hi[k].T.ravel()[free]
        sol = lsq_linear(a[:, free], -b0.ravel(), bounds=(lo_k, hi_k + 1e-12))
        x = np.zeros(3 * n_feet)
        x[free] = sol.x
        out[k] = x.reshape(n_feet, 3)
    return out


def fit_kfte(
    skeleton: Skeleton,
    params: SegmentParameters,
    rig: CameraRig,
    detections: np.ndarray,
    likelihood: np.ndarray,
    fps: float,
    q_init: np.ndarray,
    stances: list[Stance],
    ground_height: float,
    options: KfteOptions | None = None,
    verbose: bool = False,
    prior: GrfPrior = "sinusoidal",
) -> KfteResult:
    """K-FTE of one trial, initialised from a kinematic solution.

    Parameters
    ----------
    skeleton, params, rig, detections, likelihood, fps
        As for :func:`~wildmotion.estimation.fte.fit_fte`.
    q_init : numpy.ndarray
        ``(N, n_dof)`` kinematic solution (the project's FTE).
    stances : list of Stance
        Contact windows (frame indices); limb roles are inferred where missing.
    ground_height : float
        World z of the ground plane (m).
    options : KfteOptions, optional
        Estimator options.
    verbose : bool
        Print IPOPT's per-iteration log.
    prior : {"sinusoidal", "freeform"}
        GRF prior. Sinusoidal: GRF within ``options.sinusoidal_band`` of the speed-based
        half-sine profile. Freeform: GRF free inside the contact windows.

    Raises
    ------
    SolverError
        If IPOPT does not converge.
    ValueError
        If the contact windows cannot be used.
    """
    options = options or KfteOptions()
    max_iter, tol = options.fte.max_iter, options.fte.tol
    n_frames, n_dof, n_feet = q_init.shape[0], skeleton.n_dof, len(skeleton.feet)
    if n_frames < 5:
        raise ValueError("K-FTE needs at least 5 frames")
    unknown = sorted({s.foot for s in stances} - set(skeleton.foot_names))
    if unknown:
        raise ValueError(
            f"contacts name unknown feet {unknown}; the model has {skeleton.foot_names}"
        )
    if not stances:
        raise ValueError("K-FTE needs contact windows (metadata.json 'contacts')")
    stances = infer_limb_roles(stances, skeleton.limb_pairs(), n_frames)
    timings: dict[str, float] = {}
    weight = params.total_mass * skeleton.gravity

    speed, com_vel = running_speed(skeleton, params, q_init, fps)
    # the GRF variables, their bounds and the friction pyramid are in the track frame: x along
    # the running direction (braking is -x there), y to the left, z up
    heading = running_heading(com_vel)
    to_world = track_rotation(heading)
    mask = contact_mask(stances, skeleton.foot_names, n_frames)
    profile = None
    if prior == "sinusoidal":
        profile = grf_profile(skeleton, stances, n_frames, speed, fps, options.peak_grf_bw)
        mask = mask & (profile[..., 2] > 0)
    elif prior != "freeform":
        raise ValueError(f"unknown GRF prior {prior!r}; sinusoidal or freeform")
    lo_f, hi_f = _grf_bounds(mask, profile, options)
    support = weight_support(lo_f, hi_f)
    if not support[0] - WEIGHT_SUPPORT_TOLERANCE <= 1.0 <= support[1] + WEIGHT_SUPPORT_TOLERANCE:
        log.warning(
            "the contact windows and the %s GRF prior let the feet carry %.2f-%.2f body weights "
            "on average over the trial, far from the animal's 1: check the contact windows; "
            "the K-FTE will bend the motion to fit them",
            prior,
            *support,
        )

    ipopt = ipopt_options(max_iter, tol, verbose)
    key = (
        "kfte",
        skeleton.name,
        n_frames,
        rig.models,
        options.fte.loss_thresholds,
        max_iter,
        tol,
        verbose,
    )
    solver = cached_solver(
        key,
        skeleton,
        lambda: _kfte_solver(skeleton, n_frames, rig.models, options.fte.loss_thresholds, ipopt),
    )
    dyn, _ = _frame_functions(skeleton)

    t0 = time.perf_counter()
    f0 = _initial_grf(dyn, q_init, params, fps, heading, lo_f, hi_f)
    timings["grf_init_s"] = time.perf_counter() - t0

    inner = slice(1, n_frames - 1)
    prior_w = prior_weights(
        skeleton,
        replace(
            options.fte,
            motion_prior_weight=options.fte.motion_prior_weight * options.motion_prior_scale,
        ),
    )
    fixed = [
        reprojection_parameters(skeleton, params, rig, detections, likelihood, options.fte),
        params.mass,
        prior_w,
        [fps],
    ]

    def parameters(slack_weight: float) -> np.ndarray:
        weights = [options.torque_weight, slack_weight, options.grf_rate_weight]
        return np.concatenate([*fixed, weights, [options.friction], heading])

    lbq, ubq = coordinate_bounds(skeleton, n_frames)
    lbx = np.concatenate([lbq, lo_f[inner].ravel()])
    ubx = np.concatenate([ubq, hi_f[inner].ravel()])
    q0 = np.clip(q_init, skeleton.lower + 1e-6, skeleton.upper - 1e-6)
    x0 = np.concatenate([q0.ravel(), np.clip(f0[inner], lo_f[inner], hi_f[inner]).ravel()])

    band, inf = options.foot_band, 1e20
    stance_any = mask | contact_mask(stances, skeleton.foot_names, n_frames)
    lb_h = np.where(stance_any, -band, -band).T.ravel("F") + ground_height
    ub_h = np.where(stance_any, band, inf).T.ravel("F") + ground_height
    both = stance_any[1:] & stance_any[:-1]
    eps = options.no_slip_speed
    lb_v = np.where(both, -eps, -inf).T.ravel("F")
    ub_v = np.where(both, eps, inf).T.ravel("F")
    n_fric = 4 * n_feet * (n_frames - 2)
    lbg = np.concatenate([lb_h, lb_v, lb_v, np.zeros(n_fric)])
    ubg = np.concatenate([ub_h, ub_v, ub_v, np.full(n_fric, inf)])

    # the kinematic start is far from dynamically consistent: reach the final slack weight
    # from the optimum of a smaller one
    slack_weights = [options.slack_weight]
    first = options.initial_slack_weight
    if first is not None and first < options.slack_weight:
        slack_weights.insert(0, first)
    stages = []
    x = x0
    for weight_k in slack_weights:
        x, stage = solver.solve(x, parameters(weight_k), lbx, ubx, lbg=lbg, ubg=ubg)
        log.info(
            "K-FTE with slack weight %g: %s in %d iterations",
            weight_k,
            stage.status,
            stage.iterations,
        )
        stages.append(stage)
    stats = combined_stats(stages)
    timings.update(build_s=stats.build_time_s, solve_s=stats.solve_time_s)
    if not stats.success:
        raise SolverError(
            f"K-FTE did not converge: IPOPT returned {stats.status} after {stats.iterations} "
            f"iterations (max_iter={max_iter}); nothing was written"
        )
    q = x[: n_dof * n_frames].reshape(n_frames, n_dof)
    f_in = x[n_dof * n_frames :].reshape(n_frames - 2, n_feet, 3)
    slack_bw, tau_bwm = dyn.map(n_frames - 2)(
        q[:-2].T,
        q[1:-1].T,
        q[2:].T,
        f_in.reshape(-1, 3).T,
        params.length,
        params.mass,
        params.radius,
        fps,
        heading,
    )
    bound_frames = None
    if profile is not None:
        bound_frames = prior_bound_frames(
            f_in[..., 2], lo_f[inner, :, 2], hi_f[inner, :, 2], mask[inner], skeleton.foot_names
        )
        held = []
        for foot, n in bound_frames.items():
            edge = max(("floor", "ceiling"), key=lambda e: n[e])
            if n[edge] >= PRIOR_BOUND_WARNING * n["stance"]:
                held.append(f"{foot} ({edge}, {n[edge]}/{n['stance']} stance frames)")
        if held:
            log.warning(
                "the sinusoidal prior's band sets the vertical GRF of %s: the motion asks for "
                "less (floor) or more (ceiling) force than the prior allows, so these forces "
                "come from the prior; compare with --method kfte-freeform",
                ", ".join(held),
            )
    grf = np.full((n_frames, n_feet, 3), np.nan)
    grf[inner] = f_in @ to_world.T * weight
    torque = np.full((n_frames, n_dof - 6), np.nan)
    torque[inner] = np.asarray(tau_bwm).T * weight
    slack = np.full((n_frames, 6), np.nan)
    slack[inner] = np.asarray(slack_bw).T * weight
    return KfteResult(
        q=q,
        positions=marker_positions(skeleton, q, params),
        grf=grf,
        torque=torque,
        slack=slack,
        contact=mask,
        profile=None if profile is None else profile @ to_world.T * weight,
        stances=stances,
        body_weight=weight,
        speed=speed,
        heading=heading,
        weight_support=support,
        prior_bound_frames=bound_frames,
        stats=stats,
        timings=timings,
    )
