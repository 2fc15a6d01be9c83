"""Shack-Hartmann wavefront sensor: geometry, optics (spot images) and estimators.

The *optics* (:meth:`ShackHartmann.spots`, :meth:`ShackHartmann.detect`) turn phase into
detector images in photo-electrons; the *estimator* (:func:`thresholded_cog`) turns
images into centroids, and :meth:`ShackHartmann.measure` chains them into slopes. The
:class:`IdealWFS` measures slopes from the Zernike decomposition of the phase, as Liu
et al. define it (modes 2-36, no noise, no aliasing, no centroiding error).

Slopes are in arcsec, ordered as the 36 x slopes then the 36 y slopes (Soapy's order).
Input phase is in rad at 500 nm, shape ``(..., n_pupil, n_pupil)`` with the last axis x.

The spot model follows Soapy: each subaperture's complex field is resampled from
``n_pix_subap`` to ``n_field_samples`` points (19), zero-padded to
``n_det_pix * fft_oversampling`` points (48), Fourier transformed (as real matrix
products, the zero-padded DFT), squared and binned ``fft_oversampling x fft_oversampling``
to the ``n_det_pix`` detector pixels (16). Everything is batched over frames and
subapertures, in small batches of frames whose products stay in cache. On the CPU the
binning of the focal plane, the detector noise and the TCoG of
:meth:`ShackHartmann.measure` are fused numba kernels (:mod:`aobook._kernels`), tested
against the tensor versions here, which other devices use.
"""

from __future__ import annotations

import math

import numpy as np
import torch

from aobook import _kernels
from aobook._parallel import map_chunks
from aobook.config import ARCSEC

__all__ = [
    "IdealWFS",
    "ShackHartmann",
    "n_slopes",
    "noll_to_nm",
    "pupil_mask",
    "pupil_photons",
    "slope_noise_covariance",
    "subaperture_illumination",
    "thresholded_cog",
    "wfs_snr",
    "zernike",
]

#: Wavelength at which phase is given, in m.
PHASE_WAVELENGTH = 500e-9

#: Frames per internal batch of :meth:`ShackHartmann.spots`: each tensor call holds the GIL
#: for a few microseconds, so fewer and larger calls let two threads overlap better (8 was
#: the fastest of 2, 4, 8, 16 and 32 in benchmarks/simulator.py; the results are identical).
_SPOT_FRAMES = 8


def pupil_mask(config, oversample=1):
    """Annular telescope pupil on the phase grid.

    Parameters
    ----------
    config : aobook.config.SystemConfig
        Telescope diameter, obscuration and grid.
    oversample : int, optional
        Sub-pixels per pixel side; the mask is then the illuminated fraction of each pixel.

    Returns
    -------
    numpy.ndarray, shape (n_pupil, n_pupil)
        1 inside the pupil, 0 outside (fractions when ``oversample > 1``).
    """
    n = config.n_pupil * oversample
    x = (np.arange(n) + 0.5) * config.pixel_scale / oversample - config.telescope_diameter / 2
    r = np.hypot(x[None, :], x[:, None])
    inside = (r <= config.telescope_diameter / 2) & (r >= config.central_obscuration / 2)
    m = inside.reshape(config.n_pupil, oversample, config.n_pupil, oversample).mean(axis=(1, 3))
    return m


def subaperture_illumination(config):
    """Illuminated fraction of each of the ``n_subaps_across**2`` subapertures.

    Computed on a 4x oversampled pupil. A subaperture is active when this fraction is
    at least ``config.min_illumination`` (36 of 49 for the default system).

    Returns
    -------
    numpy.ndarray, shape (n_subaps_across, n_subaps_across)
    """
    m = pupil_mask(config, oversample=4)
    s, p = config.n_subaps_across, config.n_pix_subap
    return m.reshape(s, p, s, p).mean(axis=(1, 3))


def n_slopes(config):
    """Slopes per frame of the system's WFS: x and y of each active subaperture (72 by default)."""
    return 2 * int((subaperture_illumination(config) >= config.min_illumination).sum())


