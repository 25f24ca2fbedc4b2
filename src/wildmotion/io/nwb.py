"""An estimate as an NWB file (Neurodata Without Borders) with the ndx-pose extension.

Needs the optional extra ``nwb`` (``pip install "wildmotion[nwb]"``: pynwb and ndx-pose 0.4).
:func:`write_nwb` writes one file holding

- the subject (``NWBFile.subject``): ``subject_id`` the estimate's subject, its species where
  the body model names one (:data:`SPECIES`), sex and age unknown (``U``, ``P0D/``: the
  age range NWB allows for "zero days or older") and its body mass as ``weight``;
- the cameras as devices (``NWBFile.devices``): one ndx-pose ``CalibratedCamera`` per camera
  with its intrinsic matrix, distortion coefficients (OpenCV's pinhole or fisheye model, as
  its description says), rotation and translation (world to camera, m), image size and sync
  offset in its description;
- processing module ``behavior``:

  - ``Skeletons`` with one ``Skeleton`` (``skeleton``): the markers as nodes, the model's
    stick-figure segments as edges, linked to the subject;
  - ``PoseEstimation``, an ndx-pose ``MultiCameraPoseEstimation``: one
    ``PoseEstimationSeries`` per marker with its 3D position (``meters``, the estimate's world
    axes, z up) and as confidence the mean likelihood of the detections it was fitted to
    (NaN where no camera saw it above the threshold); and per camera two ``PoseEstimation``
    objects linked to its ``CalibratedCamera`` and the skeleton, ``<camera>_detections``
    (the 2D detections, ``pixels``, their likelihood as confidence) and
    ``<camera>_reprojections`` (the 3D positions projected into the camera, ``pixels``, NaN
    behind it);
  - ``JointAngles`` (one ``TimeSeries`` per joint angle, ``radians``) and, for kinetic
    estimates, ``JointTorques`` (``newton meters``), ``GroundReactionForces`` (one ``(n, 3)``
    ``TimeSeries`` per foot, ``newtons``, world axes) and ``ContactPoints`` (one
    ``SpatialSeries`` per foot, ``meters``: where the force acts); torques and forces are NaN
    at the two end frames, as in the estimate.

Every series runs on the camera-1 clock: ``starting_time`` is the estimate's first ``time``
(camera-1 video frame / fps) and ``rate`` its frame rate (timestamps where the frames are not
evenly spaced); a camera's own video frame is the camera-1 frame minus its sync offset. The
file's ``identifier`` is the subject, as movement's own NWB writer names it, so that
``movement.io.load_poses.from_file(path, source_software="NWB")`` (which reads
``behavior/PoseEstimation``) loads the 3D positions as that individual.
"""

from __future__ import annotations

import datetime
from pathlib import Path
from typing import Any

import numpy as np
import xarray as xr

from wildmotion.errors import WildmotionError
from wildmotion.model.estimate import (
    frame_rate,
    reprojection_per_keypoint,
    rig_from_estimate,
    segments,
)

#: File name of the NWB export.
NWB_FILE = "estimate.nwb"

#: Latin name of the species of each preset body model (the NWB subject's ``species``).
SPECIES = {"cheetah": "Acinonyx jubatus"}

#: What the reference frames of the series are.
WORLD_FRAME = "world frame of the calibration, metres, z up (the estimate's axes); x, y, z columns"
IMAGE_FRAME = "image pixels of camera {camera}: (0, 0) the top-left corner, u right, v down"


class NwbUnavailableError(WildmotionError, ImportError):
    """pynwb or ndx-pose is not installed (the ``nwb`` extra)."""


def require_nwb() -> tuple[Any, Any]:
    """The modules pynwb and ndx_pose, or an error naming the extra that installs them.

    Returns
    -------
    tuple
        The imported ``pynwb`` and ``ndx_pose`` modules.

    Raises
    ------
    NwbUnavailableError
        If either is not installed (``pip install 'wildmotion[nwb]'``).
    """
    try:
        import ndx_pose
        import pynwb
    except ImportError as err:
        raise NwbUnavailableError(
            f"the NWB export needs pynwb and ndx-pose ({err}); install them with "
            "pip install 'wildmotion[nwb]'"
        ) from err
    return pynwb, ndx_pose


