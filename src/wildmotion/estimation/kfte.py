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
on the ground plane in stance (within a band) and above it in flight. The GRF prior
(:mod:`wildmotion.estimation.priors`: the reference's sinusoidal profile with a +-20 % band, or
free within the friction pyramid) sets the GRF bounds; the estimator itself is prior-agnostic.
The NLP's variables, parameters and constraints are laid out once, by :func:`kfte_layout`.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field, replace
from typing import Any

import casadi as ca
import numpy as np
import scipy.sparse as sp
from scipy.optimize import lsq_linear

from wildmotion.errors import SolverError
from wildmotion.estimation.contact import ContactSchedule, Stance, infer_limb_roles
from wildmotion.estimation.fte import (
    FteOptions,
    Optimum,
    add_trajectory_hessians,
    cached_reprojection_hessian,
    coordinate_bounds,
    prior_cost,
    prior_layout,
    prior_parameters,
    reprojection_layout,
    reprojection_parameters,
    reprojection_term,
)
from wildmotion.estimation.hessian import (
    BlockHessianAssembler,
    block_indices,
    sparse_dm,
    triu_hessian_function,
)
from wildmotion.estimation.kernels import function_kernel, hessian_kernel, skeleton_key
from wildmotion.estimation.nlp import (
    Block,
    CachedSolver,
    SolveStats,
    VectorLayout,
    cached_function,
    cached_solver,
    combined_stats,
    frame_map,
    ipopt_options,
    ipopt_solver,
)
from wildmotion.estimation.priors import GrfBounds, GrfPrior, GrfQuadratic, grf_prior
from wildmotion.model.cameras import CameraRig
from wildmotion.model.skeleton import SegmentParameters, Skeleton
from wildmotion.model.validation import (
    FRACTION,
    NON_NEGATIVE,
    POSITIVE,
    check_fields,
    optional,
)
from wildmotion.skeleton.dynamics import centre_of_mass, dynamics_functions
from wildmotion.skeleton.kinematics import kinematic_functions, marker_positions

log = logging.getLogger(__name__)

