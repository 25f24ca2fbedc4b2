"""Ground reaction force (GRF) priors of the K-FTE behind one interface, and their registry.

A prior turns a trial's contact schedule (:class:`ContactSchedule`) into what the K-FTE's NLP
knows of the GRF before it sees the motion (:class:`GrfBounds`): where each foot may carry load,
the bounds of its force there and, for a prior that has one, the expected force profile. All
forces are in body weights in the track frame of
:func:`~wildmotion.estimation.kfte.track_rotation` (fore-aft along the run, left, up). After
the solve a prior diagnoses the solution against its bounds (:meth:`GrfPrior.diagnose`).

- :class:`SinusoidalPrior` (``"sinusoidal"``), after the reference implementation of da Silva
  et al. (``kfte-reference.md`` section 3.7): per stance a half-sine vertical profile whose peak
  comes from the body model's speed regression by limb role (``[kinetics]`` of the model file)
  or is given per foot, a 5-knot quadratic spline for the fore-aft force, and a band around
  both.
- :class:`FreeformPrior` (``"freeform"``): any force inside the contact windows (the friction
  pyramid is a constraint of the NLP).

A new prior is one more subclass of :class:`GrfPrior` with a ``name``, registered with
:func:`register_prior`; ``fit_kfte(prior=name)`` then finds it, and a prior object may also be
passed directly. A prior acts through bounds and, optionally, a quadratic cost on the GRF
(:class:`GrfQuadratic` in its :class:`GrfBounds`: a Mahalanobis term, e.g. the learned prior of
:mod:`wildmotion.estimation.learned_prior`), which the K-FTE adds to its objective.
"""

from __future__ import annotations

import logging
from abc import ABC, abstractmethod
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, ClassVar, TypeVar

import numpy as np
from scipy.interpolate import InterpolatedUnivariateSpline

from wildmotion.estimation.contact import ContactSchedule, Stance, stance_frames
from wildmotion.model.skeleton import ROLES, KineticsRegressions, Skeleton

if TYPE_CHECKING:
    from wildmotion.estimation.kfte import KfteOptions

log = logging.getLogger(__name__)

#: Fraction of a foot's stance frames with its vertical GRF on an edge of the sinusoidal band
#: from which :meth:`SinusoidalPrior.diagnose` warns that the prior, not the motion, set that
#: foot's force.
PRIOR_BOUND_WARNING = 0.5


@dataclass(frozen=True)
class GrfQuadratic:
    """A quadratic cost on the GRF, ``sum f^T Q f - 2 b^T f`` (body weights, track frame).

    ``Q`` is, for every foot and component, tridiagonal in time: a Gaussian prior whose
    precision couples each frame with the next (a Gauss-Markov chain), so the K-FTE's Hessian
    keeps its pattern. A Gaussian prior of mean ``m`` and precision ``Q`` is ``b = Q m``; its
    cost is the squared Mahalanobis distance ``(f - m)^T Q (f - m)`` less a constant. Costs add
    by adding their arrays.

    Attributes
    ----------
    diag : numpy.ndarray
        ``(n_frames, n_feet, 3)`` diagonal of ``Q``.
    off : numpy.ndarray
        ``(n_frames, n_feet, 3)``: ``off[k]`` couples frame ``k`` with ``k + 1`` (the last
        frame's is unused).
    linear : numpy.ndarray
        ``(n_frames, n_feet, 3)`` the vector ``b``.
    """

    diag: np.ndarray
    off: np.ndarray
    linear: np.ndarray

    def frames(self, index: slice) -> GrfQuadratic:
        """The cost restricted to the frames ``index``."""
        return GrfQuadratic(self.diag[index], self.off[index], self.linear[index])

    def __add__(self, other: GrfQuadratic) -> GrfQuadratic:
        return GrfQuadratic(
            self.diag + other.diag, self.off + other.off, self.linear + other.linear
        )

    def value(self, f: np.ndarray) -> float:
        """The cost of GRF ``f`` ``(n_frames, n_feet, 3)``."""
        cost = np.sum(self.diag * f**2) + 2 * np.sum(self.off[:-1] * f[:-1] * f[1:])
        return float(cost - 2 * np.sum(self.linear * f))