def slope_noise_covariance(config, phase, seed=0, device="cpu"):
    """The covariance of the slopes' measurement noise, from the sensor model (arcsec^2).

    The same phase frames are measured by the system's WFS and by its noise-free twin
    (``noise=False``); the difference is the noise each frame adds, photon and read noise
    as the centroider (threshold included) turns them into slope errors. Its covariance
    over the frames is what a Kalman filter's measurement model needs.

    Parameters
    ----------
    config : aobook.config.SystemConfig
        The system (magnitude, threshold, noise).
    phase : numpy.ndarray, shape (..., n_pupil, n_pupil)
        Phase frames in rad at 500 nm, at least two (e.g. from
        :func:`aobook.atmosphere.phase_frames`).
    seed : int
        Seed of the noise.
    device : str
        Device of the WFS.

    Returns
    -------
    numpy.ndarray, shape (n_slopes, n_slopes)
        Zero for the noise-free WFS.
    """
    phase = np.asarray(phase)
    n_frames = int(np.prod(phase.shape[:-2]))
    if n_frames < 2:
        raise ValueError(f"phase holds {n_frames} frame(s); the noise covariance needs at least 2")
    noisy = ShackHartmann(config, device=device).measure(phase, seed=seed).reshape(n_frames, -1)
    clean = ShackHartmann(config.replace(noise=False), device=device).measure(phase).reshape(n_frames, -1)
    error = (noisy - clean).astype(np.float64)
    return np.cov(error, rowvar=False)


def pupil_photons(config):
    """Photons per frame collected by the whole pupil (annulus), as Soapy counts them.

    ``zero_point * pi/4 (D^2 - D_obs^2) * 10^(-magnitude/2.5) / frame_rate``: 16,965 at
    magnitude 10. With ``photometry = "soapy"`` the active subapertures share them
    (:class:`ShackHartmann`).
    """
    area = math.pi / 4 * (config.telescope_diameter**2 - config.central_obscuration**2)
    return config.zero_point * area * 10 ** (-config.magnitude / 2.5) / config.frame_rate


def wfs_snr(config):
    """WFS SNR of a fully illuminated subaperture as DESIGN.md defines it.

    ``SNR = N / sqrt(N + n_pix sigma_ro^2)`` with N photons per subaperture per frame and
    ``n_pix = n_det_pix**2`` pixels (17.7 at magnitude 10, 52.8 at magnitude 8);
    infinite for the noise-free WFS.
    """
    if not config.noise:
        return math.inf
    n_photons = config.photons_per_subap
    return n_photons / math.sqrt(n_photons + config.n_det_pix**2 * config.read_noise**2)


def _linear_resampling(n_in, n_out):
    """Matrix (n_out, n_in) of linear interpolation between cell-centred grids."""
    x_out = (np.arange(n_out) + 0.5) * n_in / n_out - 0.5
    x_out = np.clip(x_out, 0, n_in - 1)
    lo = np.minimum(np.floor(x_out).astype(int), n_in - 2)
    w = x_out - lo
    mat = np.zeros((n_out, n_in))
    mat[np.arange(n_out), lo] = 1 - w
    mat[np.arange(n_out), lo + 1] = w
    return mat


def _noise_draws(expected, generator):
    """The random numbers of :func:`aobook._kernels.detect` for these expected counts.

    From ``generator``: one seed of a PCG64 ``numpy.random.Generator``, which draws the
    uniform numbers (float64) and serves the rare pixels above the inversion range,
    then the standard normal numbers of the read noise (float32, ``torch.randn``). They
    are drawn in bulk, as vectorised array operations.

    Returns
    -------
    exp_minus, uniform, normal : numpy.ndarray, shaped like ``expected``
    rng : numpy.random.Generator
    """
    seed = int(torch.randint(0, 2**62, (1,), generator=generator))
    rng = np.random.Generator(np.random.PCG64(seed))
    uniform = rng.random(expected.shape)
    normal = torch.randn(expected.shape, generator=generator).numpy()
    return torch.exp(-expected).numpy(), uniform, normal, rng


