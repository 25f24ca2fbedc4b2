"""The estimate contract: what an estimate dataset holds and how its consumers read it.

An estimate is an :class:`xarray.Dataset` (written to ``estimate.nc`` by
:func:`wildmotion.io.estimate.write_estimate`) with

- coordinates ``frame`` (camera-1 video frame, int), ``time`` (s, along ``frame``), ``keypoint``
  (model marker names), ``space`` (``x``, ``y``, ``z``), ``view`` (camera names), ``uv``
  (``u``, ``v``), ``dof`` (generalised coordinate names), ``joint`` (joint angle names),
  ``foot`` (contact points of the model) and, for kinetic estimates, ``base_dof``;
- the data variables of :data:`VARIABLES` (dims and units there); only those of
  :data:`REQUIRED_VARIABLES` must exist, the others are checked where present;
- attributes ``trial``, ``subject``, ``model``, ``fps``, ``method``, ``options`` (dict),
  ``likelihood_threshold``, ``solver_status``, ``success``, ``iterations``, ``objective``,
  ``build_time_s``, ``solve_time_s``, ``total_time_s``, ``versions`` (dict), ``cameras``
  (see :func:`rig_to_attr`), ``frame_offsets``, ``ground_height_m``, ``body_mass_kg`` and,
  for kinetic estimates, ``body_weight_N``; and what the figures and metrics need to know of
  the model (:func:`skeleton_attrs`): ``segments``, ``foot_titles``, ``joint_panels``,
  ``pck_head_markers``, ``gravity_m_s2``, ``joint_limits`` and ``joint_positive``.

Consumers (metrics, figures, exports) read the estimate through the accessors here rather than
through ``ds.attrs``, so that every fallback is written once.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np
import xarray as xr

from wildmotion.model.cameras import Camera, CameraRig
from wildmotion.model.detections import keypoint_reprojection
from wildmotion.model.skeleton import AXES, JointPanel, Skeleton


@dataclass(frozen=True)
class Variable:
    """A data variable of the estimate: its dims (any order) and units."""

    dims: tuple[str, ...]
    units: str
    description: str


#: The data variables of an estimate.
VARIABLES: dict[str, Variable] = {
    "position": Variable(("frame", "keypoint", "space"), "m", "marker positions, world, z up"),
    "q": Variable(("frame", "dof"), "m (base_x/y/z), rad (angles)", "generalised coordinates"),
    "joint_angle": Variable(("frame", "joint"), "rad", "joint angles"),
    "reprojection_residual": Variable(
        ("frame", "view", "keypoint", "uv"), "px", "projection minus detection"
    ),
    "detection": Variable(("frame", "view", "keypoint", "uv"), "px", "2D detections"),
    "likelihood": Variable(("frame", "view", "keypoint"), "1", "detection confidences"),
    "triangulated_position": Variable(
        ("frame", "keypoint", "space"), "m", "robust triangulation used to initialise"
    ),
    "foot_position": Variable(("frame", "foot", "space"), "m", "contact point of each foot"),
    "fte_position": Variable(("frame", "keypoint", "space"), "m", "kinematic FTE (K-FTE only)"),
    "torque": Variable(("frame", "joint"), "N m", "joint torques (K-FTE)"),
    "grf": Variable(("frame", "foot", "space"), "N", "ground reaction forces (K-FTE)"),
    "grf_prior": Variable(("frame", "foot", "space"), "N", "GRF prior profile (sinusoidal)"),
    "grf_prior_sd": Variable(
        ("frame", "foot", "space"), "N", "standard deviation of grf_prior (kfte-learned)"
    ),
    "contact": Variable(("frame", "foot"), "1", "1 where the foot may carry load"),
    "dynamics_slack": Variable(
        ("frame", "base_dof"), "N (base_x/y/z), N m (angles)", "unactuated base residual"
    ),
}

#: Variables with a per-frame standard deviation ``<variable>_sd`` (same dims and units).
UNCERTAIN_VARIABLES = ("position", "q", "joint_angle", "foot_position", "torque", "grf")

VARIABLES.update(
    {
        f"{name}_sd": Variable(
            VARIABLES[name].dims,
            VARIABLES[name].units,
            f"standard deviation of {name} (wildmotion.estimation.uncertainty)",
        )
        for name in UNCERTAIN_VARIABLES
    }
)
VARIABLES["grf_total_sd"] = Variable(
    ("frame", "space"), "N", "standard deviation of the GRF summed over the feet (K-FTE)"
)

#: The data variables every estimate has.
REQUIRED_VARIABLES = ("position",)

#: Likelihood threshold of an estimate that does not record one.
DEFAULT_LIKELIHOOD_THRESHOLD = 0.5


def validate_estimate(ds: xr.Dataset, source: str) -> None:
    """Check that a dataset follows the estimate layout.

    Every variable of :data:`REQUIRED_VARIABLES` must exist and every variable of
    :data:`VARIABLES` that exists must have its dims (in any order).

    Parameters
    ----------
    ds : xarray.Dataset
        The dataset.
    source : str
        Where it came from (a file name), for the messages.

    Raises
    ------
    ValueError
        Naming ``source``, the variable and the missing or unexpected dims.
    """
    for name in REQUIRED_VARIABLES:
        if name not in ds.data_vars:
            dims = ", ".join(VARIABLES[name].dims)
            raise ValueError(
                f"{source} is not a wildmotion estimate: no {name!r} variable ({name}({dims}))"
            )
    for name, spec in VARIABLES.items():
        if name in ds.data_vars and set(ds[name].dims) != set(spec.dims):
            missing = sorted(set(spec.dims) - set(ds[name].dims))
            extra = sorted(set(ds[name].dims) - set(spec.dims))
            raise ValueError(
                f"{source}: variable {name!r} must have dims ({', '.join(spec.dims)}); got "
                f"({', '.join(map(str, ds[name].dims))}): missing {missing}, unexpected {extra}"
            )


def require_variables(ds: xr.Dataset, *names: str, purpose: str) -> None:
    """Raise a clear error if the estimate lacks variables a consumer needs.

    Parameters
    ----------
    ds : xarray.Dataset
        The estimate.
    *names : str
        The variables needed.
    purpose : str
        What cannot be done without them (ends the message).

    Raises
    ------
    ValueError
        Naming the missing variables.
    """
    missing = [n for n in names if n not in ds.variables]
    if missing:
        raise ValueError(f"the estimate has no {', '.join(missing)}; {purpose}")


def _positive(value: Any) -> float | None:
    """``value`` as a float if it is a finite positive number, else None."""
    if isinstance(value, int | float | np.number) and not isinstance(value, bool):
        if np.isfinite(value) and value > 0:
            return float(value)
    return None


def frame_rate(data: xr.Dataset | xr.DataArray) -> float | None:
    """Frame rate (Hz): attr ``fps``, else the median of d(frame)/d(time); None if unknown.

    Parameters
    ----------
    data : xarray.Dataset or xarray.DataArray
        An estimate (or a force-plate array) with a ``frame`` and optionally a ``time`` (s)
        coordinate.

    Returns
    -------
    float or None
        The frame rate, or None without a positive ``fps`` and a usable ``time``.
    """
    fps = _positive(data.attrs.get("fps"))
    if fps is not None:
        return fps
    if "time" in data.coords and data.sizes.get("frame", 0) > 1:
        dt = np.diff(np.asarray(data["time"].to_numpy(), dtype=float))
        df = np.diff(np.asarray(data["frame"].to_numpy(), dtype=float))
        ok = np.isfinite(dt) & (dt > 0) & (df > 0)
        if ok.any():
            return float(np.median(df[ok] / dt[ok]))
    return None


def body_weight(ds: xr.Dataset) -> float | None:
    """Body weight (N): attr ``body_weight_N``, else ``body_mass_kg`` x ``gravity_m_s2``.

    Parameters
    ----------
    ds : xarray.Dataset
        The estimate.

    Returns
    -------
    float or None
        The weight, or None where the estimate records neither a weight nor a mass and the
        model's gravity.
    """
    weight = _positive(ds.attrs.get("body_weight_N"))
    if weight is not None:
        return weight
    mass = _positive(ds.attrs.get("body_mass_kg"))
    gravity = _positive(ds.attrs.get("gravity_m_s2"))
    return None if mass is None or gravity is None else mass * gravity


def likelihood_threshold(ds: xr.Dataset) -> float:
    """The likelihood threshold of the fit (attr ``likelihood_threshold``, default 0.5).

    Parameters
    ----------
    ds : xarray.Dataset
        The estimate.

    Returns
    -------
    float
        Detections with a likelihood above it were used.
    """
    return float(ds.attrs.get("likelihood_threshold", DEFAULT_LIKELIHOOD_THRESHOLD))


_CAMERA_KEYS = ("name", "model", "matrix", "distortion", "rotation", "translation", "image_size")


def rig_to_attr(rig: CameraRig) -> list[dict[str, Any]]:
    """Serialise a camera rig to JSON-compatible dicts (the ``cameras`` attribute).

    Parameters
    ----------
    rig : wildmotion.model.cameras.CameraRig
        The calibrated cameras.

    Returns
    -------
    list of dict
        One dict per camera, in rig order, with keys ``name``, ``model``, ``matrix`` (3x3),
        ``distortion``, ``rotation`` (3x3, world to camera), ``translation`` (m) and
        ``image_size`` (``[width, height]``), all plain Python lists and numbers.
    """
    return [
        {
            "name": str(cam.name),
            "model": str(cam.model),
            "matrix": np.asarray(cam.matrix, dtype=float).tolist(),
            "distortion": np.asarray(cam.distortion, dtype=float).tolist(),
            "rotation": np.asarray(cam.rotation, dtype=float).tolist(),
            "translation": np.asarray(cam.translation, dtype=float).tolist(),
            "image_size": [int(cam.image_size[0]), int(cam.image_size[1])],
        }
        for cam in rig.cameras
    ]


def rig_from_attr(obj: list[dict[str, Any]] | str) -> CameraRig:
    """Rebuild a camera rig from :func:`rig_to_attr` output (or its JSON string).

    Parameters
    ----------
    obj : list of dict or str
        The ``cameras`` attribute of an estimate.

    Returns
    -------
    wildmotion.model.cameras.CameraRig
        The cameras, in the stored order.

    Raises
    ------
    ValueError
        If it is not a list of camera dicts with every key of :func:`rig_to_attr`.
    """
    if isinstance(obj, str):
        obj = json.loads(obj)
    if not isinstance(obj, list):
        raise ValueError(f"cameras attribute must be a list of dicts, got {type(obj).__name__}")
    cameras = []
    for i, entry in enumerate(obj):
        missing = [k for k in _CAMERA_KEYS if k not in entry]
        if missing:
            raise ValueError(f"camera {i} in the cameras attribute lacks {missing}")
        cameras.append(
            Camera(
                name=entry["name"],
                model=entry["model"],
                matrix=np.asarray(entry["matrix"], dtype=float),
                distortion=np.asarray(entry["distortion"], dtype=float),
                rotation=np.asarray(entry["rotation"], dtype=float),
                translation=np.asarray(entry["translation"], dtype=float),
                image_size=tuple(entry["image_size"]),
            )
        )
    return CameraRig(cameras)


def rig_from_estimate(ds: xr.Dataset) -> CameraRig:
    """The cameras the estimate was fitted with (attr ``cameras``).

    Parameters
    ----------
    ds : xarray.Dataset
        The estimate.

    Returns
    -------
    wildmotion.model.cameras.CameraRig
        The cameras, in the stored order.

    Raises
    ------
    ValueError
        If the estimate has no ``cameras`` attribute, or it is malformed.
    """
    if "cameras" not in ds.attrs:
        raise ValueError("the estimate has no 'cameras' attribute: cannot reproject")
    return rig_from_attr(ds.attrs["cameras"])


class KeypointReprojection(NamedTuple):
    """Per frame and keypoint of an estimate (see :func:`reprojection_per_keypoint`)."""

    error: np.ndarray
    n_views: np.ndarray
    score: np.ndarray


def reprojection_per_keypoint(ds: xr.Dataset) -> KeypointReprojection:
    """Mean reprojection error (px), cameras counted and mean likelihood per frame and keypoint.

    :func:`wildmotion.model.detections.keypoint_reprojection` of the estimate's
    ``reprojection_residual`` and ``likelihood`` at its :func:`likelihood_threshold`.

    Parameters
    ----------
    ds : xarray.Dataset
        The estimate.

    Returns
    -------
    KeypointReprojection
        ``(frame, keypoint)`` arrays in the estimate's keypoint order.
    """
    require_variables(
        ds, "reprojection_residual", "likelihood", purpose="cannot summarise reprojection"
    )
    residual = ds["reprojection_residual"].transpose("frame", "view", "keypoint", "uv")
    likelihood = ds["likelihood"].transpose("frame", "view", "keypoint")
    return KeypointReprojection(
        *keypoint_reprojection(residual.to_numpy(), likelihood.to_numpy(), likelihood_threshold(ds))
    )


def skeleton_attrs(skeleton: Skeleton) -> dict[str, Any]:
    """The estimate attributes that carry what consumers need to know of the body model.

    Parameters
    ----------
    skeleton : wildmotion.model.skeleton.Skeleton
        The model the estimate was fitted with.

    Returns
    -------
    dict
        ``segments`` (stick-figure marker pairs), ``foot_titles`` (display title per foot),
        ``joint_panels`` (columns of the joint kinetics figure: ``title``, ``joints``, ``feet``),
        ``pck_head_markers`` (PCK's head-size markers, nose first), ``gravity_m_s2``,
        ``joint_limits`` (``{joint angle: [lower, upper]}``, rad) and ``joint_positive``
        (``{joint angle: direction}``, see :func:`positive_directions`); plain lists, dicts
        and numbers.
    """
    angles = skeleton.joint_angle_names
    first = len(skeleton.dof_names) - len(angles)
    lower, upper = skeleton.lower[first:], skeleton.upper[first:]
    return {
        "segments": [[a, b] for a, b in skeleton.segments],
        "foot_titles": dict(skeleton.foot_titles),
        "joint_panels": [
            {"title": p.title, "joints": list(p.joints), "feet": list(p.feet)}
            for p in skeleton.joint_panels
        ],
        "pck_head_markers": list(skeleton.pck_head_markers),
        "gravity_m_s2": float(skeleton.gravity),
        "joint_limits": {
            name: [float(lo), float(hi)] for name, lo, hi in zip(angles, lower, upper, strict=True)
        },
        "joint_positive": positive_directions(skeleton),
    }


def positive_directions(skeleton: Skeleton) -> dict[str, str]:
    """Where a positive joint angle moves the far end of the link below the joint.

    In the model's zero pose every link frame is the world frame, so a small positive rotation
    about the joint axis ``e`` moves the far end of the link (direction ``a``, its
    ``alignment``) along ``e x a``. That direction is named relative to the body: ``forward``
    is the root link's alignment (the cheetah's trunk points to its head), ``up`` is world z
    and ``right`` is forward x up; the largest component names it (``forward``, ``backward``,
    ``up``, ``down``, ``right`` or ``left``). Rotations about the link's own long axis (roll
    of a link along x, yaw of a link along z) move no end and are left out.

    Parameters
    ----------
    skeleton : wildmotion.model.skeleton.Skeleton
        The body model.

    Returns
    -------
    dict of str to str
        Joint angle name to direction, e.g. ``{"l_front_knee_pitch": "forward"}`` for the
        cheetah's legs (hanging along -z, rotating about y).
    """
    forward = np.asarray(skeleton.links[0].alignment, dtype=float)
    up = np.array([0.0, 0.0, 1.0])
    basis = {"forward": forward, "up": up, "right": np.cross(forward, up)}
    opposite = {"forward": "backward", "up": "down", "right": "left"}
    out: dict[str, str] = {}
    for link in skeleton.links[1:]:
        along = np.asarray(link.alignment, dtype=float)
        for axis, name in zip(link.joint.axes, link.joint.dof_names, strict=True):
            moves = np.cross(np.eye(3)[AXES[axis]], along)
            if np.linalg.norm(moves) < 1e-9:
                continue
            scores = {word: float(moves @ b) for word, b in basis.items()}
            word = max(scores, key=lambda w: abs(scores[w]))
            out[name] = word if scores[word] > 0 else opposite[word]
    return out


def segments(ds: xr.Dataset) -> list[tuple[str, str]]:
    """Stick-figure segments (marker pairs) of the estimate's model; none if it records none.

    Parameters
    ----------
    ds : xarray.Dataset
        The estimate.

    Returns
    -------
    list of tuple of str
        Marker-name pairs (an estimate without ``segments`` is drawn as markers only).
    """
    return [(str(a), str(b)) for a, b in ds.attrs.get("segments") or []]


def foot_title(ds: xr.Dataset, foot: str) -> str:
    """Display title of a foot (attr ``foot_titles``), else the foot's name.

    Parameters
    ----------
    ds : xarray.Dataset
        The estimate.
    foot : str
        Foot name.

    Returns
    -------
    str
        The title.
    """
    return str((ds.attrs.get("foot_titles") or {}).get(foot, foot))


def joint_panels(ds: xr.Dataset) -> list[JointPanel]:
    """Columns of the joint kinetics figure (attr ``joint_panels``); none if it records none.

    Parameters
    ----------
    ds : xarray.Dataset
        The estimate.

    Returns
    -------
    list of wildmotion.model.skeleton.JointPanel
        The panels, in order.
    """
    return [
        JointPanel(str(p["title"]), tuple(map(str, p["joints"])), tuple(map(str, p["feet"])))
        for p in ds.attrs.get("joint_panels") or []
    ]


def pck_head_markers(ds: xr.Dataset) -> tuple[str, ...]:
    """PCK's head-size markers (attr ``pck_head_markers``: nose, then eyes); () if none.

    Parameters
    ----------
    ds : xarray.Dataset
        The estimate.

    Returns
    -------
    tuple of str
        The marker names.
    """
    return tuple(str(m) for m in ds.attrs.get("pck_head_markers") or ())


def joint_limits(ds: xr.Dataset) -> dict[str, tuple[float, float]]:
    """Limits of each joint angle (attr ``joint_limits``, rad); empty if it records none.

    Parameters
    ----------
    ds : xarray.Dataset
        The estimate.

    Returns
    -------
    dict of str to tuple of float
        Joint angle name to ``(lower, upper)`` in rad (estimates written before the attribute
        existed have none).
    """
    limits = ds.attrs.get("joint_limits") or {}
    return {str(k): (float(v[0]), float(v[1])) for k, v in limits.items()}


def joint_positive(ds: xr.Dataset) -> dict[str, str]:
    """Where a positive angle moves each joint's distal link (attr ``joint_positive``).

    Parameters
    ----------
    ds : xarray.Dataset
        The estimate.

    Returns
    -------
    dict of str to str
        Joint angle name to ``forward``, ``backward``, ``up``, ``down``, ``right`` or ``left``
        (:func:`positive_directions`); empty if the estimate records none.
    """
    return {str(k): str(v) for k, v in (ds.attrs.get("joint_positive") or {}).items()}