@dataclass(frozen=True)
class GrfBounds:
    """What a GRF prior makes of one trial's contact schedule (body weights, track frame).

    Attributes
    ----------
    feet : list of str
        Foot names, in column order.
    contact : numpy.ndarray
        ``(n_frames, n_feet)`` bool: where a foot may carry load (the schedule's windows, or
        fewer frames).
    lower, upper : numpy.ndarray
        ``(n_frames, n_feet, 3)`` bounds of the GRF, zero outside contact.
    profile : numpy.ndarray or None
        ``(n_frames, n_feet, 3)`` expected GRF, for a prior that has one.
    quadratic : GrfQuadratic or None
        A cost on the GRF that the K-FTE adds to its objective (a learned prior's Mahalanobis
        term), for a prior that has one.
    profile_sd : numpy.ndarray or None
        ``(n_frames, n_feet, 3)`` standard deviation of ``profile`` (same units and frame),
        for a prior that has one; NaN where the prior gives none (a component or frame it
        does not model).
    """

    feet: list[str]
    contact: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    profile: np.ndarray | None = None
    quadratic: GrfQuadratic | None = None
    profile_sd: np.ndarray | None = None

    def frames(self, index: slice) -> GrfBounds:
        """The same bounds at the frames ``index`` only."""
        return replace(
            self,
            contact=self.contact[index],
            lower=self.lower[index],
            upper=self.upper[index],
            profile=None if self.profile is None else self.profile[index],
            quadratic=None if self.quadratic is None else self.quadratic.frames(index),
            profile_sd=None if self.profile_sd is None else self.profile_sd[index],
        )


class GrfPrior(ABC):
    """A prior on the GRF of the K-FTE (see the module docstring)."""

    #: Name in the registry (:data:`GRF_PRIORS`), in ``fit_kfte(prior=...)`` and in the method
    #: ``kfte-<name>``.
    name: ClassVar[str] = ""
    #: Whether the prior's forces are in world axes (measured ones) rather than the track
    #: frame of the running direction; the K-FTE's track frame is then the world's.
    world_axes: ClassVar[bool] = False

    @classmethod
    @abstractmethod
    def from_options(cls, options: KfteOptions) -> GrfPrior:
        """The prior with the settings of the K-FTE's ``options``."""

    def check(self, skeleton: Skeleton) -> None:
        """Refuse, before any solve, settings that cannot work with ``skeleton``.

        Raises
        ------
        ValueError
            Naming the setting at fault (none for a prior without settings to check).
        """
        return None

    @abstractmethod
    def profile(self, schedule: ContactSchedule) -> np.ndarray | None:
        """Expected GRF ``(n_frames, n_feet, 3)`` (body weights, track frame), or None."""

    @abstractmethod
    def bounds(self, schedule: ContactSchedule) -> GrfBounds:
        """Where the feet may carry load, and the bounds of their GRF there."""

    def diagnose(self, fz: np.ndarray, bounds: GrfBounds) -> dict[str, dict[str, int]] | None:
        """Diagnostics of a solution's vertical GRF against the prior's bounds.

        Parameters
        ----------
        fz : numpy.ndarray
            ``(n, n_feet)`` vertical GRF of the solution (body weights).
        bounds : GrfBounds
            The prior's bounds at the same ``n`` frames.

        Returns
        -------
        dict or None
            Per foot, its stance frames on the floor and the ceiling of the prior's band
            (:func:`prior_bound_frames`); None for a prior without a band.
        """
        return None


#: The known GRF priors by name, in registration order (:func:`register_prior`).
GRF_PRIORS: dict[str, type[GrfPrior]] = {}

P = TypeVar("P", bound=type[GrfPrior])


def register_prior(cls: P) -> P:
    """Class decorator: make a :class:`GrfPrior` subclass known by its ``name``.

    Raises
    ------
    ValueError
        If the class has no name or its name is taken.
    """
    if not cls.name or cls.name in GRF_PRIORS:
        raise ValueError(f"a GRF prior needs a new name, got {cls.name!r} ({list(GRF_PRIORS)})")
    GRF_PRIORS[cls.name] = cls
    return cls