def _timing(ds: xr.Dataset, fps: float) -> dict[str, Any]:
    """``starting_time`` and ``rate`` of the estimate's frames, or ``timestamps``."""
    if "time" in ds.coords:
        time = np.asarray(ds["time"].to_numpy(), dtype=float)
    else:
        time = np.asarray(ds["frame"].to_numpy(), dtype=float) / fps
    steps = np.diff(time)
    if len(time) > 1 and np.allclose(steps, 1.0 / fps, rtol=1e-6, atol=0.0):
        return {"starting_time": float(time[0]), "rate": float(fps)}
    return {"timestamps": time}


def _session_start(ds: xr.Dataset) -> datetime.datetime:
    """When the estimate was made (attr ``created``), else now: the session start of the file."""
    created = ds.attrs.get("created")
    if isinstance(created, str):
        try:
            start = datetime.datetime.strptime(created, "%Y-%m-%dT%H:%M:%S%z")
        except ValueError:
            pass
        else:
            return start
    return datetime.datetime.now(datetime.UTC).replace(microsecond=0)


def _version(ds: xr.Dataset) -> str | None:
    """The wildmotion version that made the estimate, where recorded."""
    versions = ds.attrs.get("versions")
    if isinstance(versions, dict) and versions.get("wildmotion"):
        return str(versions["wildmotion"])
    return None


def _subject(pynwb: Any, ds: xr.Dataset) -> Any:
    """The NWB subject of the estimate."""
    model = str(ds.attrs.get("model", ""))
    kwargs: dict[str, Any] = {
        "subject_id": str(ds.attrs.get("subject") or "unknown"),
        "sex": "U",
        "age": "P0D/",
        "description": "age and sex unknown (age 'P0D/': zero days or older)"
        + (f"; fitted with the wildmotion body model {model!r}" if model else ""),
    }
    if model in SPECIES:
        kwargs["species"] = SPECIES[model]
    mass = ds.attrs.get("body_mass_kg")
    if isinstance(mass, int | float) and np.isfinite(mass) and mass > 0:
        kwargs["weight"] = f"{float(mass):g} kg"
    return pynwb.file.Subject(**kwargs)


def _skeleton(ndx_pose: Any, keypoints: list[str], ds: xr.Dataset, subject: Any) -> Any:
    """The ndx-pose skeleton: markers as nodes, the stick-figure segments as edges."""
    index = {name: i for i, name in enumerate(keypoints)}
    pairs = [[index[a], index[b]] for a, b in segments(ds) if a in index and b in index]
    dtype = np.uint8 if len(keypoints) <= 256 else np.uint16
    edges = np.asarray(pairs, dtype=dtype).reshape(-1, 2)
    return ndx_pose.Skeleton(name="skeleton", nodes=keypoints, edges=edges, subject=subject)


def _camera_devices(nwbfile: Any, ndx_pose: Any, ds: xr.Dataset) -> dict[str, Any]:
    """One ``CalibratedCamera`` per camera of the estimate, added to the file."""
    if "cameras" not in ds.attrs:
        return {}
    offsets = ds.attrs.get("frame_offsets") or {}
    devices = {}
    for camera in rig_from_estimate(ds).cameras:
        width, height = camera.image_size
        offset = int(offsets.get(camera.name, 0))
        device = ndx_pose.CalibratedCamera(
            name=camera.name,
            description=(
                f"{camera.model} camera (OpenCV {camera.model} distortion model), image "
                f"{width}x{height} px; rotation and translation (m) map world to camera "
                f"coordinates; its video frame = camera-1 frame - {offset}"
            ),
            intrinsic_matrix=np.asarray(camera.matrix, dtype=float),
            rotation_matrix=np.asarray(camera.rotation, dtype=float),
            translation_vector=np.asarray(camera.translation, dtype=float).reshape(3),
            distortion_coefficients=np.asarray(camera.distortion, dtype=float).ravel(),
        )
        nwbfile.add_device(device)
        devices[camera.name] = device
    return devices


def _series(
    ndx_pose: Any,
    keypoints: list[str],
    data: np.ndarray,
    confidence: np.ndarray | None,
    unit: str,
    reference_frame: str,
    timing: dict[str, Any],
    description: str,
    confidence_definition: str | None = None,
) -> list[Any]:
    """One ``PoseEstimationSeries`` per keypoint of ``data (frame, keypoint, dims)``."""
    out = []
    for k, name in enumerate(keypoints):
        kwargs: dict[str, Any] = {}
        if confidence is not None:
            kwargs["confidence"] = confidence[:, k]
            kwargs["confidence_definition"] = confidence_definition
        out.append(
            ndx_pose.PoseEstimationSeries(
                name=name,
                description=description.format(keypoint=name),
                data=np.ascontiguousarray(data[:, k]),
                unit=unit,
                reference_frame=reference_frame,
                **timing,
                **kwargs,
            )
        )
    return out


