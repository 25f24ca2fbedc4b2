"""A GRF prior learned from force plates: a Gaussian model of stance forces, used as a cost.

:func:`learn_grf_prior` turns force-plate stances into a statistical model of the GRF: each
complete stance (touchdown and lift-off inside the record) is resampled at
:data:`N_PHASES` points of normalised stance time and expressed in body weights; per limb class
(the body model's ``fore`` / ``hind``, or ``all`` for feet without one) and component
(vertical ``z``, fore-aft ``x`` in the track frame) it keeps the mean profile, a
low-dimensional basis (the principal components that explain :data:`EXPLAINED` of the
variance) with the variances of their coefficients, and the residual variance of the rest
(probabilistic PCA), i.e. the covariance ``B diag(var) B^T + sigma^2 I``.

:class:`LearnedPrior` (``"learned"``, method ``kfte-learned``) uses it as a cost, not as
bounds: the GRF are free inside the contact windows (friction pyramid, ``Fz >= 0``), and each
stance adds ``weight (f - m)^T Q (f - m)`` for its vertical and fore-aft force, ``m`` the
mean profile at the stance's frames and ``Q`` the precision of the Gauss-Markov chain with the
model's variances and frame-to-frame covariances at those frames (the maximum-entropy
completion of the covariance's tridiagonal band: the K-FTE's Hessian keeps its pattern). A
motion the prior never saw still fits, at a cost. Stances cut by the trial's start or end
(their normalised time is unknown) and the lateral force are left free.

File format (netCDF, :mod:`wildmotion.io.grf_prior`): dims ``limb``,
``component`` (``z``, ``x``), ``phase`` (:data:`N_PHASES` midpoints of normalised stance time,
0-1), ``phase2`` (the same) and ``mode``; variables ``mean (limb, component, phase)`` and
``covariance (limb, component, phase, phase2)`` in body weights (squared), ``basis (limb,
component, mode, phase)``, ``mode_variance (limb, component, mode)``, ``residual_variance
(limb, component)``, ``n_stances (limb, component)``; attrs ``format`` (``"wildmotion grf
prior 1"``), ``units`` (``"body weights"``), ``fore_aft`` (the sign convention: track frame,
braking negative) and ``sources`` (the trials it was learned from). A lab can write one with
its own tools in this layout, or learn one with ``wildmotion prior learn``.
"""

from __future__ import annotations

import json
import logging
from collections.abc import Sequence
from dataclasses import dataclass
from functools import cached_property
from typing import TYPE_CHECKING, ClassVar

import numpy as np
import xarray as xr

from wildmotion.estimation.contact import ContactSchedule
from wildmotion.estimation.priors import (
    FreeformPrior,
    GrfBounds,
    GrfPrior,
    GrfQuadratic,
    register_prior,
)

if TYPE_CHECKING:
    from wildmotion.estimation.kfte import KfteOptions
    from wildmotion.model.skeleton import Skeleton

log = logging.getLogger(__name__)

#: Points of normalised stance time of a learned profile.
N_PHASES = 20
#: Share of a profile's variance its basis explains.
EXPLAINED = 0.95
#: Format tag of a prior file.
FORMAT = "wildmotion grf prior 1"
#: Components a learned prior models (track axes: vertical, fore-aft).
COMPONENTS = ("z", "x")
#: Package data file of the default prior (learned from the shared cheetah force plates).
DEFAULT_PRIOR = "grf_prior_cheetah.nc"
#: Smallest residual standard deviation (body weights) of a profile point.
MIN_SD_BW = 0.02


def phases(n: int) -> np.ndarray:
    """Midpoints of ``n`` equal parts of normalised stance time (0-1)."""
    return (np.arange(n) + 0.5) / n


