"""Contact windows found from the motion, then refined by the K-FTE itself.

:func:`~wildmotion.estimation.contact.detect_contacts` finds each foot's contacts on the
kinematic FTE (foot height and speed against the trial's own scales). Kinematics alone place a
touchdown or lift-off to within about a frame: the paw marker is not the contact point, and
at lift-off the paw rolls over its toes while still loaded. :func:`refine_contacts` lets the
dynamics decide: one K-FTE with the freeform GRF in which every detected window is widened by
a few frames on each side. In the detected (core) frames the foot is constrained as in any
stance (on the ground, not slipping); in the added (edge) frames it is only kept above the
ground, and its force is free but costs ``edge_weight (score / enter)^2`` per squared body
weight, ``score`` being the kinematic contact score of the frame: cheap where the foot is low
and slow, dear where it is swinging. The force the solver puts there is the force the
equations of motion need and the motion allows; a window is then the frames whose vertical
force reaches ``onset_fraction`` of its stance's peak. This is a smooth, convex relaxation of
the complementarity ``Fz * height = 0`` (force only on the ground): IPOPT handles it like the
rest of the NLP (no degenerate complementarity constraints, same Hessian pattern), and the
kinematic evidence enters as a weight, not as a hard switch.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, ClassVar

import numpy as np

from wildmotion.estimation.contact import (
    DETECTED_SOURCE,
    ContactDetection,
    ContactSchedule,
    Stance,
    contact_mask,
    contact_scores,
    kinematic_foot_heights,
    schedule_stances,
)
from wildmotion.estimation.priors import FreeformPrior, GrfBounds, GrfPrior, GrfQuadratic
from wildmotion.model.trial import Trial
from wildmotion.model.validation import FRACTION, NON_NEGATIVE, check_fields
from wildmotion.skeleton.kinematics import foot_positions

if TYPE_CHECKING:
    from wildmotion.estimation.kfte import KfteOptions
    from wildmotion.model.cameras import CameraRig
    from wildmotion.model.skeleton import SegmentParameters, Skeleton

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class ContactRefinement:
    """Settings of :func:`refine_contacts` (relative to each window and stance).

    Attributes
    ----------
    widen_fraction : float
        Each window is widened on both sides by this fraction of its length (at least one
        frame), without reaching the foot's neighbouring windows.
    edge_weight : float
        Cost per squared body weight of the force in an added frame whose contact score is at
        the detection's ``enter`` threshold (it grows with the score squared).
    onset_fraction : float
        Fraction of a stance's peak vertical force from which a frame counts as loaded.
    """

    widen_fraction: float = 0.3
    edge_weight: float = 10.0
    onset_fraction: float = 0.05

    def __post_init__(self) -> None:
        check_fields(
            self,
            {
                "widen_fraction": NON_NEGATIVE,
                "edge_weight": NON_NEGATIVE,
                "onset_fraction": FRACTION,
            },
        )


def widen_stances(stances: Sequence[Stance], n_frames: int, fraction: float) -> list[Stance]:
    """Each window widened by ``fraction`` of its length (>= 1 frame) on both sides.

    Kept inside the trial and off the same foot's other windows (a gap of one frame stays).
    """
    out = []
    for s in stances:
        pad = max(1, round(fraction * (s.end - s.start + 1)))
        lo, hi = max(0, s.start - pad), min(n_frames - 1, s.end + pad)
        for other in stances:
            if other.foot == s.foot and other is not s:
                if other.end < s.start:  # each side takes under half of the gap
                    lo = max(lo, s.start - (s.start - other.end - 2) // 2)
                elif other.start > s.end:
                    hi = min(hi, s.end + (other.start - s.end - 2) // 2)
        out.append(Stance(s.foot, min(lo, s.start), max(hi, s.end), s.role))
    return out


@dataclass(frozen=True)
class SoftEdgePrior(GrfPrior):
    """Freeform GRF in widened windows, with the force of the added frames paid for.

    Not registered as a method: :func:`refine_contacts` builds it per trial. The schedule it
    is given holds the detected (core) windows, whose frames the K-FTE constrains as stances;
    ``widened`` holds the windows where the feet may carry load, and ``scores`` the kinematic
    contact scores ``(n_frames, n_feet)`` that weigh the force outside the core.
    """

    name: ClassVar[str] = "freeform-soft-edges"
    widened: tuple[Stance, ...] = ()
    scores: np.ndarray | None = None
    enter: float = ContactDetection.enter
    edge_weight: float = ContactRefinement.edge_weight
    max_grf_bw: float = 5.0

    @classmethod
    def from_options(cls, options: KfteOptions) -> SoftEdgePrior:
        """Without windows (built by :func:`refine_contacts`)."""
        return cls(max_grf_bw=options.max_grf_bw)

    def profile(self, schedule: ContactSchedule) -> None:
        """None: no expected profile."""
        return None

    def bounds(self, schedule: ContactSchedule) -> GrfBounds:
        """Freeform bounds in the widened windows; the edge frames' force in the cost."""
        feet = schedule.skeleton.foot_names
        wide = contact_mask(self.widened, feet, schedule.n_frames) | schedule.mask
        base = FreeformPrior(self.max_grf_bw).bounds(
            ContactSchedule(
                schedule.skeleton,
                list(self.widened),
                schedule.n_frames,
                schedule.fps,
                schedule.speed,
            )
        )
        edge = wide & ~schedule.mask
        scores = np.zeros(edge.shape) if self.scores is None else np.nan_to_num(self.scores)
        weight = np.where(edge, self.edge_weight * (np.maximum(scores, 0.0) / self.enter) ** 2, 0.0)
        diag = np.repeat(weight[..., None], 3, axis=2)
        zero = np.zeros_like(diag)
        return GrfBounds(
            feet, wide, base.lower, base.upper, quadratic=GrfQuadratic(diag, zero, zero)
        )