#: How far (body weights) the mean vertical GRF the bounds allow may miss 1 before
#: :func:`fit_kfte` warns (:func:`weight_support`): a trial of one stride can rise or fall a
#: little, and the sinusoidal prior's peaks come from other cheetahs.
WEIGHT_SUPPORT_TOLERANCE = 0.25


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
        body model's speed regressions (``[kinetics]`` of the model file; the cheetah's are the
        reference's, for galloping cheetahs): for another animal or gait, or where the peaks
        are known (e.g. from force plates of the same animal). Feet not named keep the
        regression.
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
    refine_contacts : bool
        Where the metadata has no contact windows and they are detected from the motion, let
        a first K-FTE (freeform GRF in widened windows) place each touchdown and lift-off
        (:func:`~wildmotion.estimation.contact_refine.refine_contacts`). Off by default: on
        the shared kinetic trials the kinematic detection alone is closer to the plates.
    grf_prior_file : str, optional
        Learned GRF prior file of ``kfte-learned``
        (:func:`~wildmotion.io.grf_prior.read_grf_prior`); default the package's,
        learned from the shared cheetah force plates.
    grf_prior_weight : float
        Multiplier of ``kfte-learned``'s Mahalanobis cost (1: the prior's own covariance).
        The default 1e4 was chosen on the three shared kinetic trials, each fitted with a
        prior learned on the other two (mean vertical RMSE 133 N at 1, 108 N at 100, 90 N at
        1e4; the sinusoidal prior's 91 N): at 1 the motion, whose weight support the K-FTE
        does not enforce, pulls the forces well below the plates'. Chosen on the same trials
        it was then validated on, so not an independent validation.
    force_plates : str, optional
        Force-plate table of ``kfte-measured`` (``<foot>_F{x,y,z}_N`` per camera-1 frame,
        :func:`~wildmotion.io.forceplates.load_force_plates`); default the trial's
        ``force_plates/grf.csv``.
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
    refine_contacts: bool = False
    grf_prior_file: str | None = None
    grf_prior_weight: float = 1e4
    force_plates: str | None = None
    fte: FteOptions = field(default_factory=FteOptions)

    def __post_init__(self) -> None:
        check_fields(
            self,
            {
                "friction": POSITIVE,
                "no_slip_speed": POSITIVE,
                "foot_band": POSITIVE,
                "sinusoidal_band": FRACTION,
                "sinusoidal_zero_band_bw": NON_NEGATIVE,
                "max_grf_bw": POSITIVE,
                "torque_weight": NON_NEGATIVE,
                "slack_weight": POSITIVE,
                "initial_slack_weight": optional(POSITIVE),
                "grf_rate_weight": NON_NEGATIVE,
                "motion_prior_scale": NON_NEGATIVE,
                "grf_prior_weight": NON_NEGATIVE,
            },
        )
        if not isinstance(self.fte, FteOptions):
            raise ValueError(f"KfteOptions.fte: expected FteOptions, got {self.fte!r}")

    def to_dict(self) -> dict[str, Any]:
        """Options as a plain dict (for provenance)."""
        return asdict(self)


@dataclass
class KfteResult:
    """Result of :func:`fit_kfte` (forces in N, torques in N m; NaN at the two end frames).

    ``grf`` and ``profile`` are in world axes; ``heading`` is the unit horizontal direction
    that set the track frame of the GRF variables and the friction pyramid
    (:func:`track_rotation`): the running direction, or world ``+x`` for a prior in world
    axes (measured forces); ``running_direction`` is always the running direction.
    ``prior_bound_frames`` is the GRF prior's diagnosis of the solution
    (:meth:`~wildmotion.estimation.priors.GrfPrior.diagnose`: the sinusoidal prior's stance
    frames on the edges of its band; None for the freeform prior). ``optimum``: the NLP's
    bounds and multipliers at the solution, where it was solved as one problem;
    ``grf_quadratic`` the prior's quadratic GRF cost of the whole trial, if it has one.
    ``profile`` is NaN where a track component the prior leaves free reaches the world one.
    ``profile_sd`` (a prior that has one: the learned) is ``|R| @ sd_track`` in N, ``R``
    :func:`track_rotation`, unmodelled components counted as 0 and NaN where none reaches: the
    learned prior models one horizontal component (fore-aft), so its world ``x`` and ``y`` sd
    are exact marginals and ``|hx| sd_x + |hy| sd_y`` gives the fore-aft sd back (the figures'
    band).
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
    running_direction: np.ndarray
    weight_support: tuple[float, float]
    prior_bound_frames: dict[str, dict[str, int]] | None
    stats: SolveStats
    timings: dict[str, float]
    optimum: Optimum | None = None
    grf_quadratic: GrfQuadratic | None = None
    profile_sd: np.ndarray | None = None


@dataclass(frozen=True)
class KfteLayout:
    """The three vectors of the K-FTE's NLP, each defined once (see :func:`kfte_layout`).

    Attributes
    ----------
    variables : VectorLayout
        ``q`` ``(n_dof, N)``, the coordinates one column per frame; ``grf`` ``(3 n_feet, N-2)``,
        per interior frame every foot's force (body weights, track frame).
    parameters : VectorLayout
        The reprojection's blocks (:func:`~wildmotion.estimation.fte.reprojection_layout`),
        the kinematic priors' (:func:`~wildmotion.estimation.fte.prior_layout`), then link
        masses, the weights of the torques, of the dynamics slack and of the GRF rate, the
        friction coefficient, the running heading and the GRF prior's quadratic cost
        (``grf_q_diag``, ``grf_q_off``, ``grf_q_lin``: :func:`_grf_cost`).
    constraints : VectorLayout
        ``foot_height`` ``(n_feet, N)``; ``foot_speed_x``, ``foot_speed_y`` ``(n_feet, N-1)``,
        the feet's horizontal velocities; ``friction`` ``(4, n_feet (N-2))``, the pyramid's
        faces ``mu Fz - Fx, mu Fz + Fx, mu Fz - Fy, mu Fz + Fy`` per interior frame and foot.
    """

    variables: VectorLayout
    parameters: VectorLayout
    constraints: VectorLayout


def kfte_layout(skeleton: Skeleton, n_frames: int, models: tuple[str, ...]) -> KfteLayout:
    """Layout of the K-FTE's NLP for ``n_frames`` frames seen by cameras of ``models``.

    The solver (symbols) and :func:`fit_kfte` (values, bounds, the solution) both read it.
    """
    n_dof, n_links, n_feet = skeleton.n_dof, len(skeleton.links), len(skeleton.feet)
    inner = n_frames - 2
    dynamics = VectorLayout(
        [
            Block("mass", n_links),
            Block("torque_weight"),
            Block("slack_weight"),
            Block("grf_rate_weight"),
            Block("friction"),
            Block("heading", 2),
            # the prior's quadratic GRF cost (priors.GrfQuadratic; zero for bounds-only priors)
            Block("grf_q_diag", 3 * n_feet, inner),
            Block("grf_q_off", 3 * n_feet, inner - 1),
            Block("grf_q_lin", 3 * n_feet, inner),
        ]
    )
    return KfteLayout(
        variables=VectorLayout([Block("q", n_dof, n_frames), Block("grf", 3 * n_feet, inner)]),
        parameters=reprojection_layout(skeleton, models, n_frames) + prior_layout(n_dof) + dynamics,
        constraints=VectorLayout(
            [
                Block("foot_height", n_feet, n_frames),
                Block("foot_speed_x", n_feet, n_frames - 1),
                Block("foot_speed_y", n_feet, n_frames - 1),
                Block("friction", 4, n_feet * inner),
            ]
        ),
    )


def _body_weight_dynamics(skeleton: Skeleton) -> tuple[list[ca.SX], ca.SX]:
    """Inverse dynamics in body weights as an SX expression of its own symbols.

    Returns the symbols ``[q, qd, qdd, f, length, mass, radius, heading]`` (``f`` the feet's
    ``(3, n_feet)`` GRF in body weights, track frame) and ``tau`` (``n_dof``: the six base
    rows, then the joint torques, in body weights and body-weight metres).
    """
    n_dof, n_links, n_feet = skeleton.n_dof, len(skeleton.links), len(skeleton.feet)
    q, qd, qdd = (ca.SX.sym(n, n_dof) for n in ("q", "qd", "qdd"))
    f = ca.SX.sym("f", 3, n_feet)
    length, mass, radius = (ca.SX.sym(n, n_links) for n in ("length", "mass", "radius"))
    heading = ca.SX.sym("heading", 2)
    weight = ca.sum1(mass) * skeleton.gravity
    f_world = track_rotation(heading) @ f
    tau = dynamics_functions(skeleton).inverse_dynamics(
        q, qd, qdd, length, mass, radius, f_world * weight
    )
    return [q, qd, qdd, f, length, mass, radius, heading], tau / weight


def _dynamics_hessian(skeleton: Skeleton) -> tuple[ca.Function, np.ndarray, np.ndarray]:
    """Upper-triangular Hessian of :func:`_dynamics_cost_function` in ``(q-, q, q+, f)``.

    The cost is ``tau^T W tau``: ``tau`` the inverse dynamics (base rows, torques; body
    weights) of ``u = (q, qd, qdd, f)``, ``W`` the slack weight on the base rows and the torque
    weight on the others. In ``u`` its Hessian is ``2 J^T W J + d2/du2 (lambda . tau)`` with
    ``J = d tau / du`` and ``lambda = 2 W tau`` held fixed, and the central differences
    ``qd = (q+ - q-) fps / 2``, ``qdd = (q+ - 2 q + q-) fps^2`` carry it onto the three
    frames' coordinates. The values are those of
    :func:`~wildmotion.estimation.hessian.triu_hessian_function` of the cost (to rounding)
    in under half its operations (the derivatives of the equations of motion are the cost of
    every K-FTE iteration). Returns the function (the cost's inputs), rows and columns as
    :func:`~wildmotion.estimation.hessian.triu_hessian_function` with respect to its first
    four inputs.
    """
    n_dof, n_f = skeleton.n_dof, 3 * len(skeleton.feet)
    per_frame, rows_u, cols_u = hessian_kernel(
        "dynamics_cost_hess_u", (skeleton_key(skeleton),), lambda: _dynamics_hessian_in_u(skeleton)
    )
    # u = diag(scale) T z, z = (q-, q, q+, vec(f)); the constant map of the entries in u onto
    # the upper triangle in z, T^T H T, is one sparse product (in the SX graph it took a sixth
    # of the operations)
    eye, zero = np.eye(n_dof), np.zeros((n_dof, n_dof))
    to_u = np.block(
        [
            [zero, eye, zero, np.zeros((n_dof, n_f))],
            [-eye, zero, eye, np.zeros((n_dof, n_f))],
            [eye, -2 * eye, eye, np.zeros((n_dof, n_f))],
            [np.zeros((n_f, 3 * n_dof)), np.eye(n_f)],
        ]
    )
    mapping, rows, cols = _congruence(to_u, rows_u.tolist(), cols_u.tolist())
    mx_in = per_frame.mx_in()
    fn = ca.Function("dynamics_cost_hess", mx_in, [ca.mtimes(mapping, per_frame(*mx_in))])
    return fn, rows, cols


def _dynamics_hessian_in_u(skeleton: Skeleton) -> tuple[ca.Function, np.ndarray, np.ndarray]:
    """The upper triangle of :func:`_dynamics_hessian`'s cost in ``u = (q, qd, qdd, f)``.

    Scaled to ``(q, q+ - q-, q+ - 2q + q-, f)``; the function has the cost's inputs. Returns it
    and the entries' rows and columns.
    """
    n_dof, n_f = skeleton.n_dof, 3 * len(skeleton.feet)
    symbols, tau = _body_weight_dynamics(skeleton)
    q, qd, qdd, f, length, mass, radius, heading = symbols
    fps, w = ca.SX.sym("fps"), ca.SX.sym("w", 2)
    u = ca.vertcat(q, qd, qdd, ca.vec(f))
    weights = ca.vertcat(ca.repmat(w[1], 6, 1), ca.repmat(w[0], n_dof - 6, 1))
    lam = ca.SX.sym("lam", n_dof)
    curvature = ca.Function(
        "dynamics_curvature", [*symbols, lam], [ca.hessian(ca.dot(lam, tau), u)[0]]
    )
    jac = ca.jacobian(tau, u)
    hess_u = 2 * ca.mtimes(jac.T, jac * ca.repmat(weights, 1, u.numel()))
    hess_u += curvature(*symbols, 2 * weights * tau)
    one = ca.DM.ones(n_dof)
    scale = ca.vertcat(one, ca.repmat(fps / 2, n_dof, 1), ca.repmat(fps**2, n_dof, 1))
    scale = ca.vertcat(scale, ca.DM.ones(n_f))
    upper_u = ca.triu(hess_u * ca.mtimes(scale, scale.T))  # in (q, q+ - q-, q+ - 2q + q-, f)
    in_u = ca.Function("dynamics_hess_u", [*symbols, fps, w], [upper_u.nz[:]])
    qm, qc, qp = (ca.SX.sym(n, n_dof) for n in ("q_prev", "q", "q_next"))
    frame = in_u(qc, (qp - qm) * fps / 2, (qp - 2 * qc + qm) * fps**2, *symbols[3:], fps, w)
    inputs = [qm, qc, qp, f, length, mass, radius, fps, heading, w]
    rows, cols = upper_u.sparsity().get_triplet()
    per_frame = ca.Function("dynamics_cost_hess_u", inputs, [frame])
    return per_frame, np.asarray(rows, dtype=np.int64), np.asarray(cols, dtype=np.int64)


def _dynamics_kernels(
    skeleton: Skeleton,
) -> tuple[ca.Function, tuple[ca.Function, np.ndarray, np.ndarray]]:
    """The per-frame dynamics cost and its Hessian (:func:`_dynamics_hessian`), built once."""
    cost = cached_function(
        ("dynamics_cost", skeleton.name),
        skeleton,
        lambda: function_kernel(
            "dynamics_cost",
            (skeleton_key(skeleton),),
            lambda: _dynamics_cost_function(_frame_dynamics(skeleton)),
            reverse=True,
        ),
    )
    hessian = cached_function(
        ("dynamics_hessian", skeleton.name), skeleton, lambda: _dynamics_hessian(skeleton)
    )
    return cost, hessian


def dynamics_jacobian_kernel(skeleton: Skeleton) -> ca.Function:
    """Per-frame ``(inputs of the K-FTE dynamics) -> (tau, d tau / d(q-, q, q+, vec f))``.

    ``tau`` stacks the base rows (slack) and the joint torques, in body weights (metres), as
    :func:`_frame_dynamics`; for the uncertainty's Gauss-Newton precision and delta method.
    """

    def build() -> ca.Function:
        dyn = _frame_dynamics(skeleton)
        sx = dyn.sx_in()
        slack, torque = dyn(*sx)
        tau = ca.vertcat(slack, torque)
        z = ca.vertcat(sx[0], sx[1], sx[2], ca.vec(sx[3]))
        return ca.Function("dynamics_jacobian", sx, [tau, ca.jacobian(tau, z)])

    return cached_function(
        ("dynamics_jacobian", skeleton.name),
        skeleton,
        lambda: function_kernel("dynamics_jacobian", (skeleton_key(skeleton),), build),
    )


def kfte_kernels(skeleton: Skeleton) -> list[ca.Function]:
    """The per-frame functions of the K-FTE's dynamics and contacts (see :mod:`.kernels`)."""
    cost, (hessian, _, _) = _dynamics_kernels(skeleton)
    feet, (feet_hessian, _, _) = _contact_kernels(skeleton)
    return [cost, hessian, feet, feet_hessian, dynamics_jacobian_kernel(skeleton)]


def _congruence(
    t: np.ndarray, rows: list[int], cols: list[int]
) -> tuple[ca.DM, np.ndarray, np.ndarray]:
    """The linear map of the upper-triangle entries of ``H`` to those of ``T^T H T``.

    ``H`` is symmetric with upper-triangle nonzeros at ``rows``, ``cols`` (in that order).
    Returns the sparse matrix taking them to the nonzeros of the upper triangle of
    ``T^T H T`` and those nonzeros' rows and columns.
    """
    csr = sp.csr_matrix(t)
    rows, cols = np.asarray(rows, dtype=np.int64), np.asarray(cols, dtype=np.int64)
    entry = np.arange(rows.size)
    off = rows != cols  # an off-diagonal entry stands for both halves of H
    first = np.concatenate([rows, cols[off]])
    second = np.concatenate([cols, rows[off]])
    source = np.concatenate([entry, entry[off]])
    # every (a, b) with T[first, a] != 0 and T[second, b] != 0
    n_a = np.diff(csr.indptr)[first]
    n_b = np.diff(csr.indptr)[second]
    pair = np.repeat(np.arange(first.size), n_a * n_b)
    within = np.arange(pair.size) - np.repeat(np.cumsum(n_a * n_b) - n_a * n_b, n_a * n_b)
    ka = csr.indptr[first[pair]] + within // n_b[pair]
    kb = csr.indptr[second[pair]] + within % n_b[pair]
    a, b = csr.indices[ka], csr.indices[kb]
    keep = a <= b
    weight = (csr.data[ka] * csr.data[kb])[keep]
    a, b, e = a[keep], b[keep], source[pair][keep]
    n_z = t.shape[1]
    keys, out_row = np.unique(b * n_z + a, return_inverse=True)  # column-major, as CasADi
    summed = sp.coo_matrix((weight, (out_row, e)), shape=(keys.size, rows.size)).tocsc()
    summed.sum_duplicates()
    summed.eliminate_zeros()
    coo = summed.tocoo()
    mapping = sparse_dm(coo.row, coo.col, coo.data, summed.shape)
    return mapping, (keys % n_z).astype(np.int64), (keys // n_z).astype(np.int64)


def _frame_dynamics(skeleton: Skeleton) -> ca.Function:
    """Per-frame dynamics ``(q-, q, q+, f, length, mass, radius, fps, heading) -> (base, tau)``.

    The GRF ``f`` (body weights) is in the track frame of :func:`track_rotation` and the base rows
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
    return ca.Function(
        "frame_dynamics",
        [qm, q, qp, f, length, mass, radius, fps, heading],
        [tau[:6] / weight, tau[6:] / weight],
        ["q_prev", "q", "q_next", "f", "length", "mass", "radius", "fps", "heading"],
        ["slack_bw", "torque_bwm"],
    )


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


def _grf_cost(fmat: Any, weight: Any, q_diag: Any, q_off: Any, q_lin: Any) -> Any:
    """The GRF rate penalty plus the prior's quadratic ``f^T Q f - 2 b^T f`` per component.

    ``Q`` is tridiagonal in time for each foot and component (``q_diag`` on the diagonal,
    ``q_off`` coupling a frame with the next), so the Hessian has the rate penalty's pattern;
    ``b = q_lin`` (see :class:`~wildmotion.estimation.priors.GrfQuadratic`).
    """
    quadratic = ca.sum1(ca.sum2(q_diag * fmat**2))
    quadratic += 2 * ca.sum1(ca.sum2(q_off * fmat[:, :-1] * fmat[:, 1:]))
    quadratic -= 2 * ca.sum1(ca.sum2(q_lin * fmat))
    return _grf_rate_cost(fmat, weight) + quadratic


def _dynamics_cost_function(dyn: ca.Function) -> ca.Function:
    """Per-frame ``w[0] |torques|^2 + w[1] |slack|^2`` with the inputs of ``dyn`` and ``w``."""
    sx_in = dyn.sx_in()
    sx_w = ca.SX.sym("w", 2)
    slack_sx, tau_sx = dyn(*sx_in)
    return ca.Function(
        "dynamics_cost",
        [*sx_in, sx_w],
        [sx_w[0] * ca.sumsqr(tau_sx) + sx_w[1] * ca.sumsqr(slack_sx)],
    )


def _contact_constraints(
    feet: ca.Function, x: Mapping[str, ca.MX], p: Mapping[str, ca.MX], n_feet: int
) -> dict[str, ca.MX]:
    """The constraint blocks of :func:`kfte_layout` (their bounds: :func:`_constraint_bounds`)."""
    qmat, fmat = x["q"], x["grf"]
    n_frames = qmat.shape[1]
    foot = feet.map(n_frames, "serial")(qmat, p["length"], p["radius"])  # 3 x (n_feet * N)
    fx, fy, fz = (ca.reshape(foot[i, :], n_feet, n_frames) for i in range(3))
    grf = ca.reshape(fmat, 3, fmat.numel() // 3)
    gx, gy, gz = grf[0, :], grf[1, :], grf[2, :]
    mu = p["friction"]
    return {
        "foot_height": fz,
        "foot_speed_x": (fx[:, 1:] - fx[:, :-1]) * p["fps"],
        "foot_speed_y": (fy[:, 1:] - fy[:, :-1]) * p["fps"],
        "friction": ca.vertcat(mu * gz - gx, mu * gz + gx, mu * gz - gy, mu * gz + gy),
    }


def _feet_lagrangian_hessian(
    skeleton: Skeleton,
) -> tuple[ca.Function, np.ndarray, np.ndarray]:
    """Upper-triangular Hessian in ``q`` of ``mu . feet(q)`` (``mu``: 3 x n_feet multipliers)."""
    feet = kinematic_functions(skeleton).feet
    n_links, n_feet = len(skeleton.links), len(skeleton.feet)
    q1 = ca.SX.sym("q", skeleton.n_dof)
    mu = ca.SX.sym("mu", 3, n_feet)
    len_sx, rad_sx = ca.SX.sym("length", n_links), ca.SX.sym("radius", n_links)
    feet_lag = ca.Function(
        "feet_lagrangian", [q1, mu, len_sx, rad_sx], [ca.dot(mu, feet(q1, len_sx, rad_sx))]
    )
    return triu_hessian_function(feet_lag, 1)


def _contact_kernels(
    skeleton: Skeleton,
) -> tuple[ca.Function, tuple[ca.Function, np.ndarray, np.ndarray]]:
    """The feet's positions (with their Jacobian) and :func:`_feet_lagrangian_hessian`, once."""
    feet = cached_function(
        ("feet", skeleton.name),
        skeleton,
        lambda: function_kernel(
            "feet",
            (skeleton_key(skeleton),),
            lambda: kinematic_functions(skeleton).feet,
            jacobian=True,
        ),
    )
    hessian = cached_function(
        ("feet_hessian", skeleton.name),
        skeleton,
        lambda: hessian_kernel(
            "feet_lagrangian_hess",
            (skeleton_key(skeleton),),
            lambda: _feet_lagrangian_hessian(skeleton),
        ),
    )
    return feet, hessian


def _add_constraint_hessian(
    asm: BlockHessianAssembler,
    layout: KfteLayout,
    feet_hessian: tuple[ca.Function, np.ndarray, np.ndarray],
    x: Mapping[str, ca.MX],
    p: Mapping[str, ca.MX],
    lam_g: ca.MX,
) -> None:
    """Add the Hessian of ``lam_g . g`` (only the feet's kinematics are nonlinear in ``q``)."""
    qmat = x["q"]
    n_frames, n_feet = qmat.shape[1], layout.constraints.shape("foot_height")[0]
    feet_h, r, c = feet_hessian
    lam = layout.constraints.split(lam_g)
    zero = ca.MX.zeros(n_feet, 1)
    # a foot velocity's multiplier acts on the foot position at both of its frames
    mus = [
        p["fps"] * (ca.horzcat(zero, lam[name]) - ca.horzcat(lam[name], zero))
        for name in ("foot_speed_x", "foot_speed_y")
    ]
    rows = [ca.reshape(m, 1, n_feet * n_frames) for m in (*mus, lam["foot_height"])]
    vals = feet_h.map(n_frames, "serial")(qmat, ca.vertcat(*rows), p["length"], p["radius"])
    asm.add(vals, *block_indices(r, c, layout.variables.indices("q")))


def _kfte_solver(
    skeleton: Skeleton,
    n_frames: int,
    models: tuple[str, ...],
    thresholds: tuple[float, float, float],
    ipopt: dict[str, Any],
) -> ca.Function:
    """IPOPT solver of the K-FTE's NLP (vectors of :func:`kfte_layout`), exact Hessian."""
    layout = kfte_layout(skeleton, n_frames, models)
    n_feet, inner = len(skeleton.feet), n_frames - 2
    x = layout.variables.symbols()
    p = layout.parameters.symbols()
    qmat, fmat = x["q"], x["grf"]
    reproj = reprojection_term(skeleton, qmat, models, thresholds, p)
    grf_terms = [p[n] for n in ("grf_rate_weight", "grf_q_diag", "grf_q_off", "grf_q_lin")]
    priors = (p["motion_prior"], p["pose_prior"], p["fps"])
    frame_cost, (dyn_h, r, c) = _dynamics_kernels(skeleton)
    f_frames = ca.reshape(fmat, 3, n_feet * inner)
    dyn_inputs = (
        qmat[:, :-2],
        qmat[:, 1:-1],
        qmat[:, 2:],
        f_frames,
        p["length"],
        p["mass"],
        p["radius"],
        p["fps"],
        p["heading"],
        ca.vertcat(p["torque_weight"], p["slack_weight"]),
    )
    dyn_cost = frame_cost.map(inner, "serial")(*dyn_inputs)
    cost = reproj.cost + prior_cost(qmat, *priors) + ca.sum2(dyn_cost) + _grf_cost(fmat, *grf_terms)
    feet, feet_hessian = _contact_kernels(skeleton)
    g = layout.constraints.stack(_contact_constraints(feet, x, p, n_feet))
    x_vec, p_vec = layout.variables.stack(x), layout.parameters.stack(p)

    # exact Hessian of the Lagrangian from per-frame symbolic Hessians (see hessian.py)
    lam_f = ca.MX.sym("lam_f")
    lam_g = ca.MX.sym("lam_g", layout.constraints.size)
    asm = BlockHessianAssembler(layout.variables.size)
    q_index, f_index = layout.variables.indices("q"), layout.variables.indices("grf")

    idx = np.vstack([q_index[:, :-2], q_index[:, 1:-1], q_index[:, 2:], f_index])
    asm.add(lam_f * frame_map(dyn_h, inner)(*dyn_inputs), *block_indices(r, c, idx))

    rep_h = cached_reprojection_hessian(skeleton, models, thresholds)
    add_trajectory_hessians(asm, qmat, lam_f, rep_h, list(reproj.params.values()), priors)

    f_sx = ca.SX.sym("F", 3 * n_feet, inner)
    names = ("grf_rate_weight", "grf_q_diag", "grf_q_off", "grf_q_lin")
    terms_sx = [ca.SX.sym(n, *p[n].shape) for n in names]
    rate_fn = ca.Function("grf_cost", [f_sx, *terms_sx], [_grf_cost(f_sx, *terms_sx)])
    rate_h, r, c = triu_hessian_function(rate_fn, 1)
    n_q = layout.variables.slice("grf").start
    asm.add(lam_f * rate_h(fmat, *grf_terms), r + n_q, c + n_q)

    _add_constraint_hessian(asm, layout, feet_hessian, x, p, lam_g)

    hess = ca.Function("nlp_hess_l", [x_vec, p_vec, lam_f, lam_g], [asm.assemble()])
    opts = dict(ipopt, hess_lag=hess)
    return ipopt_solver("kfte", {"x": x_vec, "p": p_vec, "f": cost, "g": g}, opts)


def _solver(
    skeleton: Skeleton,
    n_frames: int,
    models: tuple[str, ...],
    options: KfteOptions,
    verbose: bool,
) -> CachedSolver:
    """The K-FTE solver of this problem structure, built once (:func:`cached_solver`)."""
    max_iter, tol, thresholds = options.fte.max_iter, options.fte.tol, options.fte.loss_thresholds
    # MUMPS's scaling of the KKT matrix costs a fifth of the K-FTE's time on the shared kinetic
    # trials and changes neither the iterations nor the optimum there (the variables are in
    # body weights and radians): off
    ipopt = ipopt_options(max_iter, tol, verbose, mumps_scaling=False)
    key = ("kfte", skeleton.name, n_frames, models, thresholds, max_iter, tol, verbose)
    return cached_solver(
        key, skeleton, lambda: _kfte_solver(skeleton, n_frames, models, thresholds, ipopt)
    )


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


def _initial_grf(
    dyn: ca.Function,
    q: np.ndarray,
    params: SegmentParameters,
    fps: float,
    heading: np.ndarray,
    lo: np.ndarray,
    hi: np.ndarray,
    options: KfteOptions,
) -> np.ndarray:
    """GRF (BW, track frame) of least first-solve dynamics cost at every frame, in the bounds.

    The cost of :func:`_dynamics_cost_function` with the first solve's slack weight
    (:func:`_slack_weights`) and the torque weight: both the base rows and the joint torques
    are linear in the GRF, so each frame is a bounded linear least-squares problem. Against
    the GRF that balance the base rows alone (the torques left as they come), this start took
    the freeform K-FTE from 967 to 744 iterations on the 11 shared trials, to the same optima.
    """
    n_frames, n_feet = q.shape[0], lo.shape[1]
    f_sym = ca.SX.sym("f", 3, n_feet)
    q_syms = [ca.SX.sym(n, q.shape[1]) for n in ("a", "b", "c")]
    base, tau = dyn(*q_syms, f_sym, params.length, params.mass, params.radius, fps, heading)
    slack_weight = _slack_weights(options)[0]
    rows = ca.vertcat(np.sqrt(slack_weight) * base, np.sqrt(options.torque_weight) * tau)
    lin = ca.Function("lin", [*q_syms, f_sym], [rows, ca.jacobian(rows, ca.vec(f_sym))])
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


def _prepare_stances(skeleton: Skeleton, stances: list[Stance], n_frames: int) -> list[Stance]:
    """Check the contact windows against the model and trial, and infer missing limb roles."""
    if n_frames < 5:
        raise ValueError("K-FTE needs at least 5 frames")
    unknown = sorted({s.foot for s in stances} - set(skeleton.foot_names))
    if unknown:
        raise ValueError(
            f"contacts name unknown feet {unknown}; the model has {skeleton.foot_names}"
        )
    if not stances:
        raise ValueError("K-FTE needs contact windows (metadata.json 'contacts')")
    return infer_limb_roles(stances, skeleton.limb_pairs(), n_frames)


def _check_weight_support(bounds: GrfBounds, prior: str) -> tuple[float, float]:
    """:func:`weight_support` of the prior's bounds; warns where it cannot carry the animal."""
    support = weight_support(bounds.lower, bounds.upper)
    if not support[0] - WEIGHT_SUPPORT_TOLERANCE <= 1.0 <= support[1] + WEIGHT_SUPPORT_TOLERANCE:
        if support[0] == support[1]:  # the forces are given (measured)
            log.warning(
                "the %s GRF carry %.2f body weights on average over the trial (over whole "
                "strides about 1): part strides, or the model's mass or the plates' "
                "calibration; the K-FTE will bend the motion to fit them",
                prior,
                support[0],
            )
            return support
        log.warning(
            "the contact windows and the %s GRF prior let the feet carry %.2f-%.2f body weights "
            "on average over the trial, far from the animal's 1: check the contact windows; "
            "the K-FTE will bend the motion to fit them",
            prior,
            *support,
        )
    return support


def _fixed_parameters(
    skeleton: Skeleton,
    params: SegmentParameters,
    rig: CameraRig,
    detections: np.ndarray,
    likelihood: np.ndarray,
    fps: float,
    heading: np.ndarray,
    options: KfteOptions,
) -> dict[str, Any]:
    """Values of the parameter blocks of :func:`kfte_layout` but the slack weight (per stage)."""
    fte = options.fte
    motion_prior = replace(
        fte, motion_prior_weight=fte.motion_prior_weight * options.motion_prior_scale
    )
    return {
        **reprojection_parameters(skeleton, params, rig, detections, likelihood, fte),
        **prior_parameters(skeleton, motion_prior, fps),
        "mass": params.mass,
        "torque_weight": options.torque_weight,
        "grf_rate_weight": options.grf_rate_weight,
        "friction": options.friction,
        "heading": heading,
    }


def _grf_quadratic_parameters(bounds: GrfBounds) -> dict[str, np.ndarray]:
    """The ``grf_q_*`` parameter blocks of the prior's quadratic cost at these frames.

    Zeros for a prior without one.
    """
    n, n_feet = bounds.lower.shape[:2]
    quad = bounds.quadratic
    if quad is None:
        zero = np.zeros((3 * n_feet, n - 2))
        return {"grf_q_diag": zero, "grf_q_off": zero[:, :-1], "grf_q_lin": zero}
    return {
        "grf_q_diag": _grf_block(quad.diag[1:-1]),
        "grf_q_off": _grf_block(quad.off[1:-2]),
        "grf_q_lin": _grf_block(quad.linear[1:-1]),
    }


def _grf_block(f: np.ndarray) -> np.ndarray:
    """Per-frame forces ``(n, n_feet, 3)`` as the ``grf`` block ``(3 n_feet, n)``."""
    return f.reshape(f.shape[0], -1).T


def _variable_bounds(
    layout: KfteLayout, skeleton: Skeleton, bounds: GrfBounds
) -> tuple[np.ndarray, np.ndarray]:
    """Bounds of the decision variables: the joint limits and the prior's GRF bounds."""
    n_frames = bounds.lower.shape[0]
    inner = slice(1, n_frames - 1)
    lbq, ubq = (b.reshape(n_frames, -1).T for b in coordinate_bounds(skeleton, n_frames))
    lbx = layout.variables.pack({"q": lbq, "grf": _grf_block(bounds.lower[inner])})
    ubx = layout.variables.pack({"q": ubq, "grf": _grf_block(bounds.upper[inner])})
    return lbx, ubx


def _initial_guess(
    layout: KfteLayout, skeleton: Skeleton, q_init: np.ndarray, f0: np.ndarray, bounds: GrfBounds
) -> np.ndarray:
    """Start of the solve: the kinematic solution and the balancing GRF, inside the bounds."""
    inner = slice(1, q_init.shape[0] - 1)
    q0 = np.clip(q_init, skeleton.lower + 1e-6, skeleton.upper - 1e-6)
    f = np.clip(f0[inner], bounds.lower[inner], bounds.upper[inner])
    return layout.variables.pack({"q": q0.T, "grf": _grf_block(f)})


def _constraint_bounds(
    layout: KfteLayout, stance: np.ndarray, ground_height: float, options: KfteOptions
) -> tuple[np.ndarray, np.ndarray]:
    """Bounds of the constraint blocks of :func:`kfte_layout`.

    The feet within ``foot_band`` of the ground in stance (``stance`` ``(N, n_feet)``) and
    above ``ground - foot_band`` in flight; no horizontal foot speed above ``no_slip_speed``
    between two stance frames; the GRF inside the friction pyramid.
    """
    band, eps, inf = options.foot_band, options.no_slip_speed, 1e20
    down = stance.T
    both = down[:, 1:] & down[:, :-1]
    friction = layout.constraints.shape("friction")
    lower = {
        "foot_height": np.full(down.shape, -band) + ground_height,
        "foot_speed_x": np.where(both, -eps, -inf),
        "foot_speed_y": np.where(both, -eps, -inf),
        "friction": np.zeros(friction),
    }
    upper = {
        "foot_height": np.where(down, band, inf) + ground_height,
        "foot_speed_x": np.where(both, eps, inf),
        "foot_speed_y": np.where(both, eps, inf),
        "friction": np.full(friction, inf),
    }
    return layout.constraints.pack(lower), layout.constraints.pack(upper)


def _slack_weights(options: KfteOptions) -> list[float]:
    """Slack weights of the successive solves, ending with ``options.slack_weight``.

    The kinematic start is far from dynamically consistent: the final slack weight is reached
    from the optimum of a smaller one (``initial_slack_weight``) where that is set.
    """
    first = options.initial_slack_weight
    if first is not None and first < options.slack_weight:
        return [first, options.slack_weight]
    return [options.slack_weight]


def _solve_stages(
    solver: CachedSolver,
    layout: KfteLayout,
    x0: np.ndarray,
    fixed: dict[str, Any],
    bounds: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray],
    options: KfteOptions,
) -> tuple[np.ndarray, SolveStats]:
    """Solve once per :func:`_slack_weights`, each from the previous optimum.

    Raises
    ------
    SolverError
        If the last solve does not converge.
    """
    lbx, ubx, lbg, ubg = bounds
    x, stages = x0, []
    for weight in _slack_weights(options):
        p = layout.parameters.pack({**fixed, "slack_weight": weight})
        x, stage = solver.solve(x, p, lbx, ubx, lbg=lbg, ubg=ubg)
        log.info(
            "K-FTE with slack weight %g: %s in %d iterations",
            weight,
            stage.status,
            stage.iterations,
        )
        stages.append(stage)
    stats = combined_stats(stages)
    if not stats.success:
        raise SolverError(
            f"K-FTE did not converge: IPOPT returned {stats.status} after {stats.iterations} "
            f"iterations (max_iter={options.fte.max_iter}); nothing was written"
        )
    return x, stats


def frame_dynamics_inputs(
    q: np.ndarray,
    f_in: np.ndarray,
    params: SegmentParameters,
    fps: float,
    heading: np.ndarray,
) -> tuple:
    """The inputs of the per-frame dynamics functions mapped over the interior frames.

    ``q`` ``(N, n_dof)``; ``f_in`` ``(N-2, n_feet, 3)``, the GRF of the interior frames (body
    weights, track frame). Returns ``(q-, q, q+, f, lengths, masses, radii, fps, heading)``.
    """
    return (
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


def _loads(
    dyn: ca.Function,
    q: np.ndarray,
    f_in: np.ndarray,
    params: SegmentParameters,
    fps: float,
    heading: np.ndarray,
    weight: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """GRF (world axes), joint torques and dynamics slack in N and N m, NaN at the end frames.

    ``f_in`` is the solution's ``(N-2, n_feet, 3)`` GRF at the interior frames (body weights,
    track frame).
    """
    n_frames, n_dof = q.shape
    inner = slice(1, n_frames - 1)
    slack_bw, tau_bwm = dyn.map(n_frames - 2)(*frame_dynamics_inputs(q, f_in, params, fps, heading))
    grf = np.full((n_frames, *f_in.shape[1:]), np.nan)
    grf[inner] = f_in @ track_rotation(heading).T * weight
    torque = np.full((n_frames, n_dof - 6), np.nan)
    torque[inner] = np.asarray(tau_bwm).T * weight
    slack = np.full((n_frames, 6), np.nan)
    slack[inner] = np.asarray(slack_bw).T * weight
    return grf, torque, slack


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
    prior: str | GrfPrior = "sinusoidal",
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
    prior : str or GrfPrior
        GRF prior: a name of :data:`~wildmotion.estimation.priors.GRF_PRIORS` (built from
        ``options``) or a prior object. ``"sinusoidal"``: GRF within
        ``options.sinusoidal_band`` of the speed-based half-sine profile. ``"freeform"``: GRF
        free inside the contact windows.

    Raises
    ------
    SolverError
        If IPOPT does not converge.
    ValueError
        If the prior is unknown or the contact windows cannot be used.
    """
    setup = fit_kfte_setup(skeleton, params, q_init, stances, fps, options, prior, ground_height)
    n_frames = q_init.shape[0]
    solution = solve_kfte_frames(
        setup, rig, detections, likelihood, q_init, slice(0, n_frames), verbose
    )
    return setup.result(
        solution.q, solution.grf, solution.stats, solution.timings, solution.optimum
    )


@dataclass(frozen=True)
class KfteSetup:
    """What a K-FTE sets up for the whole trial before solving (:func:`fit_kfte_setup`).

    The contact windows (limb roles filled in), the body weight (N), the running speed and
    direction of the kinematic start, the track frame's heading (the running direction, or
    world ``+x`` for a prior in world axes), the contact mask and the GRF prior's bounds of every
    frame, and the range of weight support they allow.
    """

    skeleton: Skeleton
    params: SegmentParameters
    fps: float
    options: KfteOptions
    grf_model: GrfPrior
    stances: list[Stance]
    body_weight: float
    speed: float
    heading: np.ndarray
    running_direction: np.ndarray
    mask: np.ndarray
    bounds: GrfBounds
    support: tuple[float, float]
    ground_height: float

    def result(
        self,
        q: np.ndarray,
        grf_bw: np.ndarray,
        stats: SolveStats,
        timings: dict[str, float],
        optimum: Optimum | None = None,
    ) -> KfteResult:
        """The K-FTE result of a solution of the whole trial.

        ``q`` ``(N, n_dof)``; ``grf_bw`` ``(N, n_feet, 3)``, the GRF in body weights and track
        axes (its end frames are not used); ``optimum`` the NLP's bounds and multipliers where
        the whole trial was one NLP.
        """
        n_frames = q.shape[0]
        f_in = grf_bw[1:-1]
        dyn = _frame_dynamics(self.skeleton)
        weight = self.body_weight
        grf, torque, slack = _loads(dyn, q, f_in, self.params, self.fps, self.heading, weight)
        inner = self.bounds.frames(slice(1, n_frames - 1))
        bound_frames = self.grf_model.diagnose(f_in[..., 2], inner)
        to_world = track_rotation(self.heading)
        profile, profile_sd = self.bounds.profile, self.bounds.profile_sd
        reach = np.abs(to_world).T > 0
        if profile is not None:  # a world component is unknown where a NaN one reaches it
            unknown = (~np.isfinite(profile)).astype(float) @ reach > 0
            profile = np.where(unknown, np.nan, np.nan_to_num(profile) @ to_world.T * weight)
        if profile_sd is not None:  # |R| @ sd, unmodelled components as 0 (KfteResult)
            known = np.isfinite(profile_sd).astype(float) @ reach > 0
            world_sd = np.nan_to_num(profile_sd) @ np.abs(to_world).T * weight
            profile_sd = np.where(known, world_sd, np.nan)
        return KfteResult(
            q=q,
            positions=marker_positions(self.skeleton, q, self.params),
            grf=grf,
            torque=torque,
            slack=slack,
            contact=self.bounds.contact,
            profile=profile,
            stances=self.stances,
            body_weight=weight,
            speed=self.speed,
            heading=self.heading,
            running_direction=self.running_direction,
            weight_support=self.support,
            prior_bound_frames=bound_frames,
            stats=stats,
            timings=timings,
            optimum=optimum,
            grf_quadratic=self.bounds.quadratic,
            profile_sd=profile_sd,
        )


def fit_kfte_setup(
    skeleton: Skeleton,
    params: SegmentParameters,
    q_init: np.ndarray,
    stances: list[Stance],
    fps: float,
    options: KfteOptions | None = None,
    prior: str | GrfPrior = "sinusoidal",
    ground_height: float = 0.0,
) -> KfteSetup:
    """The whole-trial part of :func:`fit_kfte`: contacts, speed, heading, the prior's bounds.

    Raises
    ------
    ValueError
        If the prior is unknown or the contact windows cannot be used.
    """
    options = options or KfteOptions()
    grf_model = grf_prior(prior, options)
    grf_model.check(skeleton)
    n_frames = q_init.shape[0]
    stances = _prepare_stances(skeleton, stances, n_frames)
    speed, com_velocity = running_speed(skeleton, params, q_init, fps)
    schedule = ContactSchedule(skeleton, stances, n_frames, fps, speed)
    bounds = grf_model.bounds(schedule)
    running = running_heading(com_velocity)
    return KfteSetup(
        skeleton=skeleton,
        params=params,
        fps=fps,
        options=options,
        grf_model=grf_model,
        stances=stances,
        body_weight=params.total_mass * skeleton.gravity,
        speed=speed,
        heading=np.array([1.0, 0.0]) if grf_model.world_axes else running,
        running_direction=running,
        mask=schedule.mask,
        bounds=bounds,
        support=_check_weight_support(bounds, grf_model.name),
        ground_height=ground_height,
    )


@dataclass
class KfteSolution:
    """The K-FTE solution of some frames.

    ``q`` ``(n, n_dof)``; ``grf`` ``(n, n_feet, 3)`` in body weights and track axes, zero at
    the two end frames (which have no GRF variables); ``optimum`` the last solve's bounds and
    multipliers (variables and constraints of :func:`kfte_layout`).
    """

    q: np.ndarray
    grf: np.ndarray
    stats: SolveStats
    timings: dict[str, float]
    optimum: Optimum | None = None


def solve_kfte_frames(
    setup: KfteSetup,
    rig: CameraRig,
    detections: np.ndarray,
    likelihood: np.ndarray,
    q_start: np.ndarray,
    frames: slice,
    verbose: bool = False,
    hold_q: np.ndarray | None = None,
    hold_grf: np.ndarray | None = None,
) -> KfteSolution:
    """Solve the K-FTE on the trial frames ``frames`` (all of them, or one window).

    ``detections``, ``likelihood`` and ``q_start`` (the start) are those frames' own.
    ``hold_q`` ``(k, n_dof)`` holds the first ``k`` frames' coordinates fixed and ``hold_grf``
    ``(k, n_feet, 3)`` the GRF of those of them that are interior frames of the window (its
    frames 1 to ``k - 1``), as :func:`~wildmotion.estimation.windows.fit_kfte_windowed`
    joins windows.

    Raises
    ------
    SolverError
        If IPOPT does not converge.
    """
    skeleton, params, options = setup.skeleton, setup.params, setup.options
    n_frames, n_feet = q_start.shape[0], len(skeleton.feet)
    bounds = setup.bounds.frames(frames)
    mask = setup.mask[frames]
    timings: dict[str, float] = {}
    solver = _solver(skeleton, n_frames, rig.models, options, verbose)
    dyn = _frame_dynamics(skeleton)
    t0 = time.perf_counter()
    f0 = _initial_grf(
        dyn, q_start, params, setup.fps, setup.heading, bounds.lower, bounds.upper, options
    )
    timings["grf_init_s"] = time.perf_counter() - t0

    layout = kfte_layout(skeleton, n_frames, rig.models)
    fixed = _fixed_parameters(
        skeleton, params, rig, detections, likelihood, setup.fps, setup.heading, options
    )
    fixed.update(_grf_quadratic_parameters(bounds))
    x0 = _initial_guess(layout, skeleton, q_start, f0, bounds)
    lbx, ubx = _variable_bounds(layout, skeleton, bounds)
    if hold_q is not None and len(hold_q):
        held = _held_indices(layout, len(hold_q))
        held_grf = _grf_block(np.asarray(hold_grf)[1:]).ravel("F")
        values = np.concatenate([np.ravel(hold_q), held_grf])
        x0[held] = lbx[held] = ubx[held] = values  # fixed variables: IPOPT drops them
    nlp_bounds = (
        lbx,
        ubx,
        *_constraint_bounds(layout, mask, setup.ground_height, options),
    )
    x, stats = _solve_stages(solver, layout, x0, fixed, nlp_bounds, options)
    timings.update(build_s=stats.build_time_s, solve_s=stats.solve_time_s)

    solution = layout.variables.split(x)
    grf = np.zeros((n_frames, n_feet, 3))
    grf[1:-1] = solution["grf"].T.reshape(n_frames - 2, n_feet, 3)
    optimum = None
    if solver.multipliers is not None:
        optimum = Optimum(lbx, ubx, *solver.multipliers, lbg=nlp_bounds[2], ubg=nlp_bounds[3])
    return KfteSolution(np.ascontiguousarray(solution["q"].T), grf, stats, timings, optimum)


def _held_indices(layout: KfteLayout, k: int) -> np.ndarray:
    """Positions in the variables of the first ``k`` frames' ``q`` and their interior GRF.

    In the order of ``vec``: ``q`` frame by frame, then the GRF of interior frames 1 to
    ``k - 1`` (the ``grf`` block's first ``k - 1`` columns).
    """
    q_index = layout.variables.indices("q")[:, :k]
    f_index = layout.variables.indices("grf")[:, : max(k - 1, 0)]
    return np.concatenate([q_index.ravel("F"), f_index.ravel("F")])
