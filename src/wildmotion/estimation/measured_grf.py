"""Measured GRF as the K-FTE's input: torques from force plates (method ``kfte-measured``).

:class:`MeasuredPrior` (``"measured"``) fixes each plate-measured force component at its
measured value, so the K-FTE returns the motion and the joint torques consistent with the
plates and the video (the classic inverse-dynamics result, with the kinematics and forces
reconciled in one optimisation instead of differentiating a marker trajectory):

- on a frame where a foot of the plate table is loaded (``Fz > 0``) its vertical force is
  fixed, and so is each horizontal component that was measured;
- a horizontal component that was not recorded (NaN; the shared plates keep only the dominant
  one, whose magnitude bounds the other) is free within ``+-`` that of the recorded one and
  the friction pyramid;
- a measured horizontal force outside the friction pyramid (``|F_h| > mu Fz``, a few frames
  at touchdown and lift-off, where ``Fz`` is small) is scaled onto the pyramid, which the
  K-FTE enforces as a constraint, and the frames so changed are counted
  (:attr:`MeasuredPrior.clipped_frames`);
- feet the plate table does not name, and frames whose vertical force is unknown (NaN), are
  free inside their contact windows, as with the freeform prior.

The forces are in world axes (the plates'), so the prior sets ``world_axes`` and the K-FTE's
track frame is then the world frame. The contact windows of the plate feet are the plates'
loaded frames (:func:`plate_stances`).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, ClassVar

import numpy as np
import xarray as xr

from wildmotion.estimation.contact import ContactSchedule, Stance, stances_from_mask
from wildmotion.estimation.priors import FreeformPrior, GrfBounds, GrfPrior, register_prior

if TYPE_CHECKING:
    from wildmotion.estimation.kfte import KfteOptions
    from wildmotion.model.skeleton import Skeleton

log = logging.getLogger(__name__)


@register_prior
@dataclass(frozen=True, eq=False)
class MeasuredPrior(GrfPrior):
    """Plate-measured GRF fixed, the rest freeform (see the module docstring).

    Attributes
    ----------
    feet : tuple of str
        The plate table's feet (model foot names), in the order of ``grf_bw``'s axis 1.
    grf_bw : numpy.ndarray
        ``(n_frames, n_plate_feet, 3)`` measured GRF at the trial's frames, world axes, body
        weights, NaN where unknown; a foot's frames with ``Fz > 0`` are its stance frames.
    friction : float
        Friction coefficient of the K-FTE's pyramid (a measured horizontal force is scaled
        onto it).
    max_grf_bw : float
        Bound on every component of a force that is not measured (body weights).
    """

    name: ClassVar[str] = "measured"
    world_axes: ClassVar[bool] = True
    feet: tuple[str, ...] = ()
    grf_bw: np.ndarray = field(default_factory=lambda: np.zeros((0, 0, 3)))
    friction: float = 1.3
    max_grf_bw: float = 5.0

    @classmethod
    def from_options(cls, options: KfteOptions) -> MeasuredPrior:
        """Refused: the measured prior needs the trial's plates, not only options."""
        raise ValueError(
            "the 'measured' GRF prior needs force-plate forces: fit(trial, 'kfte-measured') "
            "reads them from KfteOptions.force_plates or the trial's force_plates/grf.csv; "
            "fit_kfte takes MeasuredPrior.from_plates(...)"
        )

    @classmethod
    def from_plates(
        cls,
        plates: xr.DataArray,
        frames: np.ndarray,
        body_weight: float,
        options: KfteOptions,
    ) -> MeasuredPrior:
        """The prior of a plate table (:func:`~wildmotion.io.forceplates.load_force_plates`).

        Parameters
        ----------
        plates : xarray.DataArray
            GRF ``(frame, foot, space)`` in N, camera-1 frames.
        frames : numpy.ndarray
            The trial's camera-1 frame numbers; plate frames outside them are dropped, trial
            frames the table lacks are unknown.
        body_weight : float
            The subject's weight (N).
        options : KfteOptions
            For the friction coefficient and the bound of unmeasured forces.
        """
        table = plates.transpose("frame", "foot", "space").sel(space=["x", "y", "z"])
        aligned = table.reindex(frame=np.asarray(frames)).to_numpy() / body_weight
        feet = tuple(str(f) for f in table["foot"].values)
        return cls(feet, aligned, options.friction, options.max_grf_bw)

    @property
    def measured(self) -> np.ndarray:
        """``(n_frames, n_plate_feet)`` bool: the plate foot is loaded at the frame."""
        return np.nan_to_num(self.grf_bw[..., 2], nan=0.0) > 0

    @property
    def clipped_frames(self) -> int:
        """Loaded frames whose measured horizontal force lies outside the friction pyramid."""
        horizontal = np.max(np.abs(np.nan_to_num(self.grf_bw[..., :2])), axis=-1)
        return int(np.sum(self.measured & (horizontal > self.friction * self.grf_bw[..., 2])))

    def check(self, skeleton: Skeleton) -> None:
        """Refuse plate feet the model lacks, and a table with no loaded frame."""
        unknown = sorted(set(self.feet) - set(skeleton.foot_names))
        if unknown:
            raise ValueError(
                f"the force plates name feet {unknown} that model {skeleton.name!r} does not "
                f"have ({skeleton.foot_names})"
            )
        if not self.measured.any():
            raise ValueError("the force plates carry no load (Fz > 0) in the trial's frames")

    def profile(self, schedule: ContactSchedule) -> np.ndarray:
        """The forces the K-FTE is given (clipped to the pyramid); NaN where it is free."""
        return self.bounds(schedule).profile

    def bounds(self, schedule: ContactSchedule) -> GrfBounds:
        """Measured components fixed, the unrecorded horizontal one bounded by the recorded."""
        base = FreeformPrior(self.max_grf_bw).bounds(schedule)
        value, fixed, bounded, bound = self._fixed(schedule)
        lower = np.where(fixed, value, np.where(bounded, -bound, base.lower))
        upper = np.where(fixed, value, np.where(bounded, bound, base.upper))
        profile = np.where(fixed | ~schedule.mask[..., None], value, np.nan)
        return GrfBounds(base.feet, base.contact, lower, upper, profile=profile)

    def _fixed(
        self, schedule: ContactSchedule
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Model-order ``(n, n_feet, 3)``: values, fixed, bounded-by-the-recorded, that bound."""
        foot_names = schedule.skeleton.foot_names
        n = schedule.n_frames
        if self.grf_bw.shape[0] != n:
            raise ValueError(f"the measured GRF has {self.grf_bw.shape[0]} frames, the trial {n}")
        value = np.zeros((n, len(foot_names), 3))
        fixed = np.zeros(value.shape, dtype=bool)
        bounded = np.zeros(value.shape, dtype=bool)
        bound = np.zeros(value.shape)
        mask = schedule.mask
        for i, foot in enumerate(self.feet):
            j = foot_names.index(foot)
            on = self.measured[:, i] & mask[:, j]
            outside = int(np.sum(self.measured[:, i] & ~mask[:, j]))
            if outside:
                log.warning(
                    "%s: %d loaded plate frames lie outside its contact windows; their force "
                    "is not used",
                    foot,
                    outside,
                )
            measured = self.grf_bw[on, i]
            fz = measured[:, 2]
            horizontal = np.nan_to_num(measured[:, :2])
            peak = np.max(np.abs(horizontal), axis=1)
            scale = np.minimum(1.0, self.friction * fz / np.maximum(peak, 1e-12))
            horizontal *= scale[:, None]
            recorded = np.isfinite(measured[:, :2])
            value[on, j, :2] = horizontal
            value[on, j, 2] = fz
            fixed[on, j, 2] = True
            fixed[on, j, :2] = recorded
            bounded[on, j, :2] = ~recorded
            bound[on, j, :2] = np.max(np.abs(horizontal), axis=1)[:, None]
        return value, fixed, bounded, bound


def plate_stances(prior: MeasuredPrior) -> list[Stance]:
    """Each plate foot's runs of loaded frames as contact windows (trial frame indices)."""
    return stances_from_mask(prior.measured, prior.feet)
