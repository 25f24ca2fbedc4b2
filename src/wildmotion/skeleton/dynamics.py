"""Inverse dynamics of a :class:`~wildmotion.model.skeleton.Skeleton` by recursive Newton-Euler.

The pass is written with CasADi SX (3x3 rotations and 3-vectors, world frame) in the model's
own generalised coordinates: base position, base Z-Y-X Euler angles, then the joint angles. It
gives ``tau = M(q) qdd + h(q, qd) - J_feet(q)^T F``; the first six entries are the (unactuated)
base force and the generalised forces conjugate to the base Euler angles, the rest the torques
about the joint axes, so that ``tau . qd`` is the power of the actuators.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np

from wildmotion.model.geometry import axis_rotation
from wildmotion.model.skeleton import AXES, Skeleton
from wildmotion.skeleton.kinematics import link_frames

_UNIT = {a: ca.DM([1.0 if j == i else 0.0 for j in range(3)]) for a, i in AXES.items()}


def cylinder_inertia(length: Any, mass: Any, radius: Any, alignment: tuple) -> ca.SX:
    """Principal moments of inertia ``(3,)`` of a solid cylinder about its centre (kg m^2).

    The long axis is the body axis of ``alignment``: ``m r^2 / 2`` about it and
    ``m (3 r^2 + L^2) / 12`` about the two others.
    """
    wide = mass * (3 * radius**2 + length**2) / 12
    long = mass * radius**2 / 2
    axis = int(np.argmax(np.abs(alignment)))
    return ca.vertcat(*[long if j == axis else wide for j in range(3)])


def newton_euler(
    skeleton: Skeleton,
    q: Any,
    qd: Any,
    qdd: Any,
    length: Any,
    mass: Any,
    radius: Any,
    foot_forces: Any = None,
    gravity: float = 9.81,
) -> ca.SX:
    """Generalised forces ``(n_dof, 1)`` from one recursive Newton-Euler pass (symbolic).

    Parameters
    ----------
    skeleton : Skeleton
        The body model.
    q, qd, qdd : casadi.SX
        Generalised coordinates and their first and second time derivatives.
    length, mass, radius : casadi.SX or numpy.ndarray
        Link dimensions in link order (m, kg, m).
    foot_forces : casadi.SX, optional
        ``(3, n_feet)`` world-frame forces on the feet (N); none when omitted.
    gravity : float
        Gravitational acceleration along ``-z`` (m/s^2).
    """
    links = skeleton.links
    frames = link_frames(skeleton, q, length, radius)
    index = {name: i for i, name in enumerate(skeleton.link_names)}
    g = ca.DM([0.0, 0.0, -gravity])
    omega, alpha, acc, origin, force, moment = [], [], [], [], [], []
    joint_axes: list[list[tuple[int, ca.SX]]] = []
    k = 0
    # Outward: angular velocity/acceleration, CoM acceleration, then the net force and the
    # moment about the joint origin that each link needs by itself.
    for i, link in enumerate(links):
        frame = frames[i]
        if link.parent is None:
            o, a_o, k = frame.com, qdd[0:3], 3
            w, al, rot = ca.SX.zeros(3), ca.SX.zeros(3), ca.SX.eye(3)
        else:
            p = index[link.parent]
            o, r = frame.top, frame.top - frames[p].com
            a_o = acc[p] + ca.cross(alpha[p], r) + ca.cross(omega[p], ca.cross(omega[p], r))
            w, al, rot = omega[p], alpha[p], frames[p].rotation
        axes = []
        for name in link.joint.axes:
            a = rot @ _UNIT[name]  # joint axis in world, fixed in the frame before it
            al = al + a * qdd[k] + ca.cross(w, a) * qd[k]
            w = w + a * qd[k]
            rot = rot @ axis_rotation(name, q[k])
            axes.append((k, a))
            k += 1
        rc = frame.com - o
        a_c = a_o + ca.cross(al, rc) + ca.cross(w, ca.cross(w, rc))
        inertia = cylinder_inertia(length[i], mass[i], radius[i], link.alignment)
        w_b, al_b = frame.rotation.T @ w, frame.rotation.T @ al
        f = mass[i] * (a_c - g)
        n_c = frame.rotation @ (inertia * al_b + ca.cross(w_b, inertia * w_b))
        omega.append(w)
        alpha.append(al)
        acc.append(a_c)
        origin.append(o)
        joint_axes.append(axes)
        force.append(f)
        moment.append(n_c + ca.cross(rc, f))
    if foot_forces is not None:
        for j, foot in enumerate(skeleton.feet):
            i = index[foot.link]
            f_ext = foot_forces[:, j]
            force[i] = force[i] - f_ext
            moment[i] = moment[i] - ca.cross(frames[i].point(foot.anchor) - origin[i], f_ext)
    # Inward: accumulate subtree forces and moments, project the moments on the joint axes.
    tau: list[Any] = [0.0] * skeleton.n_dof
    for i in reversed(range(len(links))):
        for k, a in joint_axes[i]:
            tau[k] = ca.dot(a, moment[i])
        parent = links[i].parent
        if parent is None:
            tau[0:3] = [force[i][0], force[i][1], force[i][2]]
        else:
            p = index[parent]
            force[p] = force[p] + force[i]
            moment[p] = moment[p] + moment[i] + ca.cross(origin[i] - origin[p], force[i])
    return ca.vertcat(*tau)


def _com(skeleton: Skeleton, q: Any, length: Any, mass: Any, radius: Any) -> ca.SX:
    frames = link_frames(skeleton, q, length, radius)
    weighted = sum((mass[i] * fr.com for i, fr in enumerate(frames)), ca.SX.zeros(3))
    return weighted / ca.sum1(mass)


@dataclass(frozen=True)
class DynamicsFunctions:
    """CasADi functions of one skeleton topology (dimensions are inputs).

    Attributes
    ----------
    inverse_dynamics : casadi.Function
        ``(q, qd, qdd, length, mass, radius, foot_forces) -> tau`` (``n_dof``).
    mass_matrix : casadi.Function
        ``(q, length, mass, radius) -> M`` (``n_dof x n_dof``).
    bias : casadi.Function
        ``(q, qd, length, mass, radius) -> h``: Coriolis, centrifugal and gravity forces.
    centre_of_mass : casadi.Function
        ``(q, length, mass, radius) -> c``: whole-body centre of mass (3, m).
    """

    inverse_dynamics: ca.Function
    mass_matrix: ca.Function
    bias: ca.Function
    centre_of_mass: ca.Function


def _build_dynamics_functions(skeleton: Skeleton, gravity: float) -> DynamicsFunctions:
    n, n_links = skeleton.n_dof, len(skeleton.links)
    q, qd, qdd = ca.SX.sym("q", n), ca.SX.sym("qd", n), ca.SX.sym("qdd", n)
    dims = [ca.SX.sym(name, n_links) for name in ("length", "mass", "radius")]
    forces = ca.SX.sym("foot_forces", 3, len(skeleton.feet))
    tau = newton_euler(skeleton, q, qd, qdd, *dims, forces, gravity)
    tau_a = newton_euler(skeleton, q, ca.SX.zeros(n), qdd, *dims, None, 0.0)
    bias = newton_euler(skeleton, q, qd, ca.SX.zeros(n), *dims, None, gravity)
    dim_names = ["length", "mass", "radius"]
    return DynamicsFunctions(
        inverse_dynamics=ca.Function(
            "inverse_dynamics",
            [q, qd, qdd, *dims, forces],
            [tau],
            ["q", "qd", "qdd", *dim_names, "foot_forces"],
            ["tau"],
        ),
        mass_matrix=ca.Function(
            "mass_matrix", [q, *dims], [ca.jacobian(tau_a, qdd)], ["q", *dim_names], ["M"]
        ),
        bias=ca.Function("bias", [q, qd, *dims], [bias], ["q", "qd", *dim_names], ["h"]),
        centre_of_mass=ca.Function(
            "centre_of_mass", [q, *dims], [_com(skeleton, q, *dims)], ["q", *dim_names], ["com"]
        ),
    )


def dynamics_functions(skeleton: Skeleton, gravity: float | None = None) -> DynamicsFunctions:
    """Symbolic dynamics of ``skeleton``, built once per skeleton object and gravity.

    ``gravity`` defaults to the model's ``skeleton.gravity``.
    """
    g = float(skeleton.gravity if gravity is None else gravity)
    cache = skeleton.__dict__.setdefault("_dynamics_functions", {})
    if g not in cache:
        cache[g] = _build_dynamics_functions(skeleton, g)
    return cache[g]


def _symbolic(*args: Any) -> bool:
    return any(isinstance(a, ca.SX | ca.MX) for a in args)


def _per_frame(fn: ca.Function, frames: list[np.ndarray], shared: list[Any]) -> np.ndarray:
    """Evaluate ``fn`` numerically; 2-D first inputs are ``(n_frames, ...)`` batches."""
    if frames[0].ndim != 2:
        return np.asarray(fn(*frames, *shared)).squeeze(axis=-1)
    cols = [x.T for x in frames]
    return np.asarray(fn.map(frames[0].shape[0])(*cols, *shared)).T


def inverse_dynamics(
    skeleton: Skeleton,
    q: Any,
    qd: Any,
    qdd: Any,
    length: Any,
    mass: Any,
    radius: Any,
    foot_forces: Any = None,
    gravity: float | None = None,
) -> ca.SX | ca.MX | np.ndarray:
    """Generalised forces ``tau = M(q) qdd + h(q, qd) - J_feet(q)^T F``.

    Parameters
    ----------
    skeleton : Skeleton
        The body model.
    q, qd, qdd : casadi.SX, casadi.MX or numpy.ndarray
        Generalised coordinates and their time derivatives (Euler-angle rates for the base),
        ``(n_dof,)``, or ``(n_frames, n_dof)`` for numeric batches.
    length, mass, radius : casadi.SX or numpy.ndarray
        Link dimensions in link order (m, kg, m).
    foot_forces : casadi.SX or numpy.ndarray, optional
        ``(3, n_feet)`` world-frame forces on ``skeleton.feet`` (N), ``(n_frames, 3, n_feet)``
        for batches; zero when omitted.
    gravity : float, optional
        Gravitational acceleration along ``-z``; the model's ``skeleton.gravity`` by default.

    Returns
    -------
    casadi.SX, casadi.MX or numpy.ndarray
        ``tau``: base force (world x, y, z), base Euler-angle forces, joint torques; symbolic
        if any input is, else a ``(n_dof,)`` or ``(n_frames, n_dof)`` array.
    """
    fn = dynamics_functions(skeleton, gravity).inverse_dynamics
    args = [q, qd, qdd, length, mass, radius, foot_forces]
    if _symbolic(*args):
        if foot_forces is None:
            args[-1] = ca.DM.zeros(3, len(skeleton.feet))
        return fn(*args)
    q, qd, qdd = (np.asarray(x, dtype=float) for x in (q, qd, qdd))
    n_frames = q.shape[0] if q.ndim == 2 else 1
    if foot_forces is None:
        forces = np.zeros((3, len(skeleton.feet) * n_frames))
    else:  # map() takes a batch of forces as one (3, n_frames * n_feet) block
        forces = np.asarray(foot_forces, dtype=float)
        forces = forces.transpose(1, 0, 2).reshape(3, -1) if forces.ndim == 3 else forces
    shared = [np.asarray(x, dtype=float) for x in (length, mass, radius)]
    return _per_frame(fn, [q, qd, qdd], [*shared, forces])


def mass_matrix(
    skeleton: Skeleton, q: Any, length: Any, mass: Any, radius: Any
) -> ca.SX | ca.MX | np.ndarray:
    """Joint-space mass matrix ``M(q)`` (``n_dof x n_dof``) in the model's coordinates."""
    out = dynamics_functions(skeleton).mass_matrix(q, length, mass, radius)
    return out if _symbolic(out) else np.asarray(out)


