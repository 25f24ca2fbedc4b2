"""The gait a model file gives the synthetic gallop (its optional ``[synthetic.gallop]``).

:func:`wildmotion.synthetic.gallop.gallop_trajectory` builds a steady gallop of a body model
from these: when each foot lands and for how long (:class:`Footfall`), how each limb's distal
segment turns and how high its paw swings (:class:`GallopLimb`), how a swinging paw speeds up,
rises and lands (:class:`GallopSwing`), and the periodic profiles of the trunk, neck and tail
coordinates (:class:`CoordinateProfile`), with random amplitude factors
(:class:`ProfileVariation`). A model without the section has no synthetic gallop. See the
cheetah preset (``presets/cheetah.toml``) for the format; :mod:`wildmotion.io.gait` parses it.
"""

from __future__ import annotations

from dataclasses import dataclass

#: Phase keys ``(fraction, value)`` of a spline.
Keys = tuple[tuple[float, float], ...]


@dataclass(frozen=True)
class Footfall:
    """When a foot lands in the stride and for how long it stays down.

    Attributes
    ----------
    touchdown : float
        Stride phase of the touchdown, in ``[0, 1)`` (0: the stride's first touchdown).
    duty : float
        Duty factor: the fraction of the stride spent in stance, in ``(0, 1)``.
    """

    touchdown: float
    duty: float


@dataclass(frozen=True)
class GallopLimb:
    """Leg geometry of the synthetic gallop for the feet of one limb (fore or hind).

    Attributes
    ----------
    swing_height : float
        Peak paw clearance during the swing (m).
    foothold_offset : float
        Along-path distance (m, positive ahead) from the leg root at mid-stance to the foothold.
    distal_stance, distal_swing : tuple of (float, float)
        Angle (rad) of the distal segment (metacarpus / metatarsus) from the line joining the
        leg root to the paw, in the leg plane (positive: paw end turned forward), keyed as
        ``(fraction of the stance, value)`` (fractions in ``[0, 1]``, the last value held at
        lift-off) and ``(fraction of the swing, value)`` (fractions in ``(0, 1)``); a periodic
        spline over the foot's cycle joins them.
    """

    swing_height: float
    foothold_offset: float
    distal_stance: Keys
    distal_swing: Keys


@dataclass(frozen=True)
class GallopSwing:
    """How a swinging paw travels between its footholds (shared by all feet).

    Attributes
    ----------
    retraction : float
        Fraction of the running speed that the paw has lost relative to the ground at
        touchdown (1: it meets the ground at rest; it always leaves it at rest).
    ramp : tuple of float
        Fractions of the swing over which the paw speeds up after lift-off and slows down
        before touchdown.
    lift : tuple of float
        Fractions of the swing over which the paw rises to its clearance and descends to the
        ground.
    touchdown_descent : float
        Descent speed of the paw at touchdown, in units of clearance per descent time.
    """

    retraction: float
    ramp: tuple[float, float]
    lift: tuple[float, float]
    touchdown_descent: float


@dataclass(frozen=True)
class ProfileVariation:
    """A random amplitude factor of the profiles, drawn once per trajectory from its seed.

    Attributes
    ----------
    name : str
        The name profiles refer to (:attr:`CoordinateProfile.scale`).
    low, high : float
        The factor is uniform on ``[low, high)``.
    """

    name: str
    low: float
    high: float


@dataclass(frozen=True)
class CoordinateProfile:
    """A periodic profile of one trunk, neck or tail coordinate over the stride phase ``p``.

    The value is the sum of the terms given, in this order: ``offset``;
    ``follow_gain * (sum of the values of the coordinates in follow)`` (profiles listed before
    this one); ``s * spline(p mod 1)``, the periodic cubic spline through ``keys``; and
    ``s * amplitude * cos(2 pi cycles (p - peak))`` for each ``(amplitude, cycles, peak)`` of
    ``cosines``, where ``s`` is the variation factor named by ``scale`` (1 without one).

    Attributes
    ----------
    coordinate : str
        The generalised coordinate (e.g. ``"spine_pitch"``).
    offset : float or None
        A constant (rad, or m for a translation).
    follow : tuple of str
        Coordinates of earlier profiles whose summed value the profile follows.
    follow_gain : float
        Gain on that sum.
    keys : tuple of (float, float)
        ``(stride phase in [0, 1), value)`` keys of the periodic spline (none, or at least 2).
    cosines : tuple of (float, float, float)
        ``(amplitude, cycles per stride, phase of the peak)`` of each cosine.
    scale : str or None
        The :class:`ProfileVariation` scaling the spline and the cosines.
    """

    coordinate: str
    offset: float | None = None
    follow: tuple[str, ...] = ()
    follow_gain: float = 1.0
    keys: Keys = ()
    cosines: tuple[tuple[float, float, float], ...] = ()
    scale: str | None = None


@dataclass(frozen=True)
class SyntheticGallop:
    """The model file's ``[synthetic.gallop]``: what the synthetic gallop needs of a model.

    Attributes
    ----------
    subject : str
        Subject whose dimensions the synthetic trials use unless told otherwise.
    speed : float
        Default running speed (m/s).
    stride_frequency : float
        Default strides per second (Hz).
    start_phase : float
        Stride phase of a trajectory's first frame (a fraction of the stride, may be negative).
    contact_height : float
        Paw height (m) below which a paw of the true trajectory counts as in contact.
    footfalls : dict of str to Footfall
        Touchdown phase and duty factor of every foot of the model.
    limbs : dict of str to GallopLimb
        Leg geometry of each limb (:attr:`wildmotion.model.skeleton.Foot.limb`) with feet.
    swing : GallopSwing
        How the swinging paws travel.
    variation : tuple of ProfileVariation
        Random amplitude factors, drawn in this order.
    profiles : tuple of CoordinateProfile
        Trunk, neck and tail profiles, evaluated in this order (the base's along-path
        position and yaw follow the path; the legs follow from inverse kinematics; other
        coordinates stay at zero).
    """

    subject: str
    speed: float
    stride_frequency: float
    start_phase: float
    contact_height: float
    footfalls: dict[str, Footfall]
    limbs: dict[str, GallopLimb]
    swing: GallopSwing
    variation: tuple[ProfileVariation, ...]
    profiles: tuple[CoordinateProfile, ...]