def grf_prior(prior: str | GrfPrior, options: KfteOptions) -> GrfPrior:
    """The prior named ``prior`` with the settings of ``options`` (a prior object is kept).

    Raises
    ------
    ValueError
        If no prior has that name (the message lists the known ones).
    """
    if isinstance(prior, GrfPrior):
        return prior
    if prior not in GRF_PRIORS:
        raise ValueError(f"unknown GRF prior {prior!r}; known priors: {', '.join(GRF_PRIORS)}")
    return GRF_PRIORS[prior].from_options(options)


@register_prior
@dataclass(frozen=True)
class SinusoidalPrior(GrfPrior):
    """The reference's sinusoidal GRF profile per stance, with a band around it.

    Attributes
    ----------
    band : float
        Relative band around the profile (0.2 = +-20 %).
    zero_band_bw : float
        Half-width (body weights) of the band of a friction-polygon component whose profile is
        zero: in stance ``Fx`` lies within ``+-(band |Fx| + zero_band_bw)`` of the profile and
        ``Fy`` within ``+-2 zero_band_bw`` of 0 (see ``KfteOptions.sinusoidal_zero_band_bw``).
    peaks_bw : dict of str to float, optional
        Peak vertical GRF (body weights) per foot, in place of the body model's speed
        regression (``KfteOptions.peak_grf_bw``).
    """

    name: ClassVar[str] = "sinusoidal"
    band: float = 0.2
    zero_band_bw: float = 0.2
    peaks_bw: dict[str, float] | None = None

    @classmethod
    def from_options(cls, options: KfteOptions) -> SinusoidalPrior:
        """The band, zero band and given peaks of ``options``."""
        return cls(options.sinusoidal_band, options.sinusoidal_zero_band_bw, options.peak_grf_bw)

    def check(self, skeleton: Skeleton) -> None:
        """Refuse given peaks of unknown feet or that are not positive (:func:`check_peak_grf`)."""
        check_peak_grf(skeleton, self.peaks_bw)

    def profile(self, schedule: ContactSchedule) -> np.ndarray:
        """Half-sine profile ``(n_frames, n_feet, 3)`` in body weights, one per stance.

        The peak vertical force of a stance is ``peaks_bw[foot]`` where given, else the body
        model's speed regression for its limb and role
        (:meth:`~wildmotion.model.skeleton.KineticsRegressions.peak_vertical_grf`). In the track
        frame, so braking is along -x.

        The reference implementation profiles only the first stance of each foot; on a single
        stride that is the same, but over several strides it would leave the later stances
        without force, which no motion can satisfy. A window cut by the start or the end of the
        trial and shorter than the model's stance duration (:func:`stance_frames`) is taken to
        continue outside the trial to that duration, so the frames inside get their part of the
        half-sine rather than a whole one (a model without a stance-time regression profiles it
        as a whole stance, with a warning).

        Raises
        ------
        ValueError
            If a stance's foot has no given peak and no limb, limb role or regression line.
        """
        skeleton, speed = schedule.skeleton, schedule.speed
        peaks = self.peaks_bw or {}
        self._check_stances(schedule, peaks)
        regression = skeleton.kinetics or KineticsRegressions()
        stance_time = regression.stance_time_s
        expected = None if stance_time is None else stance_frames(stance_time, speed, schedule.fps)
        limbs = {f.name: f.limb for f in skeleton.feet}
        out = np.zeros((schedule.n_frames, len(skeleton.feet), 3))
        for s in schedule.stances:
            start, end = self._whole_stance(s, schedule, expected)
            if s.foot in peaks:
                peak = peaks[s.foot]
            else:
                peak = regression.peak_vertical_grf(speed, str(s.role), str(limbs[s.foot]))
            fz, fx = sinusoidal_profile(start, end, schedule.n_frames, peak, braking_sign=-1.0)
            j = skeleton.foot_names.index(s.foot)
            out[:, j, 2] += fz
            out[:, j, 0] += fx
        return out

    def bounds(self, schedule: ContactSchedule) -> GrfBounds:
        """The band around :meth:`profile`, where its vertical force is positive.

        With the reference's semantics: ``Fz`` within ``+-band Fz`` of the profile, ``Fx``
        within ``+-(band |Fx| + zero_band_bw)``, ``Fy`` within ``+-2 zero_band_bw`` of 0.
        """
        profile = self.profile(schedule)
        contact = schedule.mask & (profile[..., 2] > 0)
        half = self.band * np.abs(profile)
        half[..., :2] += [self.zero_band_bw, 2.0 * self.zero_band_bw]
        lower = np.where(contact[..., None], profile - half, 0.0)
        upper = np.where(contact[..., None], profile + half, 0.0)
        return GrfBounds(schedule.skeleton.foot_names, contact, lower, upper, profile)

    def diagnose(self, fz: np.ndarray, bounds: GrfBounds) -> dict[str, dict[str, int]]:
        """:func:`prior_bound_frames` of the solution; warns of feet whose force the band set.

        A foot warns where at least :data:`PRIOR_BOUND_WARNING` of its stance frames lie on one
        edge of the band.
        """
        counts = prior_bound_frames(
            fz, bounds.lower[..., 2], bounds.upper[..., 2], bounds.contact, bounds.feet
        )
        held = []
        for foot, n in counts.items():
            edge = max(("floor", "ceiling"), key=lambda e: n[e])
            if n[edge] >= PRIOR_BOUND_WARNING * n["stance"]:
                held.append(f"{foot} ({edge}, {n[edge]}/{n['stance']} stance frames)")
        if held:
            log.warning(
                "the sinusoidal prior's band sets the vertical GRF of %s: the motion asks for "
                "less (floor) or more (ceiling) force than the prior allows, so these forces "
                "come from the prior; compare with --method kfte-freeform",
                ", ".join(held),
            )
        return counts

    @staticmethod
    def _check_stances(schedule: ContactSchedule, peaks: dict[str, float]) -> None:
        """Every stance needs a given peak, or a regression line for its limb and role."""
        skeleton = schedule.skeleton
        check_peak_grf(skeleton, peaks)
        regressed = sorted({s.foot for s in schedule.stances} - set(peaks))
        kinetics = skeleton.kinetics
        if regressed and (kinetics is None or not kinetics.peak_vertical_grf_bw):
            raise ValueError(
                f"the model {skeleton.name!r} has no peak-force regressions ([kinetics] "
                "peak_vertical_grf_bw in its model file); the sinusoidal prior needs the peak "
                f"force of feet {regressed} (peak_grf_bw, fit --peak-grf FOOT=BW), or use the "
                "freeform GRF"
            )
        limbs = {f.name: f.limb for f in skeleton.feet}
        unpaired = [foot for foot in regressed if limbs[foot] is None]
        if unpaired:
            raise ValueError(
                f"feet {unpaired} of the model {skeleton.name!r} have no limb (fore or hind); "
                "the sinusoidal prior needs one for every foot in contact (set 'limb' in the "
                "model's [[feet]]) or its peak force (peak_grf_bw), or use the freeform GRF"
            )
        for s in schedule.stances:
            if s.foot not in peaks and s.role not in ROLES:
                raise ValueError(
                    f"contact of {s.foot} (frames {s.start}-{s.end}) has no limb role "
                    "(leading/trailing) and none could be inferred from the contact order; the "
                    "sinusoidal prior needs one: set its 'role' in the metadata's contacts, give "
                    "its peak force (peak_grf_bw), or use the freeform GRF"
                )

    @staticmethod
    def _whole_stance(
        stance: Stance, schedule: ContactSchedule, expected: int | None
    ) -> tuple[int, int]:
        """A window cut by the trial's start or end, continued to ``expected`` frames."""
        start, end, n_frames = stance.start, stance.end, schedule.n_frames
        if (start <= 0) == (end >= n_frames - 1):  # inside the trial, or longer than it
            return start, end
        if expected is None:
            log.warning(
                "contact of %s (frames %d-%d) is cut by the trial, and the model %r has no "
                "stance-time model ([kinetics] stance_time_s) to continue it: its half-sine is "
                "fitted into the frames inside the trial",
                stance.foot,
                start,
                end,
                schedule.skeleton.name,
            )
        elif end - start + 1 < expected:
            if start <= 0:
                start = end - expected + 1
            else:
                end = start + expected - 1
        return start, end