def loaded_windows(
    fz: np.ndarray, stances: Sequence[Stance], feet: Sequence[str], onset_fraction: float
) -> list[Stance]:
    """The frames of each (widened) window whose vertical force reaches its share of the peak.

    Parameters
    ----------
    fz : numpy.ndarray
        ``(n_frames, n_feet)`` vertical GRF (any unit; NaN counts as unloaded).
    stances : sequence of Stance
        The windows the force could act in.
    feet : sequence of str
        Foot names, in column order.
    onset_fraction : float
        Share of the window's peak from which a frame is loaded.

    Returns
    -------
    list of Stance
        Per window, the first to the last loaded frame (the window itself where it carries no
        force at all), roles kept.
    """
    out = []
    force = np.nan_to_num(np.asarray(fz, dtype=float))
    for s in stances:
        values = force[s.start : s.end + 1, list(feet).index(s.foot)]
        peak = float(values.max(initial=0.0))
        loaded = np.flatnonzero(values >= onset_fraction * peak) if peak > 0 else np.array([])
        if loaded.size == 0:
            out.append(s)
            continue
        out.append(Stance(s.foot, s.start + int(loaded[0]), s.start + int(loaded[-1]), s.role))
    return out


def refine_contacts(
    skeleton: Skeleton,
    params: SegmentParameters,
    rig: CameraRig,
    detections: np.ndarray,
    likelihood: np.ndarray,
    fps: float,
    q_init: np.ndarray,
    stances: list[Stance],
    ground_height: float,
    options: KfteOptions,
    foot_xyz: np.ndarray,
    refinement: ContactRefinement | None = None,
    detection: ContactDetection | None = None,
    verbose: bool = False,
) -> list[Stance]:
    """Contact windows detected on the kinematics, with touchdown and lift-off from the K-FTE.

    One K-FTE (:func:`~wildmotion.estimation.kfte.fit_kfte`) with :class:`SoftEdgePrior` on
    the windows widened by :func:`widen_stances`; the refined windows are its
    :func:`loaded_windows` (see the module docstring).

    Parameters
    ----------
    skeleton, params, rig, detections, likelihood, fps, q_init, ground_height, options
        As for :func:`~wildmotion.estimation.kfte.fit_kfte`.
    stances : list of Stance
        The detected windows (:func:`~wildmotion.estimation.contact.detect_contacts`).
    foot_xyz : numpy.ndarray
        ``(n_frames, n_feet, 3)`` foot contact points of ``q_init`` (for the contact scores).
    refinement, detection : optional
        Settings of the refinement and of the detection (its ``enter`` threshold and scales).
    verbose : bool
        Print IPOPT's log.

    Returns
    -------
    list of Stance
        The refined windows, in the order of ``stances``.

    Raises
    ------
    SolverError
        If the K-FTE does not converge.
    """
    from wildmotion.estimation.kfte import fit_kfte

    refinement = refinement or ContactRefinement()
    detection = detection or ContactDetection()
    n_frames = q_init.shape[0]
    widened = widen_stances(stances, n_frames, refinement.widen_fraction)
    scores, _ = contact_scores(foot_xyz, fps, detection)
    prior = SoftEdgePrior(
        widened=tuple(widened),
        scores=scores,
        enter=detection.enter,
        edge_weight=refinement.edge_weight,
        max_grf_bw=options.max_grf_bw,
    )
    result = fit_kfte(
        skeleton,
        params,
        rig,
        detections,
        likelihood,
        fps,
        q_init,
        stances,
        ground_height,
        options,
        verbose,
        prior=prior,
    )
    refined = loaded_windows(
        result.grf[..., 2], widened, skeleton.foot_names, refinement.onset_fraction
    )
    last = n_frames - 1  # the end frames have no GRF variables: kept where detected
    refined = [
        Stance(
            a.foot,
            0 if b.start == 0 and a.start <= 1 else a.start,
            last if b.end == last and a.end >= last - 1 else a.end,
            a.role,
        )
        for b, a in zip(stances, refined, strict=True)
    ]
    for before, after in zip(stances, refined, strict=True):
        if (before.start, before.end) != (after.start, after.end):
            log.info(
                "%s contact %d-%d refined by the K-FTE to %d-%d",
                before.foot,
                before.start,
                before.end,
                after.start,
                after.end,
            )
    return refined