def _bin_intensity(focal, k, out):
    """``|E|^2`` of :meth:`ShackHartmann._spots`'s focal fields, binned k x k into ``out``.

    ``focal`` (m, 2 k n, k n) has rows (re/im, b, V) and columns (a, U); ``out`` is
    (m, n, n). On the CPU one fused pass (:func:`aobook._kernels.bin_intensity`);
    elsewhere the square and the sums over (re/im, b) and over a as tensor operations.
    """
    if focal.device.type == "cpu":
        _kernels.bin_intensity(focal.numpy(), k, out.numpy())
    else:
        _bin_intensity_tensors(focal, k, out)


def _bin_intensity_tensors(focal, k, out):
    """:func:`_bin_intensity` as tensor operations (any device)."""
    n = out.shape[-1]
    rows = focal.square().view(-1, 2 * k, n * k * n).sum(dim=1).view(-1, n, k, n)
    torch.sum(rows, dim=2, out=out)


def _detect_tensors(spots, read_noise, generator):
    """Photon and read noise by ``torch.poisson`` and ``torch.randn`` (any device)."""
    counts = torch.poisson(spots, generator=generator)
    if read_noise > 0:
        counts.add_(torch.randn(spots.shape, generator=generator, device=spots.device), alpha=read_noise)
    return counts


def thresholded_cog(images, threshold, keep_negative=False):
    """Thresholded centre of gravity, as Soapy does it.

    Pixels below ``threshold`` times the subaperture maximum are set to zero; the others
    are kept as they are (the threshold is not subtracted).

    Parameters
    ----------
    images : torch.Tensor, shape (..., n_det_pix, n_det_pix)
        Detector images; the last axis is x.
    threshold : float
        Fraction of the maximum. At 0 the pixels that read noise makes negative are
        still set to zero, unless ``keep_negative``.
    keep_negative : bool, optional
        With ``threshold == 0``, keep every pixel: the plain centre of gravity, which is
        what Soapy (aotools' ``centre_of_gravity``) computes at a threshold of 0
        (:attr:`aobook.config.SystemConfig.keep_negative_pixels`). No effect otherwise.

    Returns
    -------
    torch.Tensor, shape (..., 2)
        Centroid (x, y) in detector pixels from the subaperture centre.
    """
    n = images.shape[-1]
    flat = images.reshape(*images.shape[:-2], n * n)
    if keep_negative and threshold == 0:
        kept = flat
    else:
        peak = flat.amax(dim=-1, keepdim=True)
        kept = torch.where(flat >= threshold * peak, flat, torch.zeros((), dtype=images.dtype))
    coords = torch.arange(n, dtype=images.dtype, device=images.device) - (n - 1) / 2
    # flux, sum x I and sum y I in one matmul over the pixels
    basis = torch.stack([torch.ones(n * n, dtype=images.dtype, device=images.device),
                         coords.repeat(n), coords.repeat_interleave(n)], dim=-1)  # (n*n, 3)
    moments = kept @ basis
    return moments[..., 1:] / moments[..., :1]


