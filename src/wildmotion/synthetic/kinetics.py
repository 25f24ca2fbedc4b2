"""Synthetic gallops with true joint torques and ground reaction forces (GRF).

The kinematic gallop of :mod:`wildmotion.synthetic.gallop` has no kinetic truth, and no set of
forces could produce it: its centre of mass falls at about twice g in flight, it runs at a
constant speed although a front paw planted far ahead of the centre of mass brakes and
pitches the body, and its paws hit the ground at several m/s. The real trials have no torque
truth either. This module turns the kinematic gallop into a physically consistent one, at a
fine simulation rate (1 kHz by default), to check the K-FTE estimator against known torques
and GRF:

1. **Balance design** (:func:`balanced_gallop`), on one stride treated as periodic: a small
   quadratic programme finds corrections of the six base coordinates and smooth, mostly
   vertical GRF of the stance paws (within a friction pyramid) that balance the linearised
   base rows of the equations of motion, while every stance paw keeps its sideways position
   (the legs only pitch); leg inverse kinematics keeps the stance paws on their footholds,
   and polynomials in joint space join every swing to the stance before and after it, so
   that the paws leave and meet the ground without a velocity jump. Eight rounds, each with
   its corrections capped (a trust region), leave base residuals of a few hundredths of body
   weight and a mean vertical force of one body weight; the GRF's horizontal share is then
   about the force plates' (summed ``|Fx|`` over summed ``Fz`` 0.28, plates 0.31), where an
   exact linearised balance without that freedom made the fore paws brake at the friction
   limit through their whole stance (0.70 on the fore paws, plates 0.38).
2. **Predictive simulation** (:func:`simulate_gallop`): the K-FTE
   (:func:`wildmotion.estimation.kfte.fit_kfte`, freeform GRF, options
   :func:`simulation_options`) tracks the exact projections of the designed stride, tiled
   over the trial, under the equations of motion, with tight contact bounds (stance paws
   within 2 mm of the ground and slower than 0.05 m/s, no force in flight, friction
   pyramid) and the design's stance schedule. :func:`project_to_dynamics` then removes the
   K-FTE's remaining slack by moving the base by a fraction of a millimetre, so that
   :func:`wildmotion.skeleton.dynamics.inverse_dynamics` on central differences at the
   simulation rate gives zero base forces (to rounding) with the GRF, and the joint torques.
3. **Rendering** (:func:`make_kinetic_synthetic_trial`): the simulation is sampled at the
   camera rate, seen by a virtual rig and detected with DeepLabCut-like noise, outliers and
   missing detections; :func:`wildmotion.synthetic.folder.write_kinetic_synthetic_trial`
   writes it as a trial folder with the kinetic truth in ``truth/kinetics.npz``.

Nothing is cached on disk. A one-stride trial at 1 kHz takes about 40 s to generate on one
core (most of it the K-FTE solve); :attr:`KineticSyntheticTrial.sim_stats` reports the
times.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace

import casadi as ca
import numpy as np
import xarray as xr
from scipy import sparse

from wildmotion.estimation.contact import stances_from_mask
from wildmotion.estimation.fte import FteOptions
from wildmotion.estimation.kfte import KfteOptions, fit_kfte
from wildmotion.io.skeleton import load_skeleton
from wildmotion.model.skeleton import SegmentParameters, Skeleton
from wildmotion.skeleton.dynamics import (
    central_inverse_dynamics,
    dynamics_functions,
)
from wildmotion.skeleton.kinematics import link_frames, marker_positions
from wildmotion.synthetic.gallop import (
    LIMIT_MARGIN,
    SyntheticTrial,
    gait_of,
    gallop_trajectory,
    rendered_trial,
    virtual_rig,
    windows_from_mask,
)

#: Paw height (m) under which a paw of the kinematic gallop is in stance (its stance paws lie
#: exactly on the ground, its swinging paws rise at once).
STANCE_HEIGHT = 1e-6


@dataclass(frozen=True)
class BalanceOptions:
    """Options of the balance design (:func:`balanced_gallop`).

    Attributes
    ----------
    friction : float
        Friction coefficient of the designed GRF (below the K-FTE's 1.3, to leave a margin).
    position_sd : float
        Scale (m) of the corrections of the base position in the design cost (per 5 ms).
    angle_sd : float
        Scale (rad) of the corrections of the base angles (per 5 ms).
    smoothness : float
        Weight of the squared GRF change per 5 ms (body weights).
    horizontal : float
        Weight of the squared horizontal GRF (body weights, per 5 ms). At 100 the truth's
        horizontal GRF is, relative to its vertical GRF, about what the shared force plates
        measured (summed ``|Fx|`` over summed ``Fz``: 0.28 here, 0.31 on the plates).
    balance : float
        Weight of the squared base rows of the linearised dynamics (body weights, per 5 ms): a
        penalty, so that a round whose steps are capped can still be solved.
    step_position, step_angle : float
        Largest change of a base position (m) and angle (rad) in one round: a trust region
        for the linearisation.
    blend_fraction : float
        Fraction of every swing, after lift-off and before touchdown, over which the swing's
        joint angles are joined to the stance's.
    rounds : int
        Rounds of design and leg inverse kinematics.
    """

    friction: float = 1.0
    position_sd: float = 0.01
    angle_sd: float = 0.5
    smoothness: float = 150.0
    horizontal: float = 100.0
    balance: float = 5e4
    step_position: float = 0.005
    step_angle: float = 0.03
    blend_fraction: float = 0.35
    rounds: int = 8


@dataclass
class BalancedStride:
    """One periodic stride of a balanced gallop (see :func:`balanced_gallop`).

    Attributes
    ----------
    q : numpy.ndarray
        ``(M + 2, n_dof)`` coordinates: rows ``1..M`` are one stride, row 0 repeats row ``M``
        and row ``M + 1`` repeats row 1, one stride length behind and ahead.
    stance : numpy.ndarray
        ``(M, n_feet)`` stance mask of rows ``1..M``.
    grf : numpy.ndarray
        ``(M, n_feet, 3)`` designed GRF of rows ``1..M`` (N).
    fps : float
        Sampling rate (Hz).
    stride_length : float
        Distance travelled per stride (m).
    residual_bw : numpy.ndarray
        ``(M, 6)`` base rows of the dynamics of ``q`` with ``grf`` (forces in body weights,
        moments in body-weight metres).
    """

    q: np.ndarray
    stance: np.ndarray
    grf: np.ndarray
    fps: float
    stride_length: float
    residual_bw: np.ndarray


@dataclass
class GallopSimulation:
    """A simulated gallop at the simulation rate (see :func:`simulate_gallop`).

    Attributes
    ----------
    q : numpy.ndarray
        ``(N, n_dof)`` coordinates.
    grf : numpy.ndarray
        ``(N, n_feet, 3)`` GRF (N), NaN at the two end frames.
    torque : numpy.ndarray
        ``(N, n_joints)`` joint torques (N m) from inverse dynamics, NaN at the end frames.
    stance : numpy.ndarray
        ``(N, n_feet)`` contact schedule (frames where a foot may carry load).
    fps : float
        Simulation rate (Hz).
    target_q : numpy.ndarray
        The balanced kinematic gallop the simulation tracked.
    stats : dict of str to float
        ``slack_max_bw`` (largest base slack of the last K-FTE solve, body weights or
        body-weight metres), ``residual_max_bw`` (largest base row of
        :func:`~wildmotion.skeleton.dynamics.inverse_dynamics` of ``q`` and ``grf`` on
        central differences, same units: the dynamic consistency of the truth),
        ``projection_max_mm`` (largest base move of :func:`project_to_dynamics`),
        ``tracking_mpe_mm`` (mean marker distance from the target), ``design_s``,
        ``solve_s``, ``project_s`` (wall times) and ``iterations`` (IPOPT, all solves).
    """

    q: np.ndarray
    grf: np.ndarray
    torque: np.ndarray
    stance: np.ndarray
    fps: float
    target_q: np.ndarray
    stats: dict[str, float] = field(default_factory=dict)


@dataclass
class KineticSyntheticTrial(SyntheticTrial):
    """A synthetic trial with kinetic ground truth (a :class:`SyntheticTrial` plus kinetics).

    ``contacts`` are the camera frames at which a paw is in stance in the simulation.

    Attributes
    ----------
    grf_true : numpy.ndarray
        True GRF ``(n_frames, n_feet, 3)`` (N, world x y z), zero outside contact.
    torque_true : numpy.ndarray
        True joint torques ``(n_frames, n_joints)`` (N m).
    joint_names : list of str
        Joints of the torque axis (the model's ``joint_angle_names``).
    foot_names : list of str
        Feet of the GRF axis.
    sim_fps : float
        Simulation rate (Hz); camera frame ``i`` is simulation frame
        ``sim_offset + i * sim_fps / fps``.
    sim_offset : int
        Simulation frame of the first camera frame.
    sim_stats : dict of str to float
        Statistics of the simulation (see :class:`GallopSimulation`) and of the truth:
        ``vertical_impulse_ratio`` (vertical impulse over one stride at the simulation rate
        divided by body weight times the stride duration), ``generation_s`` (wall time).
    """

    grf_true: np.ndarray = field(default_factory=lambda: np.zeros((0, 0, 3)))
    torque_true: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    joint_names: list[str] = field(default_factory=list)
    foot_names: list[str] = field(default_factory=list)
    sim_fps: float = 0.0
    sim_offset: int = 0
    sim_stats: dict[str, float] = field(default_factory=dict)

    def true_plates(self) -> xr.DataArray:
        """The true GRF as force plates would record them: ``(frame, foot, space)`` in N."""
        frames = self.start_frame + np.arange(self.grf_true.shape[0])
        return xr.DataArray(
            self.grf_true,
            dims=("frame", "foot", "space"),
            coords={"frame": frames, "foot": list(self.foot_names), "space": ["x", "y", "z"]},
        )


def _leg_dofs(skeleton: Skeleton) -> list[list[int]]:
    """Coordinates of each foot's leg: the chain of pitch joints that ends at the foot."""
    index = {name: i for i, name in enumerate(skeleton.link_names)}
    starts = np.cumsum([0] + [lk.joint.n_dof for lk in skeleton.links])
    legs = []
    for foot in skeleton.feet:
        i, dofs = index[foot.link], []
        while skeleton.links[i].joint.type == "revolute" and skeleton.links[i].joint.axes == ("y",):
            dofs.insert(0, int(starts[i]))
            i = index[skeleton.links[i].parent]
        if not dofs:
            raise ValueError(f"foot {foot.name!r} is not at the end of a chain of pitch joints")
        legs.append(dofs)
    return legs


def _paw_function(skeleton: Skeleton) -> ca.Function:
    """``(q, length, radius) -> (y, dy/dq)``: per foot its position and distal segment axis."""
    q = ca.SX.sym("q", skeleton.n_dof)
    length = ca.SX.sym("length", len(skeleton.links))
    radius = ca.SX.sym("radius", len(skeleton.links))
    frames = link_frames(skeleton, q, length, radius)
    index = {name: i for i, name in enumerate(skeleton.link_names)}
    out = []
    for foot in skeleton.feet:
        i = index[foot.link]
        out.append(frames[i].point(foot.anchor))
        out.append(frames[i].rotation @ ca.DM(skeleton.links[i].alignment))
    y = ca.vertcat(*out)
    return ca.Function("paws", [q, length, radius], [y, ca.jacobian(y, q)])


def _paw_states(
    fn: ca.Function, q: np.ndarray, params: SegmentParameters
) -> tuple[np.ndarray, np.ndarray]:
    """Paw positions and distal axes ``(n, n_feet, 6)`` and their Jacobian ``(n, F, 6, n_dof)``."""
    n, n_dof = q.shape
    y, jac = fn.map(n)(q.T, params.length, params.radius)
    n_out = fn.size1_out(0)
    y = np.asarray(y).T.reshape(n, n_out // 6, 6)
    jac = np.asarray(jac).reshape(n_out, n, n_dof).transpose(1, 0, 2)
    return y, jac.reshape(n, n_out // 6, 6, n_dof)


def _leg_ik(
    skeleton: Skeleton,
    params: SegmentParameters,
    q: np.ndarray,
    targets: np.ndarray,
    axis_weight: float = 0.1,
    iterations: int = 30,
) -> np.ndarray:
    """Leg angles putting every paw on its target, keeping the distal segment's direction.

    Damped Gauss-Newton on each leg's pitch joints (steps of at most 0.1 rad, joint limits
    with :data:`~wildmotion.synthetic.gallop.LIMIT_MARGIN`); ``targets`` is ``(n, n_feet, 6)``:
    paw position (m) and distal segment axis (unit vector), both in the world frame.
    """
    fn = _paw_function(skeleton)
    legs = _leg_dofs(skeleton)
    lower = skeleton.lower + LIMIT_MARGIN
    upper = skeleton.upper - LIMIT_MARGIN
    q = q.copy()
    scale = np.array([1.0, 1.0, 1.0, axis_weight, axis_weight, axis_weight])
    for _ in range(iterations):
        y, jac = _paw_states(fn, q, params)
        for j, dofs in enumerate(legs):
            r = (y[:, j] - targets[:, j]) * scale
            a = jac[:, j][:, :, dofs] * scale[:, None]
            h = np.einsum("nri,nrk->nik", a, a) + 1e-4 * np.eye(len(dofs))
            step = -np.linalg.solve(h, np.einsum("nri,nr->ni", a, r)[..., None])[..., 0]
            biggest = np.abs(step).max(axis=-1, keepdims=True)
            step *= np.minimum(1.0, 0.1 / np.maximum(biggest, 1e-12))
            q[:, dofs] = np.clip(q[:, dofs] + step, lower[dofs], upper[dofs])
    return q


def _edge_state(x: np.ndarray, rows: np.ndarray, side: int, dt: float) -> tuple[np.ndarray, ...]:
    """Value and velocity of ``x`` at ``rows[0]`` from second-order one-sided differences.

    ``rows`` are the rows ``r, r + side, r + 2 side`` (periodic indices already applied);
    ``side`` is +1 (forward) or -1 (backward).
    """
    x0, x1, x2 = (x[r] for r in rows)
    return x0, side * (-3 * x0 + 4 * x1 - x2) / (2 * dt)


def _hermite(
    start: tuple[np.ndarray, ...], end: tuple[np.ndarray, ...], n: int, dt: float
) -> np.ndarray:
    """Polynomial from ``start`` to ``end`` over ``n`` steps; its ``n - 1`` interior samples.

    ``start`` and ``end`` hold a value and its first derivatives (velocity, acceleration,
    ...); the polynomial, of degree ``len(start) + len(end) - 1``, matches all of them.
    """
    order = len(start) + len(end)

    def derivative_rows(t: float, count: int) -> list[list[float]]:
        return [
            [math.perm(k, d) * t ** (k - d) if k >= d else 0.0 for k in range(order)]
            for d in range(count)
        ]

    system = np.array(derivative_rows(0.0, len(start)) + derivative_rows(n * dt, len(end)))
    coef = np.linalg.solve(system, np.stack([*start, *end]))
    t = np.arange(1, n) * dt
    return np.stack([t**k for k in range(order)], axis=-1) @ coef


def _blend_swings(
    q_stance: np.ndarray,
    q_swing: np.ndarray,
    stance: np.ndarray,
    legs: list[list[int]],
    fps: float,
    fraction: float,
) -> np.ndarray:
    """Leg angles: ``q_stance`` in stance, ``q_swing`` in swing, joined smoothly.

    Over one periodic stride (rows of the arrays, ``stance (M, n_feet)``), the first and the
    last ``fraction`` of every swing are quartics in joint space: from the stance's angle and
    velocity at lift-off to the swing's angle, velocity and acceleration, and back to the
    stance's angle and velocity at touchdown. The paw then leaves and meets the ground at
    rest (the joint velocities are continuous there; their accelerations, and so the GRF,
    may jump).
    """
    m = q_stance.shape[0]
    dt = 1.0 / fps
    out = q_stance.copy()
    for j, dofs in enumerate(legs):
        s = stance[:, j]
        if s.all() or not s.any():
            continue
        for td in np.flatnonzero(s & ~np.roll(s, 1)):
            lo = td - 1
            while not s[lo % m]:
                lo -= 1
            n_swing = td - lo - 1  # swing rows lo+1 .. td-1
            rows = np.arange(lo + 1, td) % m
            out[np.ix_(rows, dofs)] = q_swing[np.ix_(rows, dofs)]
            n_blend = min(max(int(round(fraction * n_swing)), 4), n_swing // 2)
            leg_s, leg_w = q_stance[:, dofs], q_swing[:, dofs]
            # lift-off: from the last stance row lo to the swing angles at row lo + n_blend
            start = _edge_state(leg_s, np.arange(lo, lo - 3, -1) % m, -1, dt)
            r = lo + n_blend
            end = _central_state(leg_w, r, m, dt)
            out[np.ix_(np.arange(lo + 1, r) % m, dofs)] = _hermite(start, end, n_blend, dt)
            # touchdown: from the swing angles at row td - n_blend to the stance row td
            r = td - n_blend
            start = _central_state(leg_w, r, m, dt)
            end = _edge_state(leg_s, np.arange(td, td + 3) % m, 1, dt)
            out[np.ix_(np.arange(r + 1, td) % m, dofs)] = _hermite(start, end, n_blend, dt)
    return out


def _central_state(x: np.ndarray, r: int, m: int, dt: float) -> tuple[np.ndarray, ...]:
    """Value, velocity and acceleration of periodic ``x`` at row ``r`` (central differences)."""
    prev, here, after = x[(r - 1) % m], x[r % m], x[(r + 1) % m]
    return here, (after - prev) / (2 * dt), (after - 2 * here + prev) / dt**2


def _base_terms_function(skeleton: Skeleton) -> ca.Function:
    """``(q, qd, qdd, forces, length, mass, radius) ->`` base rows and their sensitivities.

    Built once per skeleton object (cached on it, as its kinematic and dynamic functions are).
    """
    cached = skeleton.__dict__.get("_base_terms_function")
    if cached is not None:
        return cached
    n_dof, n_links, n_feet = skeleton.n_dof, len(skeleton.links), len(skeleton.feet)
    qs, qd, qdd = (ca.SX.sym(name, n_dof) for name in ("q", "qd", "qdd"))
    forces = ca.SX.sym("f", 3, n_feet)
    dims = [ca.SX.sym(name, n_links) for name in ("length", "mass", "radius")]
    tau = dynamics_functions(skeleton).inverse_dynamics(qs, qd, qdd, *dims, forces)[:6]
    fn = ca.Function(
        "base_terms",
        [qs, qd, qdd, forces, *dims],
        [
            tau,
            ca.jacobian(tau, ca.vec(forces)),
            ca.jacobian(tau, qdd)[:, :6],
            ca.jacobian(tau, qs)[:, :6],
            ca.jacobian(tau, qd)[:, :6],
        ],
    )
    skeleton.__dict__["_base_terms_function"] = fn
    return fn


def _base_terms(
    skeleton: Skeleton,
    params: SegmentParameters,
    q: np.ndarray,
    fps: float,
    grf: np.ndarray | None = None,
) -> tuple[np.ndarray, ...]:
    """Base rows of the dynamics at rows ``1..N-2`` of ``q`` and their sensitivities.

    Returns ``tau0 (n, 6)`` (with the GRF ``grf (n, n_feet, 3)`` in N at those rows, none by
    default), ``A (n, 6, 3 n_feet)`` (per N of each force component, foot-major), and the
    derivatives ``(n, 6, 6)`` with respect to the base accelerations, coordinates and
    velocities.
    """
    n_feet = len(skeleton.feet)
    fn = _base_terms_function(skeleton)
    n = q.shape[0] - 2
    vel = (q[2:] - q[:-2]) * fps / 2
    acc = (q[2:] - 2 * q[1:-1] + q[:-2]) * fps**2
    if grf is None:
        forces = np.zeros((3, n_feet * n))
    else:
        forces = np.asarray(grf, dtype=float).reshape(n * n_feet, 3).T
    out = fn.map(n)(q[1:-1].T, vel.T, acc.T, forces, params.length, params.mass, params.radius)
    tau0 = np.asarray(out[0]).T
    a = np.asarray(out[1]).reshape(6, n, 3 * n_feet).transpose(1, 0, 2)
    sens = [np.asarray(o).reshape(6, n, 6).transpose(1, 0, 2) for o in out[2:]]
    return (tau0, a, *sens)


class _BalanceQP:
    """The balance QP of one stride, built once and solved each round with new coefficients.

    Decision variables: base corrections ``d (6, M)`` and the GRF ``f (3 n_feet, M)`` (body
    weights). The six base rows of the dynamics, linearised about the current coordinates
    (rows ``1..M`` of a periodic stride), are penalised, and every correction is capped by
    the trust region of :class:`BalanceOptions`. As the legs only pitch, a stance paw's
    sideways position is set by the trunk: the linearised sideways displacement of every
    stance paw must cancel its error. The cost keeps the corrections small and the GRF smooth
    and mostly vertical; the GRF is zero off stance and inside a friction pyramid in stance.
    """

    def __init__(
        self,
        skeleton: Skeleton,
        params: SegmentParameters,
        stance: np.ndarray,
        fps: float,
        options: BalanceOptions,
    ) -> None:
        m, n_feet = stance.shape
        n_f = 3 * n_feet
        self.skeleton, self.params, self.stance, self.fps = skeleton, params, stance, fps
        opti = ca.Opti()
        d = opti.variable(6, m)
        f = opti.variable(n_f, m)
        # coefficients, one column per frame, all in body weights: the base rows at the
        # current coordinates, their change per body weight of each GRF component (6 x n_f,
        # column-major) and per base acceleration, coordinate and velocity (6 x 6 each); and
        # the sideways paw errors (m) and their change per base coordinate (n_feet x 6,
        # foot-major)
        self.p_tau = opti.parameter(6, m)
        self.p_a = opti.parameter(6 * n_f, m)
        self.p_acc, self.p_pos, self.p_vel = (opti.parameter(36, m) for _ in range(3))
        self.p_err = opti.parameter(n_feet, m)
        self.p_lat = opti.parameter(6 * n_feet, m)
        d_next = ca.horzcat(d[:, 1:], d[:, :1])
        d_prev = ca.horzcat(d[:, -1:], d[:, :-1])
        d_vel = (d_next - d_prev) * fps / 2
        d_acc = (d_next - 2 * d + d_prev) * fps**2

        def times(coef: ca.MX, x: ca.MX) -> ca.MX:
            # per frame (column) the 6 x n matrix in ``coef`` (column-major) times x[:, k]
            return sum(
                coef[6 * i : 6 * i + 6, :] * ca.repmat(x[i, :], 6, 1) for i in range(x.shape[0])
            )

        rows = self.p_tau + times(self.p_a, f) + times(self.p_acc, d_acc)
        rows += times(self.p_pos, d) + times(self.p_vel, d_vel)
        pos, ang = options.position_sd, options.angle_sd
        sd = ca.repmat(ca.DM([pos, pos, pos, ang, ang, ang]), 1, m)
        step = ca.repmat(ca.DM([options.step_position] * 3 + [options.step_angle] * 3), 1, m)
        opti.subject_to(opti.bounded(-step, d, step))
        # every term is a sum over samples per 5 ms, so that the design does not depend on the rate
        per_5ms = fps / 200.0
        horizontal = [3 * j + c for j in range(n_feet) for c in (0, 1)]
        cost = ca.sumsqr(d / sd) / per_5ms
        cost += options.smoothness * per_5ms * ca.sumsqr(ca.horzcat(f[:, 1:], f[:, :1]) - f)
        cost += options.horizontal / per_5ms * ca.sumsqr(f[horizontal, :])
        cost += options.balance / per_5ms * ca.sumsqr(rows)
        mu = options.friction
        for j in range(n_feet):
            on = np.flatnonzero(stance[:, j]).tolist()
            off = np.flatnonzero(~stance[:, j]).tolist()
            if off:
                opti.subject_to(ca.vec(f[3 * j : 3 * j + 3, off]) == 0)
            if on:
                fx, fy, fz = (f[3 * j + c, on] for c in range(3))
                opti.subject_to(ca.vec(fz) >= 0)
                for g in (fx, fy):
                    opti.subject_to(ca.vec(mu * fz - g) >= 0)
                    opti.subject_to(ca.vec(mu * fz + g) >= 0)
                moved = ca.sum1(self.p_lat[6 * j : 6 * j + 6, :] * d)
                opti.subject_to(ca.vec(moved[:, on] + self.p_err[j, on]) == 0)
        opti.minimize(cost)
        qp = {"hessian_constant": "yes", "jac_c_constant": "yes", "jac_d_constant": "yes"}
        ipopt = {"print_level": 0, "sb": "yes", "tol": 1e-9, **qp}
        opti.solver("ipopt", {"print_time": False}, ipopt)
        self.opti, self.d, self.f = opti, d, f

    def solve(
        self, q: np.ndarray, lateral_error: np.ndarray, lateral_jacobian: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Base corrections ``(M, 6)`` and GRF ``(M, n_feet, 3)`` (N) about coordinates ``q``.

        ``q`` is ``(M + 2, n_dof)`` (rows 0 and ``M + 1`` wrap the stride);
        ``lateral_error (M, n_feet)`` (m) and ``lateral_jacobian (M, n_feet, 6)`` are the
        stance paws' sideways errors and their change per base coordinate.
        """
        weight = self.params.total_mass * self.skeleton.gravity
        tau0, a, m_acc, k_pos, c_vel = _base_terms(self.skeleton, self.params, q, self.fps)
        m, n_feet = self.stance.shape

        def columns(x: np.ndarray) -> np.ndarray:  # (M, r, c) -> (r c, M), column-major
            return x.transpose(0, 2, 1).reshape(m, -1).T

        opti = self.opti
        opti.set_value(self.p_tau, tau0.T / weight)
        opti.set_value(self.p_a, columns(a))  # per body weight of force: weight / weight
        for par, coef in ((self.p_acc, m_acc), (self.p_pos, k_pos), (self.p_vel, c_vel)):
            opti.set_value(par, columns(coef / weight))
        opti.set_value(self.p_err, lateral_error.T)
        opti.set_value(self.p_lat, lateral_jacobian.reshape(m, -1).T)
        sol = opti.solve()
        corr = np.asarray(sol.value(self.d)).reshape(6, m).T
        f = np.asarray(sol.value(self.f)).reshape(3 * n_feet, m)
        grf = f.T.reshape(m, n_feet, 3) * weight
        grf[~self.stance] = 0.0  # exactly, rather than to the solver's tolerance
        return corr, grf


def _wrap(q: np.ndarray, shift: np.ndarray) -> np.ndarray:
    """Set rows 0 and ``M + 1`` of a periodic stride from rows ``M`` and 1."""
    q = q.copy()
    q[0] = q[-2]
    q[0, :3] -= shift
    q[-1] = q[1]
    q[-1, :3] += shift
    return q


def balanced_gallop(
    skeleton: Skeleton,
    params: SegmentParameters,
    fps: float = 1000.0,
    speed: float | None = None,
    heading: float = 0.0,
    stride_frequency: float | None = None,
    max_reach: float = 0.93,
    seed: int = 0,
    options: BalanceOptions | None = None,
) -> BalancedStride:
    """One stride of the kinematic gallop, made nearly consistent with rigid-body dynamics.

    Starts from :func:`~wildmotion.synthetic.gallop.gallop_trajectory` sampled over exactly one
    stride (its stance paws, exactly on the ground, give the stance schedule), then
    alternates the balance QP (:class:`_BalanceQP`: capped corrections of the six base
    coordinates and smooth GRF of the stance paws within a friction pyramid, balancing the
    linearised base rows of the equations of motion while the stance paws keep their sideways
    positions) and leg inverse
    kinematics that keep the stance paws on their footholds; the swing angles are those of
    the kinematic gallop, joined to the stance angles by polynomials that match angle and
    velocity at lift-off and touchdown (no impact). The GRF of a last QP go with the final
    coordinates.

    Parameters
    ----------
    skeleton : Skeleton
        The body model (the cheetah preset); its model file needs a ``[synthetic.gallop]``
        section.
    params : SegmentParameters
        Segment dimensions of the subject.
    fps : float, optional
        Sampling rate (Hz); ``fps / stride_frequency`` must be a whole number of frames.
    speed, heading, stride_frequency, max_reach, seed
        As for :func:`~wildmotion.synthetic.gallop.gallop_trajectory` (speed and stride
        frequency default to the model's; ``max_reach`` a little lower than its default, so
        that the legs are less straight at touchdown).
    options : BalanceOptions, optional
        Weights of the design.

    Returns
    -------
    BalancedStride
        The periodic stride, its stance mask, designed GRF and base residuals.
    """
    options = options or BalanceOptions()
    gait = gait_of(skeleton)
    speed = gait.speed if speed is None else speed
    stride_frequency = gait.stride_frequency if stride_frequency is None else stride_frequency
    frames = fps / stride_frequency
    m = int(round(frames))
    if abs(frames - m) > 1e-9 or m < 8:
        raise ValueError(
            f"a stride must be a whole number (>= 8) of frames: fps / stride_frequency = {frames}"
        )
    q = gallop_trajectory(
        skeleton,
        params,
        m + 2,
        fps,
        speed,
        heading,
        stride_frequency,
        max_reach=max_reach,
        seed=seed,
    )
    shift = np.array([np.cos(heading), np.sin(heading), 0.0]) * speed / stride_frequency
    paw_fn = _paw_function(skeleton)
    y, _ = _paw_states(paw_fn, q[1:-1], params)
    stance = y[..., 2] < STANCE_HEIGHT
    legs = _leg_dofs(skeleton)
    swing = q[1:-1].copy()
    left = np.array([-np.sin(heading), np.cos(heading), 0.0])

    qp = _BalanceQP(skeleton, params, stance, fps, options)

    def design() -> tuple[np.ndarray, np.ndarray]:
        now, jac = _paw_states(paw_fn, q[1:-1], params)
        error = (now[..., :3] - y[..., :3]) @ left
        lateral = np.einsum("i,nfid->nfd", left, jac[:, :, :3, :6])
        return qp.solve(q, error, lateral)

    for k in range(options.rounds + 1):
        if k > 0:
            q[1:-1, :6] += design()[0]
        rows = _leg_ik(skeleton, params, q[1:-1], y)
        rows = _blend_swings(rows, swing, stance, legs, fps, options.blend_fraction)
        q[1:-1] = np.clip(rows, skeleton.lower, skeleton.upper)
        q = _wrap(q, shift)
    grf = design()[1]
    weight = params.total_mass * skeleton.gravity
    tau = central_inverse_dynamics(skeleton, q, grf, fps, params.length, params.mass, params.radius)
    return BalancedStride(
        q=q,
        stance=stance,
        grf=grf,
        fps=float(fps),
        stride_length=float(speed / stride_frequency),
        residual_bw=tau[:, :6] / weight,
    )


def project_to_dynamics(
    skeleton: Skeleton,
    params: SegmentParameters,
    q: np.ndarray,
    grf: np.ndarray,
    fps: float,
    iterations: int = 4,
) -> np.ndarray:
    """Move the base so that the equations of motion hold exactly with the given GRF.

    Gauss-Newton on the six base coordinates of every frame: the base rows of the inverse
    dynamics on central differences (rows ``1..N-2``, GRF ``grf (N, n_feet, 3)`` in N, its
    end frames ignored) are driven to zero by the smallest change of the base trajectory
    (minimum-norm least squares: the linearised base rows leave the base's initial position
    and velocity free). The joint angles and the GRF are left alone; for a trajectory whose
    slack is already small, the base moves by a fraction of a millimetre.

    Returns
    -------
    numpy.ndarray
        The corrected coordinates ``(N, n_dof)``.
    """
    q = np.array(q, dtype=float)
    n = q.shape[0]
    weight = params.total_mass * skeleton.gravity
    forces = np.nan_to_num(np.asarray(grf, dtype=float)[1:-1])
    for _ in range(iterations):
        tau, _, m_acc, k_pos, c_vel = _base_terms(skeleton, params, q, fps, forces)
        residual = tau / weight
        rows, cols, vals = [], [], []
        for i in range(n - 2):
            blocks = {
                i: m_acc[i] * fps**2 - c_vel[i] * fps / 2,
                i + 1: -2 * m_acc[i] * fps**2 + k_pos[i],
                i + 2: m_acc[i] * fps**2 + c_vel[i] * fps / 2,
            }
            for frame, block in blocks.items():
                r, c = np.meshgrid(np.arange(6), np.arange(6), indexing="ij")
                rows.append((6 * i + r).ravel())
                cols.append((6 * frame + c).ravel())
                vals.append((block / weight).ravel())
        jac = sparse.csr_matrix(
            (np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
            shape=(6 * (n - 2), 6 * n),
        ).toarray()
        step = np.linalg.lstsq(jac, -residual.ravel(), rcond=None)[0]
        q[:, :6] += step.reshape(n, 6)
    return q


def simulation_options() -> KfteOptions:
    """K-FTE options of the predictive simulation (see :func:`simulate_gallop`).

    Freeform GRF (friction 1.3, at most 6 body weights per component); paws within 2 mm of
    the ground and slower than 0.05 m/s in stance; a quadratic (non-robust) reprojection
    cost, as the tracked projections are exact; small torque (1e-4) and motion-prior (1e-3)
    weights, no pose prior, and a small GRF-rate penalty (1 on squared body weights per
    frame), which keeps the forces from absorbing sub-millimetre wiggles of the trajectory
    as spikes at 1 kHz. The slack weight is set by :func:`simulate_gallop`.
    """
    return KfteOptions(
        friction=1.3,
        no_slip_speed=0.05,
        foot_band=0.002,
        max_grf_bw=6.0,
        torque_weight=1e-4,
        slack_weight=1e2,
        grf_rate_weight=1.0,
        motion_prior_scale=1e-3,
        fte=FteOptions(
            pose_prior_weight=0.0, loss_thresholds=(1e3, 2e3, 3e3), max_iter=3000, tol=1e-6
        ),
    )


def tile_stride(stride: BalancedStride, n_frames: int) -> tuple[np.ndarray, np.ndarray]:
    """Repeat a periodic stride over ``n_frames`` frames.

    Frame ``k`` is stride row ``(k - 1) % M + 1``, moved by whole strides along the path;
    the base passes the world origin (x, y) at the middle frame.

    Returns
    -------
    q : numpy.ndarray
        ``(n_frames, n_dof)`` coordinates.
    stance : numpy.ndarray
        ``(n_frames, n_feet)`` stance mask.
    """
    m = stride.stance.shape[0]
    k = np.arange(n_frames)
    row = (k - 1) % m + 1
    cycles = np.floor_divide(k - 1, m)
    q = stride.q[row].copy()
    step = stride.q[m + 1, :3] - stride.q[1, :3]
    q[:, :3] += cycles[:, None] * step
    q[:, :2] -= q[n_frames // 2, :2]
    return q, stride.stance[row - 1]


def simulate_gallop(
    skeleton: Skeleton,
    params: SegmentParameters,
    n_frames: int,
    fps: float = 1000.0,
    speed: float | None = None,
    heading: float = 0.0,
    stride_frequency: float | None = None,
    seed: int = 0,
    n_cameras: int = 4,
    options: KfteOptions | None = None,
    slack_weights: tuple[float, ...] = (1e2,),
    balance: BalanceOptions | None = None,
    verbose: bool = False,
) -> GallopSimulation:
    """Simulate a physically consistent gallop with the K-FTE (predictive simulation).

    The balanced stride (:func:`balanced_gallop`) is tiled over ``n_frames`` frames and seen
    by a virtual rig; :func:`~wildmotion.estimation.kfte.fit_kfte` (options
    :func:`simulation_options`) tracks its exact projections under the equations of motion,
    with the stride's stance schedule as contacts, once per entry of ``slack_weights``
    (each solve starts from the previous one). :func:`project_to_dynamics` then removes the
    remaining slack by moving the base (by well under a millimetre), and the torques
    follow from :func:`~wildmotion.skeleton.dynamics.inverse_dynamics` on central
    differences.

    One solve with slack weight 100 is enough: the K-FTE's slack stays at about 1e-2 body
    weights, which the projection removes. Larger weights make the 1 kHz problem stiff
    (slack weight 1e3 after 1e2 takes about 2 min and leaves 1e-3 body weights; 1e4 more than
    5 min; 1e8 does not converge in 3000 iterations).

    Parameters
    ----------
    skeleton : Skeleton
        The body model.
    params : SegmentParameters
        Segment dimensions of the subject.
    n_frames : int
        Number of simulation frames.
    fps : float, optional
        Simulation rate (Hz).
    speed, heading, stride_frequency, seed
        As for :func:`balanced_gallop` (speed and stride frequency default to the model's).
    n_cameras : int, optional
        Cameras of the virtual rig whose projections are tracked.
    options : KfteOptions, optional
        K-FTE options (default :func:`simulation_options`); ``slack_weight`` is replaced by
        each of ``slack_weights`` in turn.
    slack_weights : tuple of float, optional
        Dynamics slack weights of the successive K-FTE solves (squared body weights).
    balance : BalanceOptions, optional
        Options of the balance design.
    verbose : bool, optional
        Print IPOPT's log.

    Returns
    -------
    GallopSimulation
        Coordinates, GRF and torques at the simulation rate, and statistics.

    Raises
    ------
    wildmotion.errors.SolverError
        If the K-FTE does not converge.
    """
    t0 = time.perf_counter()
    stride = balanced_gallop(
        skeleton, params, fps, speed, heading, stride_frequency, seed=seed, options=balance
    )
    target, stance = tile_stride(stride, n_frames)
    design_s = time.perf_counter() - t0
    positions = marker_positions(skeleton, target, params)
    rig = virtual_rig(positions.reshape(-1, 3).mean(axis=0), n_cameras=n_cameras, seed=seed)
    detections = np.moveaxis(rig.project(positions), 0, 1)
    likelihood = np.where(np.isfinite(detections).all(axis=-1), 1.0, 0.0)
    options = options or simulation_options()
    stances = stances_from_mask(stance, skeleton.foot_names)
    q, solve_s, iterations = target, 0.0, 0
    for weight_k in slack_weights:
        result = fit_kfte(
            skeleton,
            params,
            rig,
            detections,
            likelihood,
            fps,
            q,
            stances,
            0.0,
            replace(options, slack_weight=float(weight_k)),
            verbose,
            prior="freeform",
        )
        q = result.q
        solve_s += result.timings["solve_s"] + result.timings["build_s"]
        iterations += result.stats.iterations
    weight = result.body_weight
    inner = slice(1, n_frames - 1)
    t1 = time.perf_counter()
    q = project_to_dynamics(skeleton, params, result.q, result.grf, fps)
    tau = central_inverse_dynamics(
        skeleton, q, result.grf[inner], fps, params.length, params.mass, params.radius
    )
    project_s = time.perf_counter() - t1
    torque = np.full((n_frames, skeleton.n_dof - 6), np.nan)
    torque[inner] = tau[:, 6:]
    stats = {
        "slack_max_bw": float(np.nanmax(np.abs(result.slack)) / weight),
        "residual_max_bw": float(np.abs(tau[:, :6]).max() / weight),
        "projection_max_mm": float(1000 * np.abs(q[:, :3] - result.q[:, :3]).max()),
        "tracking_mpe_mm": float(
            1000 * np.linalg.norm(marker_positions(skeleton, q, params) - positions, axis=-1).mean()
        ),
        "design_s": design_s,
        "solve_s": float(solve_s),
        "project_s": project_s,
        "iterations": float(iterations),
    }
    return GallopSimulation(
        q=q,
        grf=result.grf.copy(),
        torque=torque,
        stance=stance,
        fps=float(fps),
        target_q=target,
        stats=stats,
    )


def make_kinetic_synthetic_trial(
    seed: int = 0,
    camera_fps: float = 200.0,
    sim_fps: float = 1000.0,
    n_cameras: int = 4,
    subject: str | None = None,
    n_frames: int = 50,
    speed: float | None = None,
    direction: int = +1,
    start_frame: int = 0,
    margin: int = 5,
    slack_weights: tuple[float, ...] = (1e2,),
) -> KineticSyntheticTrial:
    """Make a physically consistent synthetic gallop with true GRF and joint torques.

    The gallop is simulated at ``sim_fps`` (:func:`simulate_gallop`) over the camera frames
    plus ``margin`` simulation frames at each end, sampled at ``camera_fps``, seen by a
    virtual rig (:func:`~wildmotion.synthetic.gallop.virtual_rig`) and detected with
    :func:`~wildmotion.synthetic.gallop.dlc_like_detections` (3 px noise, 5 % confident outliers,
    10 % missing). The contact windows are the camera frames at which a foot is in stance in
    the simulation (where its true GRF may be non-zero).

    Parameters
    ----------
    seed : int, optional
        Random seed (trajectory variation, rig, detections).
    camera_fps : float, optional
        Camera frame rate (Hz); ``sim_fps / camera_fps`` must be a whole number.
    sim_fps : float, optional
        Simulation rate (Hz); a stride (``sim_fps`` over the model's stride frequency, 4 Hz
        for the cheetah: 250 frames at 1 kHz) must be a whole number of frames too.
    n_cameras : int, optional
        Number of cameras.
    subject : str, optional
        Subject of the cheetah model (default the model's synthetic gallop subject,
        ``[synthetic.gallop] subject``).
    n_frames : int, optional
        Camera frames (50 at 200 Hz is one cheetah stride).
    speed : float, optional
        Running speed (m/s); default the model's.
    direction : {+1, -1}, optional
        Run along +x or -x.
    start_frame : int, optional
        Camera-1 frame number of the first frame.
    margin : int, optional
        Simulation frames before the first and after the last camera frame (>= 1).
    slack_weights : tuple of float, optional
        Slack weights of the K-FTE solves of the simulation (see :func:`simulate_gallop`).

    Returns
    -------
    KineticSyntheticTrial
        The trial with its kinematic and kinetic truth.
    """
    if direction not in (1, -1):
        raise ValueError(f"direction must be +1 or -1, got {direction}")
    ratio = sim_fps / camera_fps
    step = int(round(ratio))
    if abs(ratio - step) > 1e-9 or step < 1:
        raise ValueError(f"sim_fps / camera_fps must be a whole number, got {ratio}")
    if margin < 1 or n_frames < 5:
        raise ValueError("margin must be >= 1 and n_frames >= 5")
    t0 = time.perf_counter()
    skeleton = load_skeleton("cheetah")
    gait = gait_of(skeleton)
    params = skeleton.parameters(gait.subject if subject is None else subject)
    heading = 0.0 if direction > 0 else np.pi
    n_sim = (n_frames - 1) * step + 1 + 2 * margin
    sim = simulate_gallop(
        skeleton,
        params,
        n_sim,
        sim_fps,
        speed,
        heading,
        seed=seed,
        n_cameras=n_cameras,
        slack_weights=slack_weights,
    )
    index = margin + step * np.arange(n_frames)
    weight = params.total_mass * skeleton.gravity
    stride = int(round(sim_fps / gait.stride_frequency))
    inner = sim.grf[1 : 1 + stride, :, 2]
    stats = dict(sim.stats)
    stats["vertical_impulse_ratio"] = float(inner.sum() / stride / weight)
    stats["generation_s"] = time.perf_counter() - t0
    contacts = windows_from_mask(sim.stance[index], skeleton.foot_names, start_frame, "simulation")
    return rendered_trial(
        skeleton,
        params,
        sim.q[index],
        camera_fps,
        start_frame,
        n_cameras,
        seed,
        contacts,
        f"synthetic_kinetic_{params.subject}_seed{seed}",
        trial_type=KineticSyntheticTrial,
        grf_true=sim.grf[index],
        torque_true=sim.torque[index],
        joint_names=skeleton.joint_angle_names,
        foot_names=skeleton.foot_names,
        sim_fps=float(sim_fps),
        sim_offset=int(margin),
        sim_stats=stats,
    )