#: Source of windows detected on the kinematic FTE and refined by the K-FTE.
REFINED_SOURCE = "detected on the kinematic FTE, refined by the K-FTE"


def kfte_contacts(
    trial: Trial,
    params: SegmentParameters,
    q: np.ndarray,
    options: KfteOptions,
    verbose: bool = False,
) -> tuple[list[Stance], str]:
    """The contact windows a K-FTE of ``trial`` uses, and their source.

    The metadata's windows (:func:`~wildmotion.estimation.contact.schedule_stances`); without
    any, windows detected from the kinematic solution ``q`` alone
    (:func:`~wildmotion.estimation.contact.detect_contacts`) and, where
    ``options.refine_contacts``, refined by the K-FTE (:func:`refine_contacts`).

    Raises
    ------
    ValueError
        If the metadata has no windows and no foot comes down in the motion.
    SolverError
        If the refining K-FTE does not converge.
    """
    from wildmotion.estimation.kfte import running_speed

    skeleton = trial.body_model()
    heights = kinematic_foot_heights(trial, skeleton, params, q)
    xyz = foot_positions(skeleton, q, params)
    speed = running_speed(skeleton, params, q, trial.fps)[0]
    stances, source = schedule_stances(
        trial, heights, speed, options.retime_auto_contacts, foot_xyz=xyz
    )
    if source != DETECTED_SOURCE or not options.refine_contacts:
        return stances, source
    refined = refine_contacts(
        skeleton,
        params,
        trial.rig,
        trial.keypoints.to_numpy(),
        trial.likelihood.to_numpy(),
        trial.fps,
        q,
        stances,
        trial.ground_height,
        options,
        xyz,
        verbose=verbose,
    )
    return refined, REFINED_SOURCE
