"""Contact schedule and ground reaction force (GRF) priors.

The sinusoidal prior follows the reference implementation of da Silva et al. (``kfte-reference.md``
section 3.7): peak vertical force from running speed by limb role (after Hudson et al. 2012), a
half-sine vertical profile and a 5-knot quadratic spline for the fore-aft force.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from scipy.interpolate import InterpolatedUnivariateSpline

from wildmotion.model.skeleton import SegmentParameters, Skeleton
from wildmotion.model.trial import Trial
from wildmotion.skeleton.kinematics import foot_positions

log = logging.getLogger(__name__)

#: Peak vertical GRF (body weights): a line through two (speed m/s, peak BW) points per limb role.
PEAK_FZ_MODELS: dict[str, tuple[tuple[float, float], tuple[float, float]]] = {
    "leading_fore": ((9.0, 2.0), (15.0, 1.8)),
    "trailing_fore": ((9.5, 2.1), (15.0, 2.0)),
    "leading_hind": ((9.0, 2.1), (15.0, 2.6)),
    "trailing_hind": ((9.0, 1.7), (15.0, 2.5)),
}


#: Height (m) above the ground under which a foot of a kinematic solution may be down, for
#: :func:`detect_stances` (the reference's 5 cm).
DETECTION_HEIGHT_M = 0.05

#: Stance duration (s) against running speed (m/s): a line through two points (reference §3.7).
STANCE_TIME_MODEL: tuple[tuple[float, float], tuple[float, float]] = ((9.0, 0.09), (14.0, 0.06))


@dataclass(frozen=True)
class Stance:
    """One contact window of one foot, in trial frame indices (0-based, inclusive)."""

    foot: str
    start: int
    end: int
    role: str | None = None


def contact_mask(stances: Sequence[Stance], feet: Sequence[str], n_frames: int) -> np.ndarray:
    """Boolean ``(n_frames, n_feet)``: foot in contact at frame."""
    mask = np.zeros((n_frames, len(feet)), dtype=bool)
    for s in stances:
        mask[max(s.start, 0) : min(s.end, n_frames - 1) + 1, feet.index(s.foot)] = True
    return mask


def stances_from_mask(mask: np.ndarray, feet: Sequence[str]) -> list[Stance]:
    """Contact windows of a ``(n_frames, n_feet)`` contact mask: each run of True, per foot.

    The inverse of :func:`contact_mask`; windows are in foot order, then time order.
    """
    out = []
    for j, foot in enumerate(feet):
        edges = np.flatnonzero(
            np.diff(np.concatenate([[0], np.asarray(mask)[:, j].astype(int), [0]]))
        )
        out += [
            Stance(foot, int(a), int(b) - 1) for a, b in zip(edges[::2], edges[1::2], strict=True)
        ]
    return out


def retime_stance(stance: Stance, foot_height: np.ndarray, max_shift: int) -> Stance:
    """Shift a contact window, keeping its length, to where a kinematic solution has the foot down.

    For windows detected automatically on another solution (e.g. AcinoSet's, found on a
    monocular reconstruction), which can be a few frames off the multi-view kinematics.

    Parameters
    ----------
    stance : Stance
        The window (frame indices).
    foot_height : numpy.ndarray
        ``(n_frames,)`` height of this foot above the ground (m) in the kinematic solution.
    max_shift : int
        Largest shift (frames) either way.

    Returns
    -------
    Stance
        The window shifted by the ``|shift| <= max_shift`` (kept inside the trial) that
        minimises the summed height of the foot above the ground over the window; the
        smallest such shift on ties, so a window that fits is left where it is.
    """
    n = foot_height.size
    above = np.maximum(np.nan_to_num(foot_height, nan=0.0), 0.0)
    best, best_cost = 0, np.inf
    for shift in sorted(range(-max_shift, max_shift + 1), key=abs):
        lo, hi = stance.start + shift, stance.end + shift
        if lo < 0 or hi > n - 1:
            continue
        cost = float(above[lo : hi + 1].sum())
        if cost < best_cost - 1e-9:
            best, best_cost = shift, cost
    return Stance(stance.foot, stance.start + best, stance.end + best, stance.role)


def stance_frames(speed: float, fps: float) -> int:
    """Expected number of stance frames at a running speed (:data:`STANCE_TIME_MODEL`).

    The duration is clipped to 0.04-0.3 s, so speeds far outside the model's range still give
    a plausible stance; at least 2 frames.
    """
    (v0, t0), (v1, t1) = STANCE_TIME_MODEL
    duration = float(np.clip(t0 + (t1 - t0) * (speed - v0) / (v1 - v0), 0.04, 0.3))
    return max(2, round(duration * fps))


def detect_stances(
    foot_heights: np.ndarray,
    feet: Sequence[str],
    speed: float,
    fps: float,
    threshold: float = DETECTION_HEIGHT_M,
) -> list[Stance]:
    """Contact windows found on a kinematic solution, for trials whose metadata has none.

    As the reference implementation: each run of frames with the foot below ``threshold`` is a
    candidate; the stance is the window of :func:`stance_frames` frames centred on the lowest
    frame of the run, cut to the trial. Of two overlapping windows of a foot the one with the
    lower foot is kept. Limb roles are left to :func:`infer_limb_roles`.

    Parameters
    ----------
    foot_heights : numpy.ndarray
        ``(n_frames, n_feet)`` height of each foot above the ground (m).
    feet : sequence of str
        Foot names, in column order.
    speed : float
        Running speed (m/s), for the stance duration.
    fps : float
        Frame rate (Hz).
    threshold : float
        Height (m) under which a foot may be down.

    Returns
    -------
    list of Stance
        Windows in foot order, then time order.
    """
    heights = np.nan_to_num(np.asarray(foot_heights, dtype=float), nan=np.inf)
    n_frames = heights.shape[0]
    length = stance_frames(speed, fps)
    out: list[tuple[Stance, float]] = []  # each window with the height of its lowest frame
    for run in stances_from_mask(heights < threshold, feet):
        j = list(feet).index(run.foot)
        lowest = run.start + int(np.argmin(heights[run.start : run.end + 1, j]))
        start = lowest - (length - 1) // 2
        window = Stance(run.foot, max(start, 0), min(start + length - 1, n_frames - 1))
        if out and out[-1][0].foot == run.foot and out[-1][0].end >= window.start:
            if heights[lowest, j] >= out[-1][1]:
                continue
            out.pop()
        out.append((window, float(heights[lowest, j])))
    return [window for window, _ in out]


def infer_limb_roles(
    stances: Sequence[Stance],
    pairs: Mapping[str, tuple[str, ...]],
    n_frames: int | None = None,
) -> list[Stance]:
    """Fill in missing limb roles: of a fore or hind pair, the foot that lands first trails.

    Two first contacts that begin at the same frame (both already under way at the trial's
    start) are ordered by their ends. A foot whose partner has no contact in the trial (a short
    trial, or one cut just after or before the partner's stance) is given the role its position
    implies, when ``n_frames`` is given: the two feet of a pair land within about one stance of
    each other, so a contact that begins within its own length of the trial's start is taken as
    the leading one (the partner landed before the trial), and one that ends within its own
    length of the trial's end as the trailing one (the partner lands after it); the nearer edge
    decides when both hold. Otherwise the role stays unknown.

    Parameters
    ----------
    stances : sequence of Stance
        Contact windows; those with a role keep it.
    pairs : mapping of str to tuple of str
        Feet by limb (:meth:`~wildmotion.model.skeleton.Skeleton.limb_pairs`), e.g.
        ``{"fore": ("HFL", "HFR"), "hind": ("HBL", "HBR")}``; roles are inferred within limbs
        of exactly two feet.
    n_frames : int, optional
        Number of frames of the trial, for feet whose partner has no contact.

    Returns
    -------
    list of Stance
        The same windows with ``role`` set to ``"leading"`` or ``"trailing"`` where possible.
    """

    def span(s: Stance) -> tuple[int, int]:
        return s.start, s.end

    # each foot's first contact by start, then end (of two contacts already under way at the
    # trial's start, the one that lifts off first landed first) and its last contact
    first: dict[str, Stance] = {}
    last: dict[str, Stance] = {}
    for s in stances:
        if s.foot not in first or span(s) < span(first[s.foot]):
            first[s.foot] = s
        if s.foot not in last or s.end > last[s.foot].end:
            last[s.foot] = s
    out = []
    for s in stances:
        role = s.role
        pair = next((p for p in pairs.values() if s.foot in p and len(p) == 2), None)
        if role is None and pair is not None:
            other = pair[1] if s.foot == pair[0] else pair[0]
            mine = first[s.foot]
            if other in first and span(first[other]) != span(mine):
                role = "trailing" if span(mine) < span(first[other]) else "leading"
            elif other not in first and n_frames is not None:
                head = mine.start
                tail = n_frames - 1 - last[s.foot].end
                near_start = head <= mine.end - mine.start + 1
                near_end = tail <= last[s.foot].end - last[s.foot].start + 1
                if near_start and (not near_end or head <= tail):
                    role = "leading"
                elif near_end:
                    role = "trailing"
        out.append(Stance(s.foot, s.start, s.end, role))
    return out


def peak_vertical_force(speed: float, role: str, limb: str) -> float:
    """Peak vertical GRF in body weights for a limb role at a running speed (m/s).

    Linear in speed through the two points of :data:`PEAK_FZ_MODELS` for ``role_limb``
    (``limb`` is ``"fore"`` or ``"hind"``, ``role`` ``"leading"`` or ``"trailing"``).
    """
    key = f"{role}_{limb}"
    if key not in PEAK_FZ_MODELS:
        raise ValueError(f"unknown limb role {role!r} for a {limb} limb (leading or trailing)")
    (v0, f0), (v1, f1) = PEAK_FZ_MODELS[key]
    return f0 + (f1 - f0) * (speed - v0) / (v1 - v0)


def sinusoidal_profile(
    start: int, end: int, n_frames: int, peak: float, braking_sign: float
) -> tuple[np.ndarray, np.ndarray]:
    """Half-sine vertical and spline fore-aft GRF of one stance (body weights).

    The window is ``start - 1 .. end + 1``; with ``S`` its number of samples and
    ``t = linspace(0, S, S)``: ``Fz = peak sin(pi t / S)``, and ``Fx`` a quadratic spline
    through ``(0, 0), (p//2, d), (p, 0), (p + (S-p)//2, -d/2), (S, 0)`` with ``p = S // 2`` and
    ``d = braking_sign * peak / 2`` (braking first, then propulsion). A window reaching past the
    trial is profiled whole and then cut to the trial (the reference clipped the window first,
    squeezing a whole half-sine into the frames inside).

    Parameters
    ----------
    start, end : int
        First and last contact frame index (inclusive; may lie outside ``0 .. n_frames - 1``).
    n_frames : int
        Number of frames of the trial.
    peak : float
        Peak vertical force (BW).
    braking_sign : float
        +1 if braking is along +x (animal running along -x), else -1.

    Returns
    -------
    fz, fx : numpy.ndarray
        ``(n_frames,)`` profiles, zero outside the window.
    """
    lo = start - 1
    samples = end + 1 - lo
    t = np.linspace(0.0, samples, samples)
    fz_w = np.maximum(peak * np.sin(np.pi * t / samples), 0.0)
    p = samples // 2
    dec = braking_sign * 0.5 * peak
    knots_t = [0, p // 2, p, p + (samples - p) // 2, samples]
    knots_f = [0.0, dec, 0.0, -0.5 * dec, 0.0]
    fx_w = InterpolatedUnivariateSpline(knots_t, knots_f, k=2)(t)
    fz, fx = np.zeros(n_frames), np.zeros(n_frames)
    frames = np.arange(lo, lo + samples)
    inside = (frames >= 0) & (frames < n_frames)
    fz[frames[inside]] = fz_w[inside]
    fx[frames[inside]] = fx_w[inside]
    tiny = 1e-12 * max(abs(peak), 1.0)
    fz[np.abs(fz) < tiny] = 0.0  # sin(pi) round-off
    fx[np.abs(fx) < tiny] = 0.0
    return fz, fx


def kinematic_foot_heights(
    trial: Trial, skeleton: Skeleton, params: SegmentParameters, q: np.ndarray
) -> dict[str, np.ndarray]:
    """Height above the trial's ground of every foot, ``(n_frames,)`` per foot name (m)."""
    heights = foot_positions(skeleton, q, params)[..., 2] - trial.ground_height
    return {foot: heights[:, j] for j, foot in enumerate(skeleton.foot_names)}


def trial_stances(
    trial: Trial, foot_heights: Mapping[str, np.ndarray] | None = None
) -> list[Stance]:
    """Contact windows of a trial's metadata as frame indices (roles kept where given).

    With ``foot_heights`` (foot name to ``(n_frames,)`` height above the ground in a
    kinematic solution, m), windows whose source is ``auto_detected`` are shifted by up to
    half their length to where that solution has the foot down (:func:`retime_stance`).
    """
    out = []
    for windows in trial.contacts.values():
        for w in windows:
            stance = Stance(w.foot, w.start - trial.start_frame, w.end - trial.start_frame, w.role)
            if foot_heights is not None and w.source == "auto_detected" and w.foot in foot_heights:
                moved = retime_stance(stance, foot_heights[w.foot], max(1, w.n_frames // 2))
                if moved != stance:
                    log.info(
                        "%s contact %d-%d re-timed by %+d frames to the kinematic solution",
                        w.foot,
                        w.start,
                        w.end,
                        moved.start - stance.start,
                    )
                stance = moved
            out.append(stance)
    return out


#: :func:`schedule_stances`' ``source`` of windows found on the kinematic solution.
DETECTED_SOURCE = "detected on the kinematic FTE"


def schedule_stances(
    trial: Trial,
    foot_heights: Mapping[str, np.ndarray],
    speed: float,
    retime_auto_contacts: bool = True,
) -> tuple[list[Stance], str]:
    """The contact windows a K-FTE of ``trial`` uses, and where they come from.

    The metadata's windows (``auto_detected`` ones re-timed to ``foot_heights`` where
    ``retime_auto_contacts``); without any, windows detected on the kinematic solution
    (:func:`detect_stances` at running ``speed``, m/s).

    Returns
    -------
    stances : list of Stance
        Contact windows (trial frame indices).
    source : str
        ``"metadata"`` or :data:`DETECTED_SOURCE`.

    Raises
    ------
    ValueError
        If the metadata has no windows and no foot comes near the ground.
    """
    stances = trial_stances(trial, foot_heights if retime_auto_contacts else None)
    if stances:
        return stances, "metadata"
    feet = list(foot_heights)
    stances = detect_stances(
        np.stack([foot_heights[foot] for foot in feet], axis=1), feet, speed, trial.fps
    )
    log.warning(
        "%s: no contact windows in the metadata; %d detected on the kinematic FTE "
        "(foot within %g cm of the ground, speed-based stance duration)",
        trial.path / "metadata.json",
        len(stances),
        100 * DETECTION_HEIGHT_M,
    )
    if not stances:
        raise ValueError(
            f"{trial.path / 'metadata.json'}: field 'contacts' has no contact windows and "
            f"the kinematic FTE has no foot within {100 * DETECTION_HEIGHT_M:g} cm of the "
            f"ground (ground_plane_height_m {trial.ground_height} m); the K-FTE needs the "
            "stance frames of each foot"
        )
    return stances, DETECTED_SOURCE