def _camera_views(
    ndx_pose: Any,
    ds: xr.Dataset,
    keypoints: list[str],
    devices: dict[str, Any],
    skeleton: Any,
    timing: dict[str, Any],
) -> list[Any]:
    """``<camera>_detections`` and ``<camera>_reprojections`` of every camera."""
    if not devices:
        return []
    position = ds["position"].transpose("frame", "keypoint", "space").to_numpy()
    views = [str(v) for v in ds["view"].to_numpy()] if "view" in ds.coords else []
    out = []
    for camera in rig_from_estimate(ds).cameras:
        frame = IMAGE_FRAME.format(camera=camera.name)
        if "detection" in ds and camera.name in views:
            detection = ds["detection"].sel(view=camera.name)
            uv = detection.transpose("frame", "keypoint", "uv").to_numpy()
            likelihood = None
            if "likelihood" in ds:
                likelihood = ds["likelihood"].sel(view=camera.name)
                likelihood = likelihood.transpose("frame", "keypoint").to_numpy()
            out.append(
                ndx_pose.PoseEstimation(
                    name=f"{camera.name}_detections",
                    pose_estimation_series=_series(
                        ndx_pose,
                        keypoints,
                        uv,
                        likelihood,
                        "pixels",
                        frame,
                        timing,
                        f"2D detection of {{keypoint}} in camera {camera.name}",
                        "likelihood of the detection, as read from the trial's pose file",
                    ),
                    description=(
                        f"2D keypoint detections of camera {camera.name} the estimate was "
                        "fitted to (NaN where missing)"
                    ),
                    device=devices[camera.name],
                    skeleton=skeleton,
                )
            )
        uv = camera.project_in_front(position)
        out.append(
            ndx_pose.PoseEstimation(
                name=f"{camera.name}_reprojections",
                pose_estimation_series=_series(
                    ndx_pose,
                    keypoints,
                    uv,
                    None,
                    "pixels",
                    frame,
                    timing,
                    f"estimated {{keypoint}} projected into camera {camera.name}",
                ),
                description=(
                    f"the estimated 3D markers projected into camera {camera.name} with its "
                    "calibration (NaN behind the camera)"
                ),
                device=devices[camera.name],
                skeleton=skeleton,
                source_software="wildmotion",
            )
        )
    return out


def _biomechanics(pynwb: Any, ds: xr.Dataset, timing: dict[str, Any]) -> list[Any]:
    """Joint angles and, for kinetic estimates, torques, GRF and contact points."""
    from pynwb.behavior import BehavioralTimeSeries, SpatialSeries

    def per_column(name: str, variable: str, column: str, unit: str, what: str) -> Any:
        values = ds[variable].transpose("frame", column).to_numpy()
        series = [
            pynwb.TimeSeries(
                name=str(label),
                data=values[:, j],
                unit=unit,
                description=f"{what} {label}",
                **timing,
            )
            for j, label in enumerate(ds[column].to_numpy())
        ]
        return BehavioralTimeSeries(name=name, time_series=series)

    out = [per_column("JointAngles", "joint_angle", "joint", "radians", "joint angle")]
    if "torque" not in ds:
        return out
    out.append(per_column("JointTorques", "torque", "joint", "newton meters", "joint torque"))
    grf = ds["grf"].transpose("frame", "foot", "space").to_numpy()
    feet = [str(f) for f in ds["foot"].to_numpy()]
    forces = [
        pynwb.TimeSeries(
            name=foot,
            data=grf[:, f],
            unit="newtons",
            description=f"ground reaction force on foot {foot}: x, y, z columns, world axes "
            "(z up); NaN at the end frames",
            **timing,
        )
        for f, foot in enumerate(feet)
    ]
    out.append(BehavioralTimeSeries(name="GroundReactionForces", time_series=forces))
    if "foot_position" in ds:
        point = ds["foot_position"].transpose("frame", "foot", "space").to_numpy()
        points = [
            SpatialSeries(
                name=foot,
                data=point[:, f],
                unit="meters",
                reference_frame=WORLD_FRAME,
                description=f"contact point of foot {foot}, where its ground reaction force acts",
                **timing,
            )
            for f, foot in enumerate(feet)
        ]
        out.append(BehavioralTimeSeries(name="ContactPoints", time_series=points))
    return out