def _resample(values: np.ndarray, n_out: int) -> np.ndarray | None:
    """A stance's samples (NaN gaps filled linearly) at ``n_out`` phases; None if too few."""
    values = np.asarray(values, dtype=float)
    ok = np.isfinite(values)
    if ok.sum() < max(3, values.size // 2):
        return None
    t = phases(values.size)
    return np.interp(phases(n_out), t[ok], values[ok])


@dataclass(frozen=True)
class StanceSample:
    """One complete force-plate stance in body weights: its limb class and profiles."""

    source: str
    foot: str
    limb: str
    z: np.ndarray
    x: np.ndarray


def plate_stance_samples(
    plates: xr.DataArray, weight: float, skeleton: Skeleton, source: str
) -> list[StanceSample]:
    """The complete stances of force plates ``(frame, foot, space)`` (N), in body weights.

    ``weight`` is the subject's body weight (N), ``source`` names the trial. The fore-aft sign
    is the track frame's (braking negative): the plates' world ``x`` is flipped where the
    trial's stances, summed, push along ``+x`` in their first half (running stances brake
    first).
    """
    from wildmotion.io.forceplates import plate_contacts

    plates = plates.transpose("frame", "foot", "space")
    limbs = {f.name: f.limb or "all" for f in skeleton.feet}
    raw = []
    for pc in plate_contacts(plates):
        if pc.open_start or pc.open_end or pc.foot not in limbs:
            continue
        window = plates.sel(frame=slice(pc.start, pc.end), foot=pc.foot)
        raw.append((pc.foot, window.sel(space="z").to_numpy(), window.sel(space="x").to_numpy()))
    first_half = sum(float(np.nansum(x[: x.size // 2])) for _, _, x in raw)
    sign = -1.0 if first_half > 0 else 1.0
    out = []
    for foot, z, x in raw:
        z_r, x_r = _resample(z / weight, N_PHASES), _resample(sign * x / weight, N_PHASES)
        if z_r is None:
            continue
        nan = np.full(N_PHASES, np.nan)
        out.append(StanceSample(source, foot, limbs[foot], z_r, nan if x_r is None else x_r))
    return out


def learn_grf_prior(samples: Sequence[StanceSample]) -> xr.Dataset:
    """The statistical model of stance forces (module docstring) of some stances.

    Raises
    ------
    ValueError
        If no limb class has at least 2 stances.
    """
    limbs = sorted({s.limb for s in samples})
    n_modes = max(1, max((sum(s.limb == lb for s in samples) for lb in limbs), default=1) - 1)
    shape = (len(limbs), len(COMPONENTS))
    mean = np.full((*shape, N_PHASES), np.nan)
    cov = np.full((*shape, N_PHASES, N_PHASES), np.nan)
    basis = np.zeros((*shape, n_modes, N_PHASES))
    mode_var = np.zeros((*shape, n_modes))
    residual = np.full(shape, np.nan)
    count = np.zeros(shape, dtype=int)
    for i, limb in enumerate(limbs):
        for c, comp in enumerate(COMPONENTS):
            rows = [getattr(s, comp) for s in samples if s.limb == limb]
            data = np.array([r for r in rows if np.all(np.isfinite(r))])
            count[i, c] = len(data)
            if len(data) < 2:
                continue
            mu = data.mean(axis=0)
            sample_cov = np.cov(data, rowvar=False)
            eig, vec = np.linalg.eigh(sample_cov)
            eig, vec = np.maximum(eig[::-1], 0.0), vec[:, ::-1]
            total = eig.sum()
            keep = int(np.searchsorted(np.cumsum(eig) / max(total, 1e-12), EXPLAINED) + 1)
            keep = min(keep, len(data) - 1, n_modes)
            rest = eig[keep:]
            sigma2 = max(float(rest.mean()) if rest.size else 0.0, MIN_SD_BW**2)
            b = vec[:, :keep].T
            mean[i, c] = mu
            basis[i, c, :keep] = b
            mode_var[i, c, :keep] = eig[:keep]
            residual[i, c] = sigma2
            cov[i, c] = b.T @ np.diag(eig[:keep]) @ b + sigma2 * np.eye(N_PHASES)
    if not np.isfinite(mean[:, 0]).any():
        raise ValueError(
            "a GRF prior needs at least 2 complete force-plate stances of one limb class; got "
            + ", ".join(f"{lb}: {sum(s.limb == lb for s in samples)}" for lb in limbs)
        )
    t = phases(N_PHASES)
    return xr.Dataset(
        {
            "mean": (("limb", "component", "phase"), mean),
            "covariance": (("limb", "component", "phase", "phase2"), cov),
            "basis": (("limb", "component", "mode", "phase"), basis),
            "mode_variance": (("limb", "component", "mode"), mode_var),
            "residual_variance": (("limb", "component"), residual),
            "n_stances": (("limb", "component"), count),
        },
        coords={"limb": limbs, "component": list(COMPONENTS), "phase": t, "phase2": t},
        attrs={
            "format": FORMAT,
            "units": "body weights",
            "fore_aft": "track frame: along the running direction, braking negative",
            "sources": json.dumps(sorted({s.source for s in samples})),
            "speed_dependence": "none fitted",
        },
    )


def markov_precision(cov: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Tridiagonal precision of the Gauss-Markov chain with ``cov``'s diagonal and first band.

    Returns the diagonal ``(n,)`` and the first off-diagonal ``(n - 1,)`` of the precision.
    """
    n = cov.shape[0]
    a = np.zeros(n)
    v = np.zeros(n)
    v[0] = cov[0, 0]
    for k in range(1, n):
        a[k] = cov[k - 1, k] / cov[k - 1, k - 1]
        v[k] = max(cov[k, k] - a[k] * cov[k - 1, k], 1e-6 * cov[k, k])
    diag = 1.0 / v
    diag[:-1] += a[1:] ** 2 / v[1:]
    off = -a[1:] / v[1:]
    return diag, off


@register_prior
@dataclass(frozen=True)
class LearnedPrior(GrfPrior):
    """GRF free in the windows, with a learned Mahalanobis cost per stance (module docstring).

    Attributes
    ----------
    path : str or None
        Prior file (:func:`wildmotion.io.grf_prior.read_grf_prior`); None for the package's
        default.
    weight : float
        Multiplier of the Mahalanobis cost.
    max_grf_bw : float
        Bound on every GRF component (body weights).
    """

    name: ClassVar[str] = "learned"
    path: str | None = None
    weight: float = 1.0
    max_grf_bw: float = 5.0

    @classmethod
    def from_options(cls, options: KfteOptions) -> LearnedPrior:
        """The prior file (default the package's) and cost weight of ``options``."""
        return cls(options.grf_prior_file, options.grf_prior_weight, options.max_grf_bw)

    def check(self, skeleton: Skeleton) -> None:
        """Read the prior file now, so that a bad one fails before any solve."""
        self.model  # noqa: B018 (read and kept)

    @cached_property
    def model(self) -> xr.Dataset:
        """The prior's dataset, read from its file once (the option is a path)."""
        from wildmotion.io.grf_prior import read_grf_prior

        return read_grf_prior(self.path)

    def profile(self, schedule: ContactSchedule) -> np.ndarray:
        """The learned mean profile of every complete stance (body weights, track frame)."""
        return self._terms(schedule)[0]

    def bounds(self, schedule: ContactSchedule) -> GrfBounds:
        """Freeform bounds in the windows; the Mahalanobis cost of each complete stance."""
        base = FreeformPrior(self.max_grf_bw).bounds(schedule)
        mean, diag, off, sd = self._terms(schedule)
        linear = diag * mean  # b = Q m, Q tridiagonal in time
        linear[:-1] += off[:-1] * mean[1:]
        linear[1:] += off[:-1] * mean[:-1]
        w = self.weight
        quad = GrfQuadratic(w * diag, w * off, w * linear)
        return GrfBounds(base.feet, base.contact, base.lower, base.upper, mean, quad, profile_sd=sd)

    def _terms(
        self, schedule: ContactSchedule
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Mean, precision diagonal, off-diagonal and sd ``(n_frames, n_feet, 3)`` of stances."""
        prior = self.model
        skeleton, n = schedule.skeleton, schedule.n_frames
        limbs = {f.name: f.limb or "all" for f in skeleton.feet}
        known = [str(v) for v in prior["limb"].values]
        t_grid = np.asarray(prior["phase"].values, dtype=float)
        mean = np.zeros((n, len(skeleton.feet), 3))
        diag = np.zeros_like(mean)
        off = np.zeros_like(mean)
        sd = np.full_like(mean, np.nan)
        for s in schedule.stances:
            if s.start <= 0 or s.end >= n - 1:
                continue  # cut by the trial: its normalised time is unknown
            limb = limbs[s.foot] if limbs[s.foot] in known else "all"
            if limb not in known:
                log.warning("the GRF prior has no limb class %r: %s left free", limb, s.foot)
                continue
            j = skeleton.foot_names.index(s.foot)
            length = s.end - s.start + 1
            t = phases(length)
            interp = np.array([np.interp(t, t_grid, row) for row in np.eye(t_grid.size)]).T
            for comp, axis in (("z", 2), ("x", 0)):
                mu = prior["mean"].sel(limb=limb, component=comp).to_numpy()
                cov = prior["covariance"].sel(limb=limb, component=comp).to_numpy()
                if not np.all(np.isfinite(mu)):
                    continue
                c_frames = interp @ cov @ interp.T
                q_diag, q_off = markov_precision(c_frames)
                frames = slice(s.start, s.end + 1)
                mean[frames, j, axis] = interp @ mu
                diag[frames, j, axis] = q_diag
                off[s.start : s.end, j, axis] = q_off
                sd[frames, j, axis] = np.sqrt(np.maximum(np.diag(c_frames), 0.0))
        return mean, diag, off, sd
