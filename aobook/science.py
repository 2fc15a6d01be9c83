"""The science camera: the long-exposure image of a residual phase, its Strehl ratio and halo.

The loop measures its residual by an RMS over the pupil (:meth:`aobook.loop.OpenLoopAO.wfe`);
the reader of a science image sees the point-spread function (PSF). In the Fraunhofer
approximation the PSF of one frame is the squared modulus of the Fourier transform of the
pupil field ``A exp(i phi_lambda)``, with the residual phase scaled from the 500 nm at which
the loop gives it to the science wavelength, ``phi_lambda = phi_500 * 500 nm / lambda``; the
long exposure is its mean over frames (Roddier, *Adaptive Optics in Astronomy*, 1999, ch. 2).

Units and grid, one convention for the whole module:

- the pupil is the phase grid (``n_pupil x n_pupil`` pixels of ``config.pixel_scale``), so
  ``D`` is the grid's width, the telescope diameter; the FFT is zero-padded to
  ``oversampling * n_pupil`` points, so one image pixel is ``1 / oversampling`` of
  ``lambda / D`` (``lambda / D`` = 0.081 arcsec at H band on the 4.2 m telescope);
- the image is normalised by the diffraction-limited PSF's peak: its value at the centre is
  1 for a flat wavefront, so the peak of the long exposure *is* the Strehl ratio, and every
  other pixel is a contrast;
- axis 0 of the image is y and axis 1 is x, as the phase grid's (and the atmosphere's wind
  direction, measured from +x towards +y); the optical axis is pixel
  ``(n // 2, n // 2)``, and a phase that grows along +x moves the image towards +x.

:func:`loop_psfs` images every loop of :func:`aobook.loop.simulate` on the same phase.

Known limits: monochromatic, no detector (pixels are point samples of the PSF, no
integration, noise or jitter), and the field stops at ``+-n_pupil / 2`` lambda/D, where the
pupil's sampling aliases the halo.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import scipy.fft

from aobook.config import ARCSEC, SystemConfig
from aobook.loop import OpenLoopAO, as_system, delayed, simulate_chunk
from aobook.metrics import H_BAND_NM, marechal_strehl
from aobook.wfs import PHASE_WAVELENGTH, pupil_mask

__all__ = ["PSF", "ContrastProfile", "StrehlRatio", "contrast_profile", "loop_psfs", "psf", "strehl"]


@dataclass(frozen=True)
class PSF:
    """A long-exposure PSF on a grid of ``1 / oversampling`` lambda/D pixels.

    Attributes
    ----------
    image : numpy.ndarray, shape (n, n), float64
        Mean intensity over the frames in units of the diffraction-limited peak
        (dimensionless: contrast); axis 0 is y, axis 1 is x, the optical axis at
        ``(n // 2, n // 2)``, ``n = oversampling * n_pupil``.
    oversampling : int
        Image pixels per lambda/D.
    wavelength : float
        Science wavelength (m).
    diameter : float or None
        Pupil grid width D (m), the telescope diameter; None for a bare pupil array given
        without one (the angular scale is then known in lambda/D only).
    n_frames : int
        Frames averaged.
    wfe_nm : float
        Mean over the frames of the RMS residual (nm), piston removed, over the pupil
        (weighted by the pupil's intensity ``A^2``; for a binary pupil, as
        :meth:`aobook.loop.OpenLoopAO.wfe` computes it).
    """

    image: np.ndarray
    oversampling: int
    wavelength: float
    diameter: float | None
    n_frames: int
    wfe_nm: float

    @property
    def pixel_scale(self):
        """Image pixel size in lambda/D."""
        return 1.0 / self.oversampling

    @property
    def pixel_scale_arcsec(self):
        """Image pixel size in arcsec, ``lambda / (oversampling D)``; None without a diameter."""
        if self.diameter is None:
            return None
        return self.wavelength / (self.oversampling * self.diameter) / ARCSEC

    @property
    def offsets(self):
        """Angle of each pixel centre from the optical axis along either image axis (lambda/D), shape (n,)."""
        n = self.image.shape[-1]
        return (np.arange(n) - n // 2) / self.oversampling


class StrehlRatio(NamedTuple):
    """The Strehl ratio of a long exposure, measured and estimated.

    Attributes
    ----------
    peak : float
        The image's own: the largest pixel of the PSF over the diffraction-limited peak.
    marechal : float
        The Marechal estimate ``exp(-(2 pi sigma / lambda)^2)`` from the mean RMS WFE sigma,
        as the book's verdicts compute it (:func:`aobook.metrics.marechal_strehl`).
    """

    peak: float
    marechal: float


@dataclass(frozen=True)
class ContrastProfile:
    """Radial profiles of a PSF, in units of the diffraction-limited peak.

    Attributes
    ----------
    radius : numpy.ndarray, shape (n_bins,)
        Bin centres, lambda/D.
    mean : numpy.ndarray, shape (n_bins,)
        Azimuthal mean of the PSF in each annulus.
    along, across : numpy.ndarray, shape (n_bins,), or None
        Mean over the two opposite wedges of half-width ``half_width`` around the wind
        direction, and around the direction at 90 deg to it; NaN in a bin that no pixel
        centre of the wedge falls in; None without a direction.
    direction : float or None
        The wind direction (deg, from +x towards +y).
    half_width : float
        Half-width of the wedges (deg).
    """

    radius: np.ndarray
    mean: np.ndarray
    along: np.ndarray | None
    across: np.ndarray | None
    direction: float | None
    half_width: float


def _check_integer(name, value, minimum):
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < minimum:
        raise ValueError(f"{name} = {value!r} must be an integer >= {minimum}")
    return int(value)


def _check_positive(name, value, unit):
    value = float(value)
    if not np.isfinite(value) or value <= 0:
        raise ValueError(f"{name} = {value!r} {unit} must be finite and > 0")
    return value


def _pupil(config_or_pupil, diameter):
    """Pupil amplitude (n_pupil, n_pupil) and grid width (m, or None) of any accepted pupil."""
    if isinstance(config_or_pupil, OpenLoopAO):
        return config_or_pupil.mask.astype(float), config_or_pupil.config.telescope_diameter
    if isinstance(config_or_pupil, SystemConfig):
        # the loop's default science mask: the pixels whose centre lies in the annulus
        return (pupil_mask(config_or_pupil) > 0.5).astype(float), config_or_pupil.telescope_diameter
    amplitude = np.asarray(config_or_pupil, dtype=float)
    square = amplitude.ndim == 2 and amplitude.shape[0] == amplitude.shape[1]
    if not square or not np.all(np.isfinite(amplitude)) or np.any(amplitude < 0) or not amplitude.any():
        raise ValueError("config_or_pupil must be a SystemConfig, an OpenLoopAO or a 2-D array of finite, "
                         f"non-negative pupil amplitudes with some light, square; got shape {amplitude.shape}")
    return amplitude, None if diameter is None else _check_positive("diameter", diameter, "m")


def psf(residual_phase, config_or_pupil, wavelength=H_BAND_NM * 1e-9, oversampling=4, *,
        phase_wavelength=PHASE_WAVELENGTH, diameter=None, chunk_frames=32):
    """The long-exposure PSF of a batch of residual phase frames.

    ``image = < |FFT_n(A exp(i phi * phase_wavelength / wavelength))|^2 > / |sum(A)|^2``,
    the mean over every frame (of every sequence) of the zero-padded ``n x n`` transform,
    ``n = oversampling * n_pupil``, over the diffraction-limited peak ``|sum(A)|^2``.

    Parameters
    ----------
    residual_phase : array_like, shape (..., n_pupil, n_pupil)
        Residual phase in rad at ``phase_wavelength`` (500 nm: as
        :meth:`aobook.loop.OpenLoopAO.residual` and :func:`aobook.atmosphere.phase_frames`
        give it), last axis x; every leading axis (sequences, frames) is averaged.
        Values outside the pupil are ignored; inside it they must be finite (drop the
        frames a delayed loop has not corrected yet, which are NaN).
    config_or_pupil : aobook.config.SystemConfig, aobook.loop.OpenLoopAO or array_like
        The pupil: a configuration's annulus (the pixels whose centre lies in it, as the
        loop's default science mask), a prepared system's science mask, or an array of
        pupil amplitudes (n_pupil, n_pupil) spanning the width D.
    wavelength : float
        Science wavelength (m); H band (1.65 um) by default.
    oversampling : int
        Image pixels per lambda/D, >= 2 (Nyquist sampling of the intensity).
    phase_wavelength : float
        Wavelength (m) at which ``residual_phase`` is given.
    diameter : float, optional
        Width D (m) of a pupil given as an array, for the scale in arcsec; a configuration
        or system gives its telescope diameter.
    chunk_frames : int
        Frames transformed at once: the memory is about ``chunk_frames * n^2 * 16`` bytes
        (103 MB at 32 frames of 448 x 448), whatever the number of frames.

    Returns
    -------
    PSF
        The image (peak = Strehl ratio), its pixel scale and the mean RMS WFE.

    Raises
    ------
    ValueError
        An empty batch or a phase grid unlike the pupil's (``residual_phase``), a
        non-finite phase in the pupil, ``wavelength`` or ``phase_wavelength`` <= 0,
        ``oversampling`` < 2, ``chunk_frames`` < 1, or a pupil that is not one.
    """
    amplitude, diameter = _pupil(config_or_pupil, diameter)
    wavelength = _check_positive("wavelength", wavelength, "m")
    phase_wavelength = _check_positive("phase_wavelength", phase_wavelength, "m")
    oversampling = _check_integer("oversampling", oversampling, 2)
    chunk_frames = _check_integer("chunk_frames", chunk_frames, 1)
    phase = np.asarray(residual_phase)
    if phase.ndim < 2 or phase.shape[-2:] != amplitude.shape:
        raise ValueError(f"residual_phase of shape {phase.shape} must be (..., n_pupil, n_pupil) = "
                         f"(..., {amplitude.shape[0]}, {amplitude.shape[1]}), the grid of config_or_pupil")
    if phase.size == 0:
        raise ValueError(f"residual_phase of shape {phase.shape} is an empty batch: no frame to average")
    inside = amplitude > 0
    values = phase.reshape(-1, *amplitude.shape)[:, inside]                   # (n_frames, n_in)
    if not np.all(np.isfinite(values)):
        raise ValueError("residual_phase must be finite inside the pupil; drop the frames a delayed loop "
                         "has not corrected yet (NaN)")
    weights = amplitude[inside] ** 2 / np.sum(amplitude[inside] ** 2)
    n_frames = values.shape[0]
    n = oversampling * amplitude.shape[0]
    scale = phase_wavelength / wavelength
    field = np.zeros((min(chunk_frames, n_frames), *amplitude.shape), complex)
    total = np.zeros((n, n))
    rms = np.empty(n_frames)
    for lo in range(0, n_frames, chunk_frames):
        chunk = values[lo:lo + chunk_frames].astype(float)
        piston = chunk @ weights
        rms[lo:lo + len(chunk)] = np.sqrt(((chunk - piston[:, None]) ** 2) @ weights)
        part = field[:len(chunk)]
        part[:, inside] = amplitude[inside] * np.exp(1j * scale * chunk)
        spectrum = scipy.fft.fft2(part, s=(n, n))
        total += np.sum(spectrum.real ** 2 + spectrum.imag ** 2, axis=0)
    image = scipy.fft.fftshift(total) / (n_frames * np.sum(amplitude) ** 2)
    wfe_nm = float(np.mean(rms)) * phase_wavelength * 1e9 / (2 * np.pi)
    return PSF(image, oversampling, wavelength, diameter, n_frames, wfe_nm)


def strehl(image):
    """The Strehl ratio of a long exposure, from its image and by Marechal.

    Parameters
    ----------
    image : PSF
        From :func:`psf`.

    Returns
    -------
    StrehlRatio
        ``peak``: the largest pixel of the image (its own Strehl ratio, whatever the
        aberration); ``marechal``: ``exp(-(2 pi wfe_nm / lambda)^2)`` from the mean RMS WFE,
        within 1% of it for the Gaussian residuals of 0.2-0.5 rad the tests measure, and far
        below it for a residual dominated by tip-tilt, which moves the image without blurring it.
    """
    if not isinstance(image, PSF):
        raise ValueError(f"image must be a PSF from aobook.science.psf; got {type(image).__name__}")
    marechal = float(marechal_strehl(image.wfe_nm, image.wavelength * 1e9))
    return StrehlRatio(float(image.image.max()), marechal)


def contrast_profile(image, bin_width=None, direction=None, half_width=15.0):
    """Azimuthal mean of a PSF against radius, and its profiles along and across the wind.

    The bandwidth error of a frozen-flow turbulence is the phase's change over the delay,
    ``v tau d(phi)/dx`` along the wind: its power, so the halo it scatters light into, is
    spread along the wind direction (the "butterfly" of Liu et al.'s introduction, the
    limit of high-contrast imaging near the star).

    Parameters
    ----------
    image : PSF
        From :func:`psf`; already in units of the diffraction-limited peak.
    bin_width : float, optional
        Radial bin width (lambda/D); one pixel (``1 / oversampling``) by default. Bin k
        holds the pixel centres at radii in ``[(k - 1/2) w, (k + 1/2) w)``, up to the
        largest circle inside the image.
    direction : float, optional
        Wind direction (deg, from +x towards +y, as :func:`aobook.atmosphere.phase_frames`).
    half_width : float
        Half-width (deg) of the wedges along and across ``direction``, each taken on both
        sides of the optical axis; in (0, 45].

    Returns
    -------
    ContrastProfile

    Raises
    ------
    ValueError
        Naming ``image``, ``bin_width``, ``direction`` or ``half_width`` when it is not one.
    """
    if not isinstance(image, PSF):
        raise ValueError(f"image must be a PSF from aobook.science.psf; got {type(image).__name__}")
    bin_width = image.pixel_scale if bin_width is None else _check_positive("bin_width", bin_width, "lambda/D")
    half_width = float(half_width)
    if not 0 < half_width <= 45:
        raise ValueError(f"half_width = {half_width!r} deg must be in (0, 45]")
    if direction is not None and not np.isfinite(float(direction)):
        raise ValueError(f"direction = {direction!r} deg must be finite")
    n = image.image.shape[-1]
    x = image.offsets
    radius = np.hypot(x[None, :], x[:, None])
    k = np.floor(radius / bin_width + 0.5).astype(int)
    n_bins = int(np.floor(x[-1] / bin_width + 0.5))      # bins inside the inscribed circle
    keep = k < n_bins

    def binned(select):
        sel = keep & select
        counts = np.bincount(k[sel], minlength=n_bins)
        sums = np.bincount(k[sel], weights=image.image[sel], minlength=n_bins)
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.where(counts > 0, sums / np.maximum(counts, 1), np.nan)

    centres = np.arange(n_bins) * bin_width
    mean = binned(np.ones((n, n), bool))
    if direction is None:
        return ContrastProfile(centres, mean, None, None, None, half_width)
    angle = np.rad2deg(np.arctan2(x[:, None], x[None, :]))                 # from +x towards +y

    def wedge(towards):
        off = (angle - towards + 90.0) % 180.0 - 90.0                      # both sides of the axis
        return (np.abs(off) <= half_width) | (radius == 0)

    direction = float(direction)
    return ContrastProfile(centres, mean, binned(wedge(direction)), binned(wedge(direction + 90.0)),
                           direction, half_width)


def loop_psfs(system, profile, n_sequences, n_frames, seed=0, latencies=(0, 1), predictors=None,
              start_frame=0, chunk_sequences=16, wind_speed=None, wind_direction=None, **camera):
    """The long exposure of each loop of :func:`aobook.loop.simulate`, on the same phase.

    :func:`aobook.loop.simulate` keeps each loop's RMS WFE, not its residual phase; this
    streams the same chunks from the same seeds (so each PSF's ``wfe_nm`` is the mean of
    ``simulate``'s WFE over the same frames) and keeps, per loop, the image of the
    residual :meth:`aobook.loop.OpenLoopAO.residual` over the system's science mask.

    Parameters
    ----------
    system : aobook.config.SystemConfig or aobook.loop.OpenLoopAO
        The system (:func:`aobook.loop.as_system`).
    profile : aobook.atmosphere.LayerProfile
        The turbulence.
    n_sequences, n_frames : int
        Number and length of the sequences.
    seed, chunk_sequences, wind_speed, wind_direction
        As for :func:`aobook.loop.simulate`; the same values give the same phase.
    latencies : sequence of int
        Delayed loops (0 = zero-delay), named ``"latency k"`` as in ``simulate``.
    predictors : dict of str to callable, optional
        ``name -> f(slopes) -> applied slopes``, as for ``simulate``.
    start_frame : int
        First frame of the exposure; a loop of latency k starts at ``max(start_frame, k)``,
        its first corrected frame.
    **camera
        ``wavelength``, ``oversampling``, ``chunk_frames`` of :func:`psf`.

    Returns
    -------
    dict of str to PSF
        One long exposure per loop, over ``n_sequences`` times its frames.
    """
    system = as_system(system)
    if isinstance(start_frame, bool) or not isinstance(start_frame, (int, np.integer)) \
            or not 0 <= start_frame < n_frames:
        raise ValueError(f"start_frame = {start_frame!r} must be an integer in [0, n_frames = {n_frames})")
    chunk_sequences = _check_integer("chunk_sequences", chunk_sequences, 1)
    predictors = predictors or {}
    first = {f"latency {k}": max(int(start_frame), int(k)) for k in latencies}
    first.update({name: int(start_frame) for name in predictors})
    late = [name for name, t in first.items() if t >= n_frames]
    if late:
        raise ValueError(f"latencies {late} leave no corrected frame in n_frames = {n_frames}")
    parts = {name: [] for name in first}
    n_chunks = -(-n_sequences // chunk_sequences)
    for c, child in enumerate(np.random.SeedSequence(seed).spawn(n_chunks)):
        lo, hi = c * chunk_sequences, min((c + 1) * chunk_sequences, n_sequences)
        winds = [w if w is None or np.ndim(w) == 0 else np.asarray(w)[lo:hi] for w in (wind_speed, wind_direction)]
        phase, slopes = simulate_chunk(system.wfs, profile, hi - lo, n_frames, child, *winds)
        applied = {f"latency {k}": delayed(slopes, k) for k in latencies}
        applied.update({name: f(slopes) for name, f in predictors.items()})
        for name, t in first.items():
            parts[name].append(psf(system.residual(phase[:, t:], applied[name][:, t:]), system, **camera))
    return {name: _mean_exposure(chunks) for name, chunks in parts.items()}


def _mean_exposure(chunks):
    """One long exposure from exposures of the same camera, weighted by their frames."""
    n = sum(p.n_frames for p in chunks)
    image = sum(p.image * p.n_frames for p in chunks) / n
    wfe_nm = sum(p.wfe_nm * p.n_frames for p in chunks) / n
    return dataclasses.replace(chunks[0], image=image, n_frames=n, wfe_nm=float(wfe_nm))