def nwb_file(ds: xr.Dataset) -> Any:
    """The estimate as an in-memory ``pynwb.NWBFile`` (see the module docstring).

    Parameters
    ----------
    ds : xarray.Dataset
        An estimate (:func:`wildmotion.io.estimate.read_estimate`).

    Returns
    -------
    pynwb.NWBFile
        The file, to write with ``pynwb.NWBHDF5IO``.

    Raises
    ------
    NwbUnavailableError
        If pynwb or ndx-pose is not installed.
    ValueError
        If the estimate has no frame rate.
    """
    pynwb, ndx_pose = require_nwb()
    fps = frame_rate(ds)
    if fps is None:
        raise ValueError("the estimate has no frame rate (attribute 'fps' or a 'time' coordinate)")
    timing = _timing(ds, fps)
    trial = str(ds.attrs.get("trial", "unnamed trial"))
    method = str(ds.attrs.get("method", "unknown method"))
    version = _version(ds)
    model = str(ds.attrs.get("model") or "animal")
    kinetic = ", joint torques and ground reaction forces" if "torque" in ds else ""
    subject = _subject(pynwb, ds)
    nwbfile = pynwb.NWBFile(
        session_description=f"wildmotion {method} estimate of trial {trial}: 3D markers and "
        f"joint angles{kinetic}",
        identifier=subject.subject_id,
        session_start_time=_session_start(ds),
        session_id=trial,
        experiment_description=f"markerless 3D motion{kinetic} of a {model} from multi-camera "
        "2D keypoints, estimated with wildmotion",
        keywords=["pose estimation", "3D kinematics", "biomechanics", model],
        subject=subject,
        source_script=f"wildmotion {version or ''}".strip(),
        source_script_file_name="wildmotion",
    )
    keypoints = [str(k) for k in ds["keypoint"].to_numpy()]
    skeleton = _skeleton(ndx_pose, keypoints, ds, subject)
    devices = _camera_devices(nwbfile, ndx_pose, ds)
    behavior = nwbfile.create_processing_module(
        name="behavior",
        description="3D pose of the animal, its 2D views per camera, joint angles and, for "
        "kinetic estimates, joint torques and ground reaction forces",
    )
    behavior.add(ndx_pose.Skeletons(skeletons=[skeleton]))
    position = ds["position"].transpose("frame", "keypoint", "space").to_numpy()
    confidence = None
    if "reprojection_residual" in ds and "likelihood" in ds:
        _, n_views, score = reprojection_per_keypoint(ds)
        confidence = np.where(n_views > 0, score, np.nan)
    behavior.add(
        ndx_pose.MultiCameraPoseEstimation(
            name="PoseEstimation",
            pose_estimation_series=_series(
                ndx_pose,
                keypoints,
                position,
                confidence,
                "meters",
                WORLD_FRAME,
                timing,
                "estimated 3D position of {keypoint}",
                "mean likelihood of the detections the marker was fitted to",
            ),
            pose_estimations=_camera_views(ndx_pose, ds, keypoints, devices, skeleton, timing),
            description=f"3D marker positions estimated by wildmotion ({method}) from "
            f"{len(devices) or 'several'} synchronised cameras, with each camera's 2D "
            "detections and reprojections",
            scorer=method,
            source_software="wildmotion",
            source_software_version=version,
            skeleton=skeleton,
        )
    )
    for container in _biomechanics(pynwb, ds, timing):
        behavior.add(container)
    return nwbfile


def write_nwb(ds: xr.Dataset, path: Path) -> None:
    """Write the estimate as an NWB file (:func:`nwb_file`).

    Parameters
    ----------
    ds : xarray.Dataset
        An estimate.
    path : pathlib.Path
        Destination ``.nwb`` file (written as it is;
        :func:`wildmotion.io.export.export_estimate` writes it into a staging folder first).

    Raises
    ------
    NwbUnavailableError
        If pynwb or ndx-pose is not installed.
    """
    pynwb, _ = require_nwb()
    nwbfile = nwb_file(ds)
    with pynwb.NWBHDF5IO(str(path), mode="w") as io:
        io.write(nwbfile)