def total_mass(mass: Any) -> Any:
    """Total body mass: the sum of the link masses (kg)."""
    return ca.sum1(mass) if _symbolic(mass) else float(np.sum(np.asarray(mass, dtype=float)))


def centre_of_mass(
    skeleton: Skeleton, q: Any, length: Any, mass: Any, radius: Any
) -> ca.SX | ca.MX | np.ndarray:
    """Whole-body centre of mass (m): ``(3,)``, or ``(n_frames, 3)`` for ``q (n_frames, n_dof)``.

    Symbolic if any input is a CasADi symbol.
    """
    fn = dynamics_functions(skeleton).centre_of_mass
    if _symbolic(q, length, mass, radius):
        return fn(q, length, mass, radius)
    q = np.asarray(q, dtype=float)
    shared = [np.asarray(x, dtype=float) for x in (length, mass, radius)]
    return _per_frame(fn, [q], shared)


def central_inverse_dynamics(
    skeleton: Skeleton,
    q: np.ndarray,
    grf: np.ndarray,
    fps: float,
    length: np.ndarray,
    mass: np.ndarray,
    radius: np.ndarray,
) -> np.ndarray:
    """:func:`inverse_dynamics` of a sampled trajectory, rates from central differences.

    Parameters
    ----------
    skeleton : Skeleton
        The body model.
    q : numpy.ndarray
        ``(N, n_dof)`` coordinates.
    grf : numpy.ndarray
        ``(N - 2, n_feet, 3)`` world-frame forces on the feet (N) at frames ``1..N-2``.
    fps : float
        Frame rate of ``q`` (Hz).
    length, mass, radius : numpy.ndarray
        Link dimensions.

    Returns
    -------
    numpy.ndarray
        ``(N - 2, n_dof)`` generalised forces at frames ``1..N-2``.
    """
    vel = (q[2:] - q[:-2]) * fps / 2
    acc = (q[2:] - 2 * q[1:-1] + q[:-2]) * fps**2
    forces = np.asarray(grf, dtype=float).transpose(0, 2, 1)  # (n, 3, n_feet)
    return inverse_dynamics(skeleton, q[1:-1], vel, acc, length, mass, radius, forces)


__all__ = [
    "DynamicsFunctions",
    "central_inverse_dynamics",
    "centre_of_mass",
    "cylinder_inertia",
    "dynamics_functions",
    "inverse_dynamics",
    "mass_matrix",
    "newton_euler",
    "total_mass",
]
