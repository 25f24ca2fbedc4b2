"""wildmotion: markerless 3D kinematics and force estimation of animals from multi-camera video.

The Python API (the ``wildmotion`` command is a thin layer over it)::

    import wildmotion as wm

    trial = wm.load_trial("trials/arabia06", model="cheetah")
    estimate = wm.fit(trial, method="kfte-sinusoidal")   # an xarray.Dataset
    wm.save_estimate(estimate, "out/arabia06/estimate.nc")
    wm.evaluate(estimate, force_plates=trial.force_plate_file)
    wm.report(estimate, "out/arabia06/report")
    wm.export(estimate, "out/arabia06/export")
    wm.view(estimate, "out/arabia06/view.html")
    wm.fit_many(["trials/a", "trials/b"], out="out/batch")

Camera calibration is under :mod:`wildmotion.calibration`. Names are imported on first use, so
``import wildmotion`` is quick and loads no solver, and it changes no environment variable.
"""

from __future__ import annotations

from importlib import import_module
from typing import TYPE_CHECKING, Any

__version__ = "0.1.0"

#: Public name -> module that defines it (imported on first access, PEP 562).
_API = {
    "load_model": "wildmotion.api",
    "load_trial": "wildmotion.api",
    "fit": "wildmotion.api",
    "fit_and_save": "wildmotion.api",
    "fit_many": "wildmotion.batch",
    "compile_kernels": "wildmotion.api",
    "save_estimate": "wildmotion.api",
    "open_estimate": "wildmotion.api",
    "evaluate": "wildmotion.api",
    "report": "wildmotion.api",
    "export": "wildmotion.api",
    "overlay": "wildmotion.api",
    "init_model": "wildmotion.api",
    "write_model": "wildmotion.api",
    "measure_lengths": "wildmotion.model_init",
    "view": "wildmotion.api",
    "fitted_trial_data": "wildmotion.api",
    "source_options": "wildmotion.api",
    "with_source_defaults": "wildmotion.api",
    "pose_source_defaults": "wildmotion.api",
    "left_out_camera": "wildmotion.left_out",
    "without_cameras": "wildmotion.left_out",
    "estimate_summary": "wildmotion.batch",
    "TrialFit": "wildmotion.batch",
    "METHODS": "wildmotion.api",
    "FteOptions": "wildmotion.estimation.fte",
    "KfteOptions": "wildmotion.estimation.kfte",
    "Trial": "wildmotion.model.trial",
    "ContactWindow": "wildmotion.model.trial",
    "Skeleton": "wildmotion.model.skeleton",
    "Camera": "wildmotion.model.cameras",
    "CameraRig": "wildmotion.model.cameras",
    "WildmotionError": "wildmotion.errors",
    "TrialError": "wildmotion.errors",
    "ModelError": "wildmotion.errors",
    "SolverError": "wildmotion.errors",
    "CalibrationError": "wildmotion.errors",
}
_SUBPACKAGES = ("calibration",)

__all__ = [
    "__version__",
    "load_model",
    "load_trial",
    "fit",
    "fit_and_save",
    "fit_many",
    "compile_kernels",
    "save_estimate",
    "open_estimate",
    "evaluate",
    "report",
    "export",
    "overlay",
    "init_model",
    "write_model",
    "measure_lengths",
    "view",
    "fitted_trial_data",
    "source_options",
    "with_source_defaults",
    "pose_source_defaults",
    "left_out_camera",
    "without_cameras",
    "estimate_summary",
    "TrialFit",
    "METHODS",
    "FteOptions",
    "KfteOptions",
    "Trial",
    "ContactWindow",
    "Skeleton",
    "Camera",
    "CameraRig",
    "WildmotionError",
    "TrialError",
    "ModelError",
    "SolverError",
    "CalibrationError",
    "calibration",
]

if TYPE_CHECKING:
    from wildmotion import calibration
    from wildmotion.api import (
        METHODS,
        compile_kernels,
        evaluate,
        export,
        fit,
        fit_and_save,
        fitted_trial_data,
        init_model,
        load_model,
        load_trial,
        open_estimate,
        overlay,
        pose_source_defaults,
        report,
        save_estimate,
        source_options,
        view,
        with_source_defaults,
        write_model,
    )
    from wildmotion.batch import TrialFit, estimate_summary, fit_many
    from wildmotion.errors import (
        CalibrationError,
        ModelError,
        SolverError,
        TrialError,
        WildmotionError,
    )
    from wildmotion.estimation.fte import FteOptions
    from wildmotion.estimation.kfte import KfteOptions
    from wildmotion.left_out import left_out_camera, without_cameras
    from wildmotion.model.cameras import Camera, CameraRig
    from wildmotion.model.skeleton import Skeleton
    from wildmotion.model.trial import ContactWindow, Trial
    from wildmotion.model_init import measure_lengths


def __getattr__(name: str) -> Any:
    if name in _API:
        value = getattr(import_module(_API[name]), name)
    elif name in _SUBPACKAGES:
        value = import_module(f"wildmotion.{name}")
    else:
        raise AttributeError(f"module 'wildmotion' has no attribute {name!r}")
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(__all__)