class ShackHartmann:
    """A Shack-Hartmann WFS, batched over frames and subapertures.

    Parameters
    ----------
    config : aobook.config.SystemConfig
        The system; its ``noise``, ``magnitude``, ``read_noise`` and ``threshold``
        set the detector and the estimator.
    device : str or torch.device, optional
        Where the spot model runs ("cpu" by default; "cuda" for a GPU).
    chunk_frames : int, optional
        Frames per noise generator and per parallel task (32); the noise of each batch
        of this many frames is drawn from its own seed, so the slopes do not depend on
        the thread count.

    Attributes
    ----------
    active : numpy.ndarray of bool, shape (n_subaps_across, n_subaps_across)
        Active subapertures.
    n_subaps : int
        Number of active subapertures (36).
    n_slopes : int
        ``2 * n_subaps`` (72).
    illumination : numpy.ndarray, shape (n_subaps,)
        Illuminated fraction of each active subaperture.
    photons : numpy.ndarray, shape (n_subaps,)
        Photons per frame in each active subaperture's spot (before noise), as
        ``config.photometry`` shares them: 480 in a fully illuminated subaperture at
        magnitude 10 for ``"subaperture"``, 563 for ``"soapy"``.
    """

    def __init__(self, config, device="cpu", chunk_frames=32):
        self.config = config
        self.device = torch.device(device)
        self.chunk_frames = int(chunk_frames)
        illum = subaperture_illumination(config)
        self.active = illum >= config.min_illumination
        self.n_subaps = int(self.active.sum())
        self.n_slopes = 2 * self.n_subaps
        self._active_index = np.flatnonzero(self.active.ravel())
        p, nf, nfft = config.n_pix_subap, config.n_field_samples, config.n_fft
        resample = _linear_resampling(p, nf)
        amplitude = self._subap_blocks(pupil_mask(config, oversample=4)[None])[0]
        amplitude = resample @ amplitude @ resample.T  # (n_subaps, nf, nf)
        # a ramp that puts zero tilt at the detector centre: shift by (nfft - 1) / 2 fine pixels
        j = np.arange(nf)
        ramp_1d = np.exp(2j * np.pi * (nfft - 1) / 2 * j / nfft)
        # photons: a fully illuminated subaperture receives photons_per_subap (by Parseval
        # each subaperture's spot holds photons_per_subap * sum(amplitude^2) / nf^2)
        self._photon_scale = config.photons_per_subap / (nfft**2 * nf**2)
        self.illumination = illum.ravel()[self._active_index]
        self.photons = config.photons_per_subap * (amplitude**2).sum(axis=(1, 2)) / nf**2
        if config.photometry == "soapy":
            # Soapy masks the field with the pupil (flux ~ fill), then weights by subapFillFactor
            share = self.illumination**2
            soapy = pupil_photons(config) * share / share.sum()
            amplitude = amplitude * np.sqrt(soapy / self.photons)[:, None, None]
            self.photons = soapy
        self.pixel_scale = config.det_pixel_scale  # arcsec per detector pixel
        # detector pixel coordinates from the subaperture centre, flattened (y, x)
        centred = np.arange(config.n_det_pix) - (config.n_det_pix - 1) / 2
        self._coord_x = np.tile(centred, config.n_det_pix)
        self._coord_y = np.repeat(centred, config.n_det_pix)
        self._init_dft(resample, amplitude, ramp_1d)

    def _init_dft(self, resample, amplitude, ramp_1d):
        """Real matrices of the spot model: resampling, and the zero-padded DFT as matmuls.

        The 2-d DFT of the (nf x nf) field, zero-padded to nfft points, is two real
        matmuls: along x, (cos, sin) rows -> (re, im) x nfft; along y, (y, re/im) ->
        (re/im, v). The ramp and sqrt(photon scale) are folded in, and the fine
        frequencies are ordered (sub-pixel, detector pixel), so that binning k x k is a
        sum over the leading blocks of the output.
        """
        cfg, dev = self.config, self.device
        nf, nfft, k, n = cfg.n_field_samples, cfg.n_fft, cfg.fft_oversampling, cfg.n_det_pix
        self._resample_x = torch.tensor(resample.T * (PHASE_WAVELENGTH / cfg.wfs_wavelength),
                                        dtype=torch.float32, device=dev)  # (p, nf)
        self._resample_y = torch.tensor(resample, dtype=torch.float32, device=dev)  # (nf, p)
        self._amplitude = torch.tensor(amplitude, dtype=torch.float32, device=dev)
        # where each active subaperture's (nf, nf) field sits in the resampled grid, which is
        # laid out (sy, qy, sx, qx)
        s = cfg.n_subaps_across
        sy, sx = self._active_index // s, self._active_index % s
        q = np.arange(nf)
        grid_index = (((sy[:, None, None] * nf + q[None, :, None]) * s + sx[:, None, None]) * nf
                      + q[None, None, :])
        self._field_index = torch.tensor(grid_index.ravel(), device=dev)  # (n_subaps nf nf,)
        # W[u, j] = exp(-2 pi i u j / nfft) ramp[j], rows in the order u = k * U + a -> (a, U)
        order = (np.arange(k)[:, None] + k * np.arange(n)[None, :]).ravel()
        w = (np.exp(-2j * np.pi * np.arange(nfft)[:, None] * np.arange(nf)[None, :] / nfft)
             * ramp_1d[None, :])[order]
        # rows: nf cosine then nf sine inputs; columns: (re, im) x the nfft frequencies
        self._dft_x = torch.tensor(np.block([[w.real.T, w.imag.T], [-w.imag.T, w.real.T]]),
                                   dtype=torch.float32, device=dev)  # (2 nf, 2 nfft)
        along_y = np.empty((2, nfft, nf, 2))  # (re/im out, v, y, re/im in)
        along_y[0, :, :, 0], along_y[0, :, :, 1] = w.real, -w.imag
        along_y[1, :, :, 0], along_y[1, :, :, 1] = w.imag, w.real
        self._dft_y = torch.tensor(along_y.reshape(2 * nfft, 2 * nf) * math.sqrt(self._photon_scale),
                                   dtype=torch.float32, device=dev)

    def check_phase(self, phase):
        """Raise ``ValueError`` unless phase has the shape (..., n_pupil, n_pupil) and is finite."""
        n = self.config.n_pupil
        if phase.ndim < 2 or tuple(phase.shape[-2:]) != (n, n):
            raise ValueError(f"phase has shape {tuple(phase.shape)}; the pupil grid must be square, "
                             f"(..., n_pupil, n_pupil) = (..., {n}, {n})")
        finite = torch.isfinite(phase).all() if isinstance(phase, torch.Tensor) else np.isfinite(phase).all()
        if not finite:
            raise ValueError("phase contains NaN or infinite values")

    def _subap_blocks(self, phase):
        """(..., n_pupil, n_pupil) -> (..., n_subaps, p, p) for the active subapertures."""
        s, p = self.config.n_subaps_across, self.config.n_pix_subap
        lead = phase.shape[:-2]
        blocks = phase.reshape(*lead, s, p, s, p)
        if isinstance(blocks, torch.Tensor):
            blocks = blocks.permute(*range(len(lead)), -4, -2, -3, -1)
        else:
            blocks = np.moveaxis(blocks, -3, -2)
        blocks = blocks.reshape(*lead, s * s, p, p)
        return blocks[..., self._active_index, :, :]

    def spots(self, phase):
        """Noise-free spot images in photo-electrons per frame.

        Parameters
        ----------
        phase : numpy.ndarray or torch.Tensor, shape (m, n_pupil, n_pupil)
            Phase in rad at 500 nm.

        Returns
        -------
        torch.Tensor, shape (m, n_subaps, n_det_pix, n_det_pix), float32
        """
        self.check_phase(phase)
        return self._spots(phase)

    def _spots(self, phase):
        """:meth:`spots` without the input check (``measure`` checks the whole array once)."""
        cfg = self.config
        phase = torch.as_tensor(phase, dtype=torch.float32, device=self.device)
        s, p, nf = cfg.n_subaps_across, cfg.n_pix_subap, cfg.n_field_samples
        nfft, k, n = cfg.n_fft, cfg.fft_oversampling, cfg.n_det_pix
        out = torch.empty((phase.shape[0], self.n_subaps, n, n), dtype=torch.float32, device=self.device)
        for start in range(0, phase.shape[0], _SPOT_FRAMES):  # batches that stay in cache
            chunk = phase[start:start + _SPOT_FRAMES]
            m = chunk.shape[0]
            # resample every subaperture from p to nf points, x then y, on the whole grid
            x = chunk.reshape(m, s * p, s, p) @ self._resample_x  # (m, y, sx, nf)
            y = torch.matmul(self._resample_y, x.reshape(m, s, p, s * nf))  # (m, sy, nf, sx nf)
            wfs_phase = torch.index_select(y.view(m, -1), 1, self._field_index).view(
                m, self.n_subaps, nf, nf)
            field = torch.cat([torch.cos(wfs_phase).mul_(self._amplitude).view(-1, nf),
                               torch.sin(wfs_phase).mul_(self._amplitude).view(-1, nf)], dim=1)
            along_x = field @ self._dft_x  # (rows (b, y), (re/im, a, U))
            focal = torch.matmul(self._dft_y, along_x.view(-1, 2 * nf, nfft))  # (b, (re/im, b, V), (a, U))
            _bin_intensity(focal, k, out[start:start + m].view(-1, n, n))
        return out

    def detect(self, spots, generator):
        """Add photon (Poisson) and read (Gaussian) noise, unless ``config.noise`` is False.

        On the CPU, a fused kernel (:func:`aobook._kernels.detect`) draws exact Poisson
        counts by inversion below a mean of 12 and by numpy's PTRS above, from numbers
        drawn in bulk (:func:`_noise_draws`); on other devices ``torch.poisson`` and
        ``torch.randn`` draw them.

        Parameters
        ----------
        spots : torch.Tensor
            Expected photo-electrons per pixel.
        generator : torch.Generator
            Source of the noise draws.

        Returns
        -------
        torch.Tensor
            Detected photo-electrons (read noise can make pixels negative; nothing is
            clipped).
        """
        if not self.config.noise:
            return spots
        if spots.device.type != "cpu":
            return _detect_tensors(spots, self.config.read_noise, generator)
        expected = spots.to(torch.float32).contiguous().view(-1)
        counts = torch.empty_like(expected)
        exp_minus, uniform, normal, rng = _noise_draws(expected, generator)
        _kernels.detect(expected.numpy(), exp_minus, uniform, normal, float(self.config.read_noise), rng,
                        counts.numpy())
        return counts.view(spots.shape)

    def measure(self, phase, seed=None, generator=None):
        """Slopes of a batch of phase frames, through spots, noise and the TCoG.

        Parameters
        ----------
        phase : numpy.ndarray, shape (..., n_pupil, n_pupil)
            Phase in rad at 500 nm; any leading shape, e.g. (sequences, frames).
        seed : int, optional
            Seed of the noise (``torch.Generator``); ignored when ``generator`` is given.
        generator : torch.Generator, optional
            Noise source to continue from (for streaming).

        Returns
        -------
        numpy.ndarray, shape (..., n_slopes), float32
            Slopes in arcsec: the x slopes of the active subapertures, then the y slopes.
        """
        if generator is None:
            generator = torch.Generator(device=self.device).manual_seed(0 if seed is None else int(seed))
        phase = np.asarray(phase)
        self.check_phase(phase)
        lead = phase.shape[:-2]
        flat = np.ascontiguousarray(phase.reshape(-1, *phase.shape[-2:]))
        out = np.empty((flat.shape[0], self.n_slopes), np.float32)
        # each batch of chunk_frames frames draws its noise from its own generator, seeded in
        # order from `generator`, so that batches can run in parallel threads and the result
        # does not depend on how many there are
        n_chunks = -(-flat.shape[0] // self.chunk_frames)
        seeds = torch.randint(0, 2**62, (n_chunks,), generator=generator, device=self.device).tolist()

        def batch(start, stop):
            noise = torch.Generator(device=self.device).manual_seed(seeds[start // self.chunk_frames])
            spots = self._spots(flat[start:stop])
            images = self.detect(spots, noise)
            if self.device.type == "cpu":  # the fused kernel
                cog = torch.empty((*images.shape[:-2], 2))
                _kernels.thresholded_cog(images.view(-1, images.shape[-1] ** 2).numpy(), self.config.threshold,
                                         self._coord_x, self._coord_y, cog.view(-1, 2).numpy(),
                                         self.config.keep_negative_pixels)
            else:
                cog = thresholded_cog(images, self.config.threshold, self.config.keep_negative_pixels)
            cog *= self.pixel_scale
            out[start:stop, :self.n_subaps] = cog[..., 0].cpu().numpy()
            out[start:stop, self.n_subaps:] = cog[..., 1].cpu().numpy()

        map_chunks(batch, flat.shape[0], self.chunk_frames)
        return out.reshape(*lead, self.n_slopes)


# --- Zernike polynomials and the ideal WFS -------------------------------------------

def noll_to_nm(j):
    """Radial degree n and signed azimuthal frequency m of Noll index j (>= 1).

    ``m > 0`` is a cosine mode (even j), ``m < 0`` a sine mode (odd j), as in Noll (1976).
    """
    if j < 1:
        raise ValueError(f"Noll index j = {j} must be >= 1")
    n = int((math.sqrt(8 * (j - 1) + 1) - 1) // 2)
    position = j - n * (n + 1) // 2  # 1-based position within degree n
    parity = n % 2
    m = (position + parity) // 2 * 2 - parity
    if m != 0 and j % 2 == 1:
        m = -m
    return n, m


def zernike(j, rho, theta):
    """Noll-normalised Zernike polynomial Z_j (unit RMS over the unit disc).

    Parameters
    ----------
    j : int
        Noll index (1 = piston, 2 = tip x, 3 = tilt y, 4 = defocus, ...).
    rho, theta : numpy.ndarray
        Normalised radius and angle (rad).
    """
    n, m = noll_to_nm(j)
    am = abs(m)
    radial = np.zeros_like(rho, dtype=float)
    for k in range((n - am) // 2 + 1):
        c = ((-1) ** k * math.factorial(n - k)
             / (math.factorial(k) * math.factorial((n + am) // 2 - k) * math.factorial((n - am) // 2 - k)))
        radial += c * rho ** (n - 2 * k)
    if m == 0:
        return math.sqrt(n + 1) * radial
    ang = np.cos(am * theta) if m > 0 else np.sin(am * theta)
    return math.sqrt(2 * (n + 1)) * radial * ang


class IdealWFS:
    """The paper's idealised WFS: slopes from the Zernike decomposition of the phase.

    The pupil phase is decomposed by least squares on Noll modes ``first_mode`` to
    ``last_mode`` (2-36) together with piston, ``a = Z^+ phi``, and measured as ``s = D a``, where each column
    of D holds the mean phase gradient of one Zernike over each active subaperture,
    computed from the high-resolution phase grid (no spots, noise or aliasing).

    Parameters
    ----------
    config : aobook.config.SystemConfig
        The system (pupil and subaperture geometry).
    first_mode, last_mode : int
        Noll range of the decomposition (2 and 36).
    """

    def __init__(self, config, first_mode=2, last_mode=36):
        self.config = config
        n = config.n_pupil
        x = (np.arange(n) + 0.5) * config.pixel_scale - config.telescope_diameter / 2
        xx, yy = np.meshgrid(x, x)
        radius = config.telescope_diameter / 2
        rho, theta = np.hypot(xx, yy) / radius, np.arctan2(yy, xx)
        self.mask = pupil_mask(config) > 0.5
        modes = np.stack([zernike(j, rho, theta) for j in range(first_mode, last_mode + 1)])
        self.modes = modes  # (n_modes, n, n), unit RMS over the full disc
        # Over the annulus the symmetric modes are not orthogonal to piston (the mean of
        # Z4 over it is 0.14), so piston is fitted with them and its coefficient dropped:
        # otherwise the tens of radians of piston of a turbulent frame leak into defocus.
        basis = np.concatenate([np.ones((1, self.mask.sum())), modes[:, self.mask]])
        self.projection = np.linalg.pinv(basis.T)[1:]  # a = projection @ phi_pupil
        wfs = ShackHartmann(config)
        self.n_slopes = wfs.n_slopes
        # mean gradient over each active subaperture, as an angle in arcsec per rad of phase
        gy, gx = np.gradient(modes, config.pixel_scale, axis=(1, 2))
        sub_mask = wfs._subap_blocks(self.mask[None].astype(float))[0]  # (n_subaps, p, p)
        weight = sub_mask / sub_mask.sum(axis=(1, 2), keepdims=True)
        mean_gx = np.einsum("kspq,spq->ks", wfs._subap_blocks(gx), weight)
        mean_gy = np.einsum("kspq,spq->ks", wfs._subap_blocks(gy), weight)
        to_arcsec = PHASE_WAVELENGTH / (2 * np.pi) / ARCSEC
        self.interaction = np.concatenate([mean_gx, mean_gy], axis=1).T * to_arcsec  # (72, n_modes)
        self._matrix = (self.interaction @ self.projection).astype(np.float32)  # (72, n_in_pupil)

    def coefficients(self, phase):
        """Zernike coefficients (rad at 500 nm) of phase frames of shape (..., n, n)."""
        return np.asarray(phase)[..., self.mask] @ self.projection.T

    def measure(self, phase):
        """Ideal slopes in arcsec, shape (..., n_slopes), of phase in rad at 500 nm."""
        return np.asarray(phase, dtype=np.float32)[..., self.mask] @ self._matrix.T
