"""Forward kinematics of a :class:`~wildmotion.model.skeleton.Skeleton`, written once in CasADi.

The symbolic expressions are wrapped in :class:`casadi.Function` objects that are evaluated
numerically too, so the optimiser and the numeric code use the same formula.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np
from scipy.spatial.transform import Rotation

from wildmotion.model.geometry import axis_rotation
from wildmotion.model.skeleton import AXES, Skeleton, evaluate_expression


@dataclass
class LinkFrame:
    """Symbolic pose of one link: rotation (body to world) and its top, centre and bottom."""

    rotation: ca.SX
    top: ca.SX
    com: ca.SX
    bottom: ca.SX

    def point(self, anchor: str) -> ca.SX:
        """The named anchor point."""
        return {"top": self.top, "com": self.com, "bottom": self.bottom}[anchor]


def link_frames(
    skeleton: Skeleton, q: Any, length: Any, radius: Any, rotations: list | None = None
) -> list[LinkFrame]:
    """Poses of all links for generalised coordinates ``q`` (symbolic or numeric).

    Parameters
    ----------
    skeleton : Skeleton
        The body model.
    q : casadi.SX
        Generalised coordinates, length ``skeleton.n_dof``.
    length, radius : casadi.SX or numpy.ndarray
        Link lengths and radii in link order (m).
    rotations : list, optional
        Body-to-world rotation of every link; when given, the joint angles in ``q`` are
        ignored (only the base position ``q[:3]`` is used).
    """
    frames: list[LinkFrame] = []
    index = {name: i for i, name in enumerate(skeleton.link_names)}
    k = 0
    for i, link in enumerate(skeleton.links):
        joint = link.joint
        align = ca.DM(link.alignment)
        if joint.type == "free":
            origin = ca.vertcat(q[k], q[k + 1], q[k + 2])
            k += 3
            rot = ca.SX.eye(3)
        else:
            parent = frames[index[link.parent]]
            pi = index[link.parent]
            names = {"length": length[pi], "radius": radius[pi]}
            offset = ca.vertcat(*[evaluate_expression(o, names) for o in link.attach.offset])
            origin = parent.point(link.attach.anchor) + parent.rotation @ offset
            rot = parent.rotation
        for axis in joint.axes:
            rot = rot @ axis_rotation(axis, q[k])
            k += 1
        if rotations is not None:
            rot = rotations[i]
        half = 0.5 * length[i] * (rot @ align)
        if joint.type == "free":
            frames.append(LinkFrame(rot, origin - half, origin, origin + half))
        else:
            frames.append(LinkFrame(rot, origin, origin + half, origin + 2 * half))
    return frames


def _anchored_points(skeleton: Skeleton, frames: list[LinkFrame], items: list, length, radius):
    index = {name: i for i, name in enumerate(skeleton.link_names)}
    cols = []
    for item in items:
        i = index[item.link]
        frame = frames[i]
        offset = getattr(item, "offset", (0.0, 0.0, 0.0))
        names = {"length": length[i], "radius": radius[i]}
        off = ca.vertcat(*[evaluate_expression(o, names) for o in offset])
        cols.append(frame.point(item.anchor) + frame.rotation @ off)
    return ca.horzcat(*cols)


@dataclass(frozen=True)
class KinematicFunctions:
    """CasADi functions of one skeleton topology (dimensions are inputs, so subjects share them).

    Attributes
    ----------
    markers : casadi.Function
        ``(q, length, radius) -> (3, n_markers)`` marker positions (m).
    feet : casadi.Function
        ``(q, length, radius) -> (3, n_feet)`` contact point positions (m).
    """

    markers: ca.Function
    feet: ca.Function
    markers_from_rotations: ca.Function


def _build_kinematic_functions(skeleton: Skeleton) -> KinematicFunctions:
    n_links = len(skeleton.links)
    q = ca.SX.sym("q", skeleton.n_dof)
    length = ca.SX.sym("length", n_links)
    radius = ca.SX.sym("radius", n_links)
    frames = link_frames(skeleton, q, length, radius)
    markers = _anchored_points(skeleton, frames, skeleton.markers, length, radius)
    feet = _anchored_points(skeleton, frames, skeleton.feet, length, radius)
    args = [q, length, radius]
    names = ["q", "length", "radius"]
    rot = ca.SX.sym("rotations", 3, 3 * n_links)
    base = ca.SX.sym("base_position", 3)
    q_base = ca.vertcat(base, ca.SX.zeros(skeleton.n_dof - 3))
    rot_list = [rot[:, 3 * i : 3 * i + 3] for i in range(n_links)]
    frames_r = link_frames(skeleton, q_base, length, radius, rot_list)
    markers_r = _anchored_points(skeleton, frames_r, skeleton.markers, length, radius)
    return KinematicFunctions(
        markers=ca.Function("markers", args, [markers], names, ["markers"]),
        feet=ca.Function("feet", args, [feet], names, ["feet"]),
        markers_from_rotations=ca.Function(
            "markers_from_rotations", [base, rot, length, radius], [markers_r]
        ),
    )


def kinematic_functions(skeleton: Skeleton) -> KinematicFunctions:
    """Symbolic forward kinematics of ``skeleton``, built once per skeleton object."""
    cached = skeleton.__dict__.get("_kinematic_functions")
    if cached is None:
        cached = _build_kinematic_functions(skeleton)
        skeleton.__dict__["_kinematic_functions"] = cached
    return cached


def _evaluate(fn: ca.Function, q: np.ndarray, length: np.ndarray, radius: np.ndarray) -> np.ndarray:
    q = np.atleast_2d(np.asarray(q, dtype=float))
    out = fn.map(q.shape[0])(q.T, np.asarray(length), np.asarray(radius))
    n_points = fn.size2_out(0)
    return np.asarray(out).reshape(3, q.shape[0], n_points).transpose(1, 2, 0)


def marker_positions(skeleton: Skeleton, q: np.ndarray, params: Any) -> np.ndarray:
    """Marker positions ``(n_frames, n_markers, 3)`` (m) for coordinates ``q (n_frames, n_dof)``."""
    fn = kinematic_functions(skeleton).markers
    return _evaluate(fn, q, params.length, params.radius)


def foot_positions(skeleton: Skeleton, q: np.ndarray, params: Any) -> np.ndarray:
    """Contact point positions ``(n_frames, n_feet, 3)`` (m)."""
    fn = kinematic_functions(skeleton).feet
    return _evaluate(fn, q, params.length, params.radius)


def marker_positions_from_rotations(
    skeleton: Skeleton, base_position: np.ndarray, rotations: dict[str, np.ndarray], params: Any
) -> np.ndarray:
    """Marker positions ``(n_frames, n_markers, 3)`` from the world rotation of every link.

    This is forward kinematics in absolute link orientations (the reference implementation's
    coordinates); joints are not enforced.
    """
    fn = kinematic_functions(skeleton).markers_from_rotations
    base = np.atleast_2d(base_position)
    out = []
    for k in range(base.shape[0]):
        rot = np.concatenate([rotations[name][k] for name in skeleton.link_names], axis=1)
        out.append(np.asarray(fn(base[k], rot, params.length, params.radius)).T)
    return np.stack(out)


def _joint_angles(relative: np.ndarray, axes: tuple[str, ...]) -> np.ndarray:
    rest = [a for a in "xyz" if a not in axes]
    sequence = "".join(axes) + "".join(rest)
    angles = Rotation.from_matrix(relative).as_euler(sequence.upper())
    return angles[:, : len(axes)]


def coordinates_from_link_rotations(
    skeleton: Skeleton, base_position: np.ndarray, rotations: dict[str, np.ndarray]
) -> np.ndarray:
    """Generalised coordinates from world rotations of every link.

    Parameters
    ----------
    skeleton : Skeleton
        The body model.
    base_position : numpy.ndarray
        ``(n_frames, 3)`` position of the root link's centre (m).
    rotations : dict of str to numpy.ndarray
        Link name to ``(n_frames, 3, 3)`` body-to-world rotation.

    Returns
    -------
    numpy.ndarray
        ``(n_frames, n_dof)`` coordinates, angles unwrapped over frames. Rotation about axes a
        joint does not have is dropped (it is ~0 for rotations the model can represent).
    """
    cols = [np.asarray(base_position, dtype=float)]
    index = {name: i for i, name in enumerate(skeleton.link_names)}
    for link in skeleton.links:
        rot = rotations[link.name]
        if link.parent is not None:
            parent = rotations[skeleton.links[index[link.parent]].name]
            rot = np.einsum("nji,njk->nik", parent, rot)
        cols.append(np.unwrap(_joint_angles(rot, link.joint.axes), axis=0))
    return np.concatenate(cols, axis=1)


def link_rotations_from_euler_angles(
    skeleton: Skeleton, q_abs: np.ndarray, names: list[str]
) -> dict[str, np.ndarray]:
    """World rotation of every link from absolute Euler angles (the reference's coordinates).

    Parameters
    ----------
    skeleton : Skeleton
        The body model.
    q_abs : numpy.ndarray
        ``(n_frames, n)`` coordinates in the reference implementation's layout: the root link's
        centre ``x``, ``y``, ``z`` (m) first, then for every link its world orientation as
        ``<link>_phi``, ``<link>_theta``, ``<link>_psi`` (rad), the rotation being
        ``Rz(psi) Ry(theta) Rx(phi)`` (:func:`euler_zyx_matrix`).
    names : list of str
        Name of each column of ``q_abs`` (e.g. a reference file's ``q_names``).

    Returns
    -------
    dict of str to numpy.ndarray
        Link name to ``(n_frames, 3, 3)`` body-to-world rotation.

    Raises
    ------
    ValueError
        If a link's angle has no column.
    """
    column = {str(name): i for i, name in enumerate(names)}
    try:
        return {
            link: euler_zyx_matrix(
                *(q_abs[:, column[f"{link}_{angle}"]] for angle in ("psi", "theta", "phi"))
            )
            for link in skeleton.link_names
        }
    except KeyError as err:
        raise ValueError(f"no column {err.args[0]!r} among the coordinates {list(names)}") from err


def coordinates_from_euler_angles(
    skeleton: Skeleton, q_abs: np.ndarray, names: list[str]
) -> np.ndarray:
    """Generalised coordinates from absolute link orientations given as Euler angles.

    ``q_abs`` and ``names`` as for :func:`link_rotations_from_euler_angles`; returns the
    ``(n_frames, n_dof)`` coordinates of :func:`coordinates_from_link_rotations`.
    """
    rotations = link_rotations_from_euler_angles(skeleton, q_abs, names)
    return coordinates_from_link_rotations(skeleton, q_abs[:, :3], rotations)


def euler_zyx_matrix(yaw: np.ndarray, pitch: np.ndarray, roll: np.ndarray) -> np.ndarray:
    """``Rz(yaw) Ry(pitch) Rx(roll)`` for arrays of angles: ``(..., 3, 3)``."""
    angles = np.stack(np.broadcast_arrays(yaw, pitch, roll), axis=-1)
    flat = Rotation.from_euler("ZYX", angles.reshape(-1, 3)).as_matrix()
    return flat.reshape(*angles.shape[:-1], 3, 3)


__all__ = [
    "AXES",
    "KinematicFunctions",
    "axis_rotation",
    "coordinates_from_euler_angles",
    "coordinates_from_link_rotations",
    "euler_zyx_matrix",
    "foot_positions",
    "kinematic_functions",
    "link_frames",
    "link_rotations_from_euler_angles",
    "marker_positions",
    "marker_positions_from_rotations",
]