@register_prior
@dataclass(frozen=True)
class FreeformPrior(GrfPrior):
    """Free GRF inside the contact windows: each component within ``+-max_grf_bw``, ``Fz >= 0``.

    Attributes
    ----------
    max_grf_bw : float
        Bound on every GRF component (body weights).
    """

    name: ClassVar[str] = "freeform"
    max_grf_bw: float = 5.0

    @classmethod
    def from_options(cls, options: KfteOptions) -> FreeformPrior:
        """The force bound of ``options`` (``max_grf_bw``)."""
        return cls(options.max_grf_bw)

    def profile(self, schedule: ContactSchedule) -> None:
        """None: the freeform prior expects no profile."""
        return None

    def bounds(self, schedule: ContactSchedule) -> GrfBounds:
        """``+-max_grf_bw`` horizontally, ``0 .. max_grf_bw`` vertically, in the windows."""
        big, contact = self.max_grf_bw, schedule.mask
        lower = np.where(contact[..., None], [-big, -big, 0.0], 0.0)
        upper = np.where(contact[..., None], [big, big, big], 0.0)
        return GrfBounds(schedule.skeleton.foot_names, contact, lower, upper)


def check_peak_grf(skeleton: Skeleton, peaks: dict[str, float] | None) -> None:
    """Check given peak forces (``KfteOptions.peak_grf_bw``): feet of the model, positive.

    Raises
    ------
    ValueError
        Naming the unknown feet or the bad values.
    """
    peaks = peaks or {}
    unknown = sorted(set(peaks) - set(skeleton.foot_names))
    if unknown:
        raise ValueError(
            f"peak GRF given for unknown feet {unknown}; the model {skeleton.name!r} has "
            f"{skeleton.foot_names}"
        )
    bad = {foot: v for foot, v in peaks.items() if not (np.isfinite(v) and v > 0)}
    if bad:
        raise ValueError(f"peak GRF must be positive body weights, got {bad}")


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


def prior_bound_frames(
    fz: np.ndarray,
    lo: np.ndarray,
    hi: np.ndarray,
    mask: np.ndarray,
    foot_names: list[str],
    tol: float = 1e-3,
) -> dict[str, dict[str, int]]:
    """Per foot, its stance frames whose vertical GRF lies on the floor or ceiling of its band.

    Where most of a stance is on an edge, the band of the GRF prior set that foot's force
    rather than the motion: the motion asks for less (floor) or more (ceiling) than the prior.

    Parameters
    ----------
    fz, lo, hi : numpy.ndarray
        ``(n, n_feet)`` vertical GRF and its bounds (body weights).
    mask : numpy.ndarray
        ``(n, n_feet)`` frames where the foot may carry load.
    foot_names : list of str
        Names of the feet.
    tol : float
        Distance (body weights) from a bound that counts as on it.

    Returns
    -------
    dict
        ``{foot: {"floor": n, "ceiling": n, "stance": n}}`` for every foot with stance frames.
    """
    out = {}
    for j, foot in enumerate(foot_names):
        on = mask[:, j]
        if on.any():
            out[foot] = {
                "floor": int(np.sum(fz[on, j] <= lo[on, j] + tol)),
                "ceiling": int(np.sum(fz[on, j] >= hi[on, j] - tol)),
                "stance": int(on.sum()),
            }
    return out


# the learned and measured priors register themselves (after the classes they build on)
from wildmotion.estimation import learned_prior as _learned_prior  # noqa: E402, F401
from wildmotion.estimation import measured_grf as _measured_grf  # noqa: E402, F401
