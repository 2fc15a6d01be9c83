"""Von Karman phase screens, frozen flow and layer profiles.

Phase is in radians at 500 nm throughout (multiply by ``500 / (2 * pi)`` for nm of
optical path). Screens are made by the FFT method with the subharmonics of Lane,
Glindemann & Dainty (1992) for the low spatial frequencies that the FFT grid misses.

Frozen flow keeps each layer's FFT part as a periodic screen and its low-frequency part
as an analytic sum of plane waves. A translation by any sub-pixel amount is then exact
for the plane waves and interpolated by a cardinal quintic B-spline for the FFT part (the
screen's spline coefficients are computed once, by FFT), and a long run wraps around
the periodic screen without a seam. A run
longer than the screen side repeats the turbulence; the screen is sized so that this
does not happen within a sequence unless ``max_screen_size`` forbids it.

Boiling (``LayerProfile.boiling``, ``boiling_time``) adds an autoregressive change of
every Fourier mode in the frame moving with the wind that keeps the von Karman
statistics exact (Srinath et al. 2015, :class:`BoilingScreens`); the screen is then
evolved and sampled frame by frame, shifted by a Fourier phase factor, one inverse FFT
of the whole periodic screen per frame.

References
----------
Lane, Glindemann & Dainty (1992), Waves in Random Media 2, 209.
Noll (1976), JOSA 66, 207.
Srinath, Poyneer, Rudy & Ammons (2015), Opt. Express 23, 33335.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from importlib import resources

import numpy as np
import scipy.fft
import scipy.special
import torch

from aobook import _kernels
from aobook._parallel import map_chunks
from aobook.config import check_positive, check_range

__all__ = [
    "BoilingScreens",
    "LayerProfile",
    "PeriodicScreens",
    "boiling_coefficient",
    "eso35_profile",
    "four_layer_profile",
    "phase_frames",
    "phase_screen",
    "single_layer",
    "von_karman_psd",
    "von_karman_structure_function",
    "wind_schedule",
    "zernike_variance_von_karman",
]


#: Kolmogorov PSD constant, Phi(f) = C r0^(-5/3) f^(-11/3) with C = 0.022896 ("0.023").
_PSD_CONST = math.gamma(11.0 / 6.0) ** 2 / (2.0 * math.pi ** (11.0 / 3.0)) * (
    24.0 / 5.0 * math.gamma(6.0 / 5.0)) ** (5.0 / 6.0)


def von_karman_psd(f, r0, L0):
    """Von Karman phase power spectral density.

    ``Phi(f) = 0.023 r0^(-5/3) (f^2 + 1/L0^2)^(-11/6)``

    Parameters
    ----------
    f : array_like
        Spatial frequency in cycles per m.
    r0 : float
        Fried parameter in m at 500 nm.
    L0 : float
        Outer scale in m (``numpy.inf`` for Kolmogorov).

    Returns
    -------
    numpy.ndarray
        PSD in rad^2 m^2 (phase at 500 nm).
    """
    f = np.asarray(f, dtype=float)
    return _PSD_CONST * r0 ** (-5.0 / 3.0) * (f**2 + 1.0 / L0**2) ** (-11.0 / 6.0)


def von_karman_structure_function(r, r0, L0):
    """Phase structure function of von Karman turbulence.

    ``D(r) = 2 sigma^2 [1 - 2^(1/6) / Gamma(5/6) z^(5/6) K_(5/6)(z)]`` with
    ``z = 2 pi r / L0`` and ``sigma^2`` the phase variance. It tends to the Kolmogorov
    ``6.88 (r / r0)^(5/3)`` for ``r << L0``.

    Parameters
    ----------
    r : array_like
        Separation in m.
    r0, L0 : float
        Fried parameter and outer scale in m.

    Returns
    -------
    numpy.ndarray
        ``D(r)`` in rad^2 at 500 nm.
    """
    r = np.asarray(r, dtype=float)
    # sigma^2 = int 2 pi f Phi(f) df = (6 pi / 5) C (L0 / r0)^(5/3) = 0.0863 (L0 / r0)^(5/3)
    var = 1.2 * math.pi * _PSD_CONST * (L0 / r0) ** (5.0 / 3.0)
    z = 2.0 * math.pi * np.maximum(r, 1e-300) / L0
    shape = 1.0 - 2 ** (1.0 / 6.0) / math.gamma(5.0 / 6.0) * z ** (5.0 / 6.0) * scipy.special.kv(5.0 / 6.0, z)
    return np.where(r > 0, 2.0 * var * shape, 0.0)


def zernike_variance_von_karman(radial_order, D, r0, L0):
    """Variance of one Zernike coefficient of von Karman turbulence over a circular pupil.

    ``<a_j^2> = (n + 1) int 2 pi f Phi(f) [2 J_(n+1)(pi D f) / (pi D f)]^2 df``; for
    ``L0 = inf`` it gives Noll's (1976) values, e.g. 0.449 (D/r0)^(5/3) for tip.

    Parameters
    ----------
    radial_order : int
        Radial degree n of the Zernike mode (1 for tip and tilt).
    D : float
        Pupil diameter in m.
    r0, L0 : float
        Fried parameter and outer scale in m (``L0`` may be ``numpy.inf``).

    Returns
    -------
    float
        Variance in rad^2 at 500 nm.
    """
    import scipy.integrate

    n = int(radial_order)

    def integrand(f):
        x = math.pi * D * f
        q = 2.0 * scipy.special.jv(n + 1, x) / x
        return (n + 1) * 2.0 * math.pi * f * von_karman_psd(f, r0, L0) * q * q

    # the integrand is singular but integrable at f = 0 for tip and tilt
    value = sum(scipy.integrate.quad(integrand, lo / D, hi / D, limit=1000)[0]
                for lo, hi in ((0.0, 1.0), (1.0, 1000.0)))
    return value


def _cell_psd(fx, fy, cell, r0, L0, n_sub=7):
    """PSD averaged over square frequency cells of side ``cell`` centred on (fx, fy).

    The subharmonic cells lie where the PSD changes steeply, so their power is the
    cell average of the PSD (an ``n_sub x n_sub`` sub-grid) times the cell area rather
    than the PSD at the centre.
    """
    unit = (np.arange(n_sub) + 0.5) / n_sub - 0.5
    cell = np.asarray(cell, dtype=float)[..., None, None]
    sub_fx = np.asarray(fx)[..., None, None] + unit[None, :] * cell
    sub_fy = np.asarray(fy)[..., None, None] + unit[:, None] * cell
    return von_karman_psd(np.hypot(sub_fx, sub_fy), r0, L0).mean(axis=(-2, -1))


def _fft_psd(n, pixel_scale, r0, L0):
    """PSD (rad^2 m^2) at the FFT grid frequencies, zero at f = 0."""
    fx = scipy.fft.fftfreq(n, pixel_scale)
    psd = von_karman_psd(np.hypot(fx[None, :], fx[:, None]), r0, L0)
    psd[0, 0] = 0.0
    return psd


def _subharmonic_grid(n, pixel_scale, levels=3):
    """Frequencies (cycles/m) and cell sides of the analytic low-frequency part.

    The subharmonics of Lane et al. (1992) fill the FFT's central cell with ``levels``
    nested 3 x 3 grids. The PSD is also steep across the eight FFT cells around the
    centre, where a single sample per cell misses power at large separations (3% at a
    quarter of a 256-pixel screen); each of those cells is split into 3 x 3 sub-cells
    here and left out of the FFT part.

    Returns
    -------
    freqs : numpy.ndarray, shape (k, 2)
        (fx, fy) of each plane wave in cycles/m.
    cells : numpy.ndarray, shape (k,)
        Side of each frequency cell in cycles/m.
    subharmonic : numpy.ndarray of bool, shape (k,)
        True for the subharmonics, whose power is the cell-averaged PSD; the split FFT
        cells take the PSD at their centre, which keeps the structure function within
        1% of theory from 4 pixels to a quarter of the screen.
    """
    df = 1.0 / (n * pixel_scale)
    ring = [(i, j) for i in (-1, 0, 1) for j in (-1, 0, 1) if (i, j) != (0, 0)]
    freqs, cells = [], []
    for p in range(1, levels + 1):
        freqs += [(j * df / 3**p, i * df / 3**p) for i, j in ring]
        cells += [df / 3**p] * len(ring)
    n_subharmonic = len(freqs)
    for i, j in ring:  # the eight lowest FFT cells, split 3 x 3
        freqs += [((j + b / 3) * df, (i + a / 3) * df) for a in (-1, 0, 1) for b in (-1, 0, 1)]
        cells += [df / 3] * 9
    subharmonic = np.arange(len(freqs)) < n_subharmonic
    return np.array(freqs), np.array(cells), subharmonic


def _half_spectrum_scale(n, pixel_scale, r0, L0, subharmonics):
    """Standard deviation of the FFT part's half spectrum, as a real inverse FFT reads it.

    phi(x) = Re sum_k c_k exp(2 pi i k.x), c = (a + i b) amp, is the inverse FFT (times
    n^2) of the Hermitian h(k) = (c(k) + conj c(-k)) / 2. On the half spectrum that a
    real inverse FFT reads, h(k) = (a + i b) amp n^2 / sqrt(2) has the same statistics;
    the columns kx = 0 and n/2 hold pairs (k, -k) themselves and are made Hermitian
    explicitly (:func:`_draw_half_spectrum`), with amplitude amp n^2.

    Returns
    -------
    scale : numpy.ndarray, shape (n, n // 2 + 1)
        Multiplies a unit complex Gaussian (rad, times n^2); zero at f = 0 and, with
        ``subharmonics``, on the 3 x 3 lowest FFT cells, which go to the analytic part.
    self_paired : list of int
        The columns that hold both k and -k.
    """
    df = 1.0 / (n * pixel_scale)
    amp = np.sqrt(_fft_psd(n, pixel_scale, r0, L0)) * df
    if subharmonics:  # the 3 x 3 lowest FFT cells go to the analytic part
        amp[np.ix_([-1, 0, 1], [-1, 0, 1])] = 0.0
    half = n // 2 + 1
    scale = n**2 * amp[:, :half] / math.sqrt(2.0)
    self_paired = [0] + ([n // 2] if n % 2 == 0 else [])
    scale[:, self_paired] *= math.sqrt(2.0)
    return scale, self_paired


def _draw_half_spectrum(generator, scale, self_paired):
    """Complex Gaussian amplitudes times ``scale`` (torch, (n, half)), Hermitian in the self-paired columns."""
    h = torch.view_as_complex(torch.randn((scale.shape[0], scale.shape[1], 2), generator=generator)) * scale
    return _hermitian(h, self_paired)


def _hermitian(h, self_paired):
    """Half spectra ``h`` (..., n, half) made Hermitian, in place, in the columns that hold both k and -k."""
    n = h.shape[-2]
    minus_k = torch.from_numpy((-np.arange(n)) % n)
    for col in self_paired:
        h[..., :, col] = 0.5 * (h[..., :, col] + h[..., minus_k, col].conj())
    return h


def _plane_wave_amplitudes(n, pixel_scale, r0, L0, subharmonics):
    """Frequencies (cycles/m, (k, 2)) and amplitudes (rad, (k,)) of the analytic low-frequency part."""
    if not subharmonics:
        return np.zeros((0, 2)), np.zeros(0)
    freqs, cells, subharmonic = _subharmonic_grid(n, pixel_scale)
    psd = np.where(subharmonic, _cell_psd(freqs[:, 0], freqs[:, 1], cells, r0, L0),
                   von_karman_psd(np.hypot(freqs[:, 0], freqs[:, 1]), r0, L0))
    return freqs, np.sqrt(psd) * cells


def _draw_plane_waves(generator, sh_amp):
    """Complex Gaussian amplitudes (rad) of the plane waves, ``(a + i b) sh_amp``."""
    ab = torch.randn((len(sh_amp), 2), generator=generator, dtype=torch.float64).numpy()
    return (ab[:, 0] + 1j * ab[:, 1]) * sh_amp


class PeriodicScreens:
    """A batch of von Karman screens that can be sampled at any sub-pixel offset.

    Each screen is the sum of a periodic FFT part on an ``n x n`` grid and an analytic
    low-frequency part (96 plane waves: the subharmonics and the split lowest FFT
    cells, see :func:`_subharmonic_grid`). :meth:`sample` evaluates a window at
    arbitrary real-valued positions, wrapping around the periodic part.

    Each screen draws its random numbers from its own ``torch.Generator``, seeded from
    ``rng``: the complex Gaussian amplitudes of the independent half of its spectrum
    (a real screen's spectrum is Hermitian), then those of its plane waves. A screen
    therefore depends only on its seed, not on how many screens are made with it.

    Parameters
    ----------
    n_screens : int
        Number of independent screens.
    n : int
        Side of the periodic grid in pixels.
    pixel_scale : float
        Pixel size in m.
    r0, L0 : float
        Fried parameter (m, at 500 nm) and outer scale (m) of each screen.
    rng : numpy.random.Generator
        Source of the screens' seeds.
    subharmonics : bool, optional
        Add the subharmonic low-frequency part (default True).

    Attributes
    ----------
    seeds : numpy.ndarray of int64, shape (n_screens,)
        Seed of each screen's ``torch.Generator``.
    sh_coeffs : numpy.ndarray of complex, shape (n_screens, k)
        Complex amplitudes (rad) of the plane waves at ``sh_freqs`` (cycles/m, (k, 2)).
    """

    def __init__(self, n_screens, n, pixel_scale, r0, L0, rng, subharmonics=True):
        check_positive("r0", r0, "m")
        check_positive("L0", L0, "m")
        check_positive("pixel_scale", pixel_scale, "m")
        self.n = n = int(n)
        self.pixel_scale = float(pixel_scale)
        scale, self_paired = _half_spectrum_scale(n, self.pixel_scale, r0, L0, subharmonics)
        half = scale.shape[1]
        # cardinal B-spline coefficients of the periodic part, for sub-pixel sampling: the
        # spectrum divided by the B-spline's (real and even, so still Hermitian)
        prefilter = _spline_prefilter(n)
        spline_scale = torch.from_numpy((scale / (prefilter[:, None] * prefilter[None, :half]))
                                        .astype(np.float32))
        freqs, sh_amp = _plane_wave_amplitudes(n, self.pixel_scale, r0, L0, subharmonics)
        self.sh_freqs = freqs
        self.seeds = rng.integers(0, 2**63, size=n_screens)
        self._spline = np.empty((n_screens, n, n), np.float32)
        self.sh_coeffs = np.zeros((n_screens, len(freqs)), complex)

        def make(start, stop):
            for i in range(start, stop):
                generator = torch.Generator().manual_seed(int(self.seeds[i]))
                h = _draw_half_spectrum(generator, spline_scale, self_paired)
                self._spline[i] = torch.fft.irfft2(h, s=(n, n)).numpy()
                if len(freqs):
                    self.sh_coeffs[i] = _draw_plane_waves(generator, sh_amp)

        map_chunks(make, n_screens, 1)
        # the plane waves on the grid of their distinct fx and fy (separable sampling)
        self._sh_fx, ix = np.unique(self.sh_freqs[:, 0], return_inverse=True)
        self._sh_fy, iy = np.unique(self.sh_freqs[:, 1], return_inverse=True)
        self._sh_grid = np.zeros((n_screens, len(self._sh_fy), len(self._sh_fx)), complex)
        np.add.at(self._sh_grid, (slice(None), iy, ix), self.sh_coeffs)
        # the distinct fx as f = 0 and pairs (+f, -f), for the real form of the waves
        fx = self._sh_fx
        pos = np.flatnonzero(fx > 0)
        neg = np.array([np.argmin(np.abs(fx + fx[p])) for p in pos], dtype=int)  # fx[neg] = -fx[pos]
        self._fx_pairs = (np.flatnonzero(fx == 0), pos, neg)

    @property
    def fft_part(self):
        """The periodic FFT part on its grid, shape (n_screens, n, n), float32.

        Computed on demand from the spline coefficients: the B-spline's values at the
        integers, applied as a circular filter along both axes, undo the prefilter.
        """
        offsets = np.arange(-((_SPLINE_DEGREE - 1) // 2), (_SPLINE_DEGREE - 1) // 2 + 1)
        taps = _bspline(offsets.astype(float))
        part = self._spline.astype(float)
        for axis in (1, 2):
            part = sum(t * np.roll(part, k, axis=axis) for k, t in zip(offsets, taps))
        return part.astype(np.float32)

    def sample(self, screen_index, x0, y0, n_out, out=None, add=False):
        """Evaluate ``n_out x n_out`` windows at sub-pixel positions.

        Parameters
        ----------
        screen_index : array_like of int, shape (m,)
            Which screen each window comes from.
        x0, y0 : array_like of float, shape (m,)
            Position of each window's first pixel in pixels (any real value; wraps).
        n_out : int
            Window side in pixels.
        out : numpy.ndarray of float32, shape (m, n_out, n_out), optional
            Write the windows here (C-contiguous) instead of into a new array.
        add : bool, optional
            Add the windows to ``out`` (for the layers of a profile).

        Returns
        -------
        numpy.ndarray, shape (m, n_out, n_out), float32
            Phase in rad at 500 nm; axis 1 is y, axis 2 is x.
        """
        idx = np.asarray(screen_index, dtype=np.int64)
        x0 = np.asarray(x0, dtype=float)
        y0 = np.asarray(y0, dtype=float)
        shape = (len(idx), n_out, n_out)
        if out is None:
            if add:
                raise ValueError("add=True needs an out array to add to")
            out = np.empty(shape, np.float32)
        elif out.shape != shape or out.dtype != np.float32 or not out.flags.c_contiguous:
            raise ValueError(f"out must be a C-contiguous float32 array of shape {shape}; "
                             f"got {out.dtype} {out.shape}")
        ix, iy = np.floor(x0).astype(np.int64), np.floor(y0).astype(np.int64)
        weight_x, weight_y = _spline_weights(x0 - ix), _spline_weights(y0 - iy)
        lead = (weight_x.shape[1] - 2) // 2  # taps before the window's first pixel
        first_col, first_row = (ix - lead) % self.n, (iy - lead) % self.n

        if len(self.sh_freqs):
            rhs, cols = self._plane_waves(x0, y0, idx, n_out)
            ey = self._ey(n_out)

        def windows(start, stop):  # a batch of windows, in cache: spline part, then waves
            part = slice(start, stop)
            _kernels.spline_windows(self._spline, idx[part], first_row[part], first_col[part],
                                    weight_y[part], weight_x[part], out[part], add)
            if len(self.sh_freqs):
                rows = torch.matmul(ey, rhs[part])  # (b, n_out, kx)
                torch.from_numpy(out[part]).view(-1, n_out).addmm_(rows.view(-1, rows.shape[-1]), cols)

        map_chunks(windows, len(idx), _CHUNK_WINDOWS)
        return out

    def _plane_waves(self, x0, y0, idx, n_out):
        """The plane-wave part of windows as a low-rank product, ``(E @ rhs[w]) @ cols``.

        ``Re sum_k c_k exp(2 pi i (fx_k (x + x0) + fy_k (y + y0)))`` is separable over the
        distinct fx, fy: ``Re[E_y G E_x^T]``, with G the coefficient grid times the
        window's shift phases and E_y = exp(2 pi i fy y) of shape (n_out, ky). The fx
        come as 0 and pairs +-f, and ``G_+ e^{i 2 pi f x} + G_- e^{-i 2 pi f x} =
        (G_+ + G_-) cos + i (G_+ - G_-) sin``: in the real basis of x functions
        (1, cos 2 pi f x, sin 2 pi f x) the grid becomes H (ky, kx) and the window is
        ``Re[E_y H] @ basis``, a real product of rank kx.

        Returns
        -------
        rhs : torch.Tensor of float32, shape (m, 2 ky, kx)
            ``[Re H; -Im H]``, so that ``rows = [Re E_y, Im E_y] @ rhs`` (:meth:`_ey`).
        cols : torch.Tensor of float32, shape (kx, n_out)
            The basis functions of x.
        """
        fx_vals, fy_vals, ps = self._sh_fx, self._sh_fy, self.pixel_scale
        coords = np.arange(n_out) * ps
        grid = (self._sh_grid[idx] * np.exp(2j * np.pi * fy_vals * ps * y0[:, None])[:, :, None]
                * np.exp(2j * np.pi * fx_vals * ps * x0[:, None])[:, None, :])  # (m, ky, kx)
        zero, pos, neg = self._fx_pairs
        h = np.concatenate([grid[..., zero], grid[..., pos] + grid[..., neg],
                            1j * (grid[..., pos] - grid[..., neg])], axis=-1)
        # Re[E_y H] = [Re E_y, Im E_y] @ [Re H; -Im H]
        rhs = np.concatenate([h.real, -h.imag], axis=1).astype(np.float32)  # (m, 2 ky, kx)
        angle = 2 * np.pi * fx_vals[pos][:, None] * coords[None, :]
        cols = np.concatenate([np.ones((len(zero), n_out)), np.cos(angle), np.sin(angle)])
        return torch.from_numpy(rhs), torch.from_numpy(cols.astype(np.float32))

    def _ey(self, n_out):
        """[Re E_y, Im E_y] of :meth:`_plane_waves`, shape (n_out, 2 ky), float32."""
        phase = 2 * np.pi * self._sh_fy[None, :] * (np.arange(n_out) * self.pixel_scale)[:, None]
        return torch.from_numpy(np.concatenate([np.cos(phase), np.sin(phase)], axis=1).astype(np.float32))


def boiling_coefficient(f, frame_rate, L0, alpha=1.0, boiling_time=None):
    """Per-frame autoregressive coefficient of a Fourier mode of a boiling layer.

    ``alpha(f) = alpha exp(-(|f| L0)^(2/3) / (frame_rate boiling_time))``: a constant
    ``alpha`` per frame for every mode, times a mode-dependent decay whose time constant
    ``tau(f) = boiling_time (|f| L0)^(-2/3)`` follows the Kolmogorov eddy turnover time
    (``tau ~ l^(2/3)`` for eddies of size ``l = 1 / |f|``): the outer-scale mode
    (``|f| = 1 / L0``) decorrelates in ``boiling_time``, smaller eddies faster.

    Parameters
    ----------
    f : array_like
        Spatial frequency in cycles per m.
    frame_rate : float
        Frames per second (Hz); a frame lasts ``1 / frame_rate`` s.
    L0 : float
        Outer scale in m.
    alpha : float, optional
        Constant part, per frame, in (0, 1] (1: none).
    boiling_time : float, optional
        Decorrelation time of the outer-scale mode in s (> 0); None: no mode-dependent part.

    Returns
    -------
    numpy.ndarray
        ``alpha(f)`` in (0, 1]; 1 everywhere is frozen flow.
    """
    check_range("alpha", alpha, 0.0, 1.0, low_inclusive=False)
    check_positive("frame_rate", frame_rate, "Hz")
    check_positive("L0", L0, "m")
    f = np.abs(np.asarray(f, dtype=float))
    if boiling_time is None:
        return np.full_like(f, float(alpha))
    check_positive("boiling_time", boiling_time, "s")
    return alpha * np.exp(-(f * L0) ** (2.0 / 3.0) / (frame_rate * boiling_time))


class BoilingScreens:
    """A batch of von Karman screens that boil: frozen flow plus an autoregressive change of each mode.

    In the frame that moves with the wind every Fourier mode of the screen follows
    ``psi_(t+1)(k) = alpha(k) psi_t(k) + sqrt(1 - alpha(k)^2) xi_t(k)`` (Srinath et al.
    2015), with ``xi_t`` a fresh draw of the von Karman amplitudes, Hermitian, so that
    the screen stays real and its statistics stay exactly those of the first frame at
    every frame; ``alpha(k)`` is :func:`boiling_coefficient`. The pupil sees the screen
    at the wind's displacement, applied as the Fourier phase factor ``exp(2 pi i
    k.x0 / n)``, exact for the periodic FFT part: in the ground frame the mode evolves as
    ``phi_(t+1)(k) = alpha(k) exp(-2 pi i k.v dt) phi_t(k) + sqrt(1 - alpha^2) xi'_t(k)``,
    with ``xi'_t`` the innovation turned by a phase, which has the same law.

    The low-frequency part (the plane waves of :class:`PeriodicScreens`) evolves by the
    same recursion, each complex amplitude with ``alpha`` at its own frequency and a
    fresh draw of its own amplitude, and is evaluated analytically at the displaced
    window, so that its shift is exact too.

    Each screen draws from its own ``torch.Generator`` seeded from ``rng`` exactly as
    :class:`PeriodicScreens` does, and the first frame takes the same random numbers:
    with the same ``rng`` the first screen is the frozen-flow one, less its Nyquist row
    and column (n even), which a shift by a fraction of a pixel cannot keep real. The
    innovations come next from the same generator, one frame at a time; with
    ``alpha(k) = 1`` everywhere none is drawn and the screen is pure frozen flow.

    Parameters
    ----------
    n_screens : int
        Number of independent screens.
    n : int
        Side of the periodic grid in pixels.
    pixel_scale : float
        Pixel size in m.
    r0, L0 : float
        Fried parameter (m, at 500 nm) and outer scale (m) of each screen.
    rng : numpy.random.Generator
        Source of the screens' seeds.
    frame_rate : float
        Frames per second (Hz), the time step of :meth:`step`.
    alpha, boiling_time : float, optional
        The boiling rate, per frame in (0, 1], and the outer-scale mode's boiling time
        in s (:func:`boiling_coefficient`); 1 and None are frozen flow.
    subharmonics : bool, optional
        Add the subharmonic low-frequency part (default True).

    Attributes
    ----------
    seeds : numpy.ndarray of int64, shape (n_screens,)
        Seed of each screen's ``torch.Generator``.
    spectrum : torch.Tensor of complex64, shape (n_screens, n, n // 2 + 1)
        The present half spectrum of each periodic part in the frame moving with the wind
        (rad, times n^2, as ``torch.fft.irfft2`` reads it).
    sh_coeffs : numpy.ndarray of complex, shape (n_screens, k)
        The present complex amplitudes (rad) of the plane waves at ``sh_freqs`` (cycles/m, (k, 2)).
    alpha_grid : numpy.ndarray, shape (n, n // 2 + 1)
        ``alpha(k)`` at the frequencies of ``spectrum``; ``alpha_sh`` (k,) at ``sh_freqs``.
    frozen : bool
        ``alpha(k) = 1`` everywhere: :meth:`step` draws nothing and changes nothing.

    References
    ----------
    Srinath, Poyneer, Rudy & Ammons (2015), Opt. Express 23, 33335.
    """

    def __init__(self, n_screens, n, pixel_scale, r0, L0, rng, frame_rate, alpha=1.0, boiling_time=None,
                 subharmonics=True):
        check_positive("r0", r0, "m")
        check_positive("pixel_scale", pixel_scale, "m")
        self.n = n = int(n)
        self.pixel_scale = float(pixel_scale)
        scale, self._self_paired = _half_spectrum_scale(n, self.pixel_scale, r0, L0, subharmonics)
        if n % 2 == 0:   # the Nyquist row and column: no real form of a sub-pixel shift
            scale[n // 2, :] = 0.0
            scale[:, n // 2] = 0.0
        self._scale = torch.from_numpy(scale.astype(np.float32))
        self.sh_freqs, self._sh_amp = _plane_wave_amplitudes(n, self.pixel_scale, r0, L0, subharmonics)
        ky = scipy.fft.fftfreq(n, self.pixel_scale)
        kx = np.abs(ky[:scale.shape[1]])
        self.alpha_grid = boiling_coefficient(np.hypot(kx[None, :], ky[:, None]), frame_rate, L0, alpha,
                                              boiling_time)
        self.alpha_sh = boiling_coefficient(np.hypot(*self.sh_freqs.T), frame_rate, L0, alpha, boiling_time)
        self.frozen = bool(np.all(self.alpha_grid == 1.0) and np.all(self.alpha_sh == 1.0))
        self._alpha = torch.from_numpy(self.alpha_grid.astype(np.float32))
        self._beta = torch.from_numpy(np.sqrt(1.0 - self.alpha_grid**2).astype(np.float32))
        self._beta_sh = np.sqrt(1.0 - self.alpha_sh**2)
        self.seeds = rng.integers(0, 2**63, size=n_screens)
        self._generators = [torch.Generator().manual_seed(int(s)) for s in self.seeds]
        self.spectrum = torch.empty((n_screens, n, scale.shape[1]), dtype=torch.complex64)
        self.sh_coeffs = np.zeros((n_screens, len(self.sh_freqs)), complex)
        # the index of each plane wave on the grid of the distinct fx and fy (separable windows)
        self._sh_fx, self._sh_ix = np.unique(self.sh_freqs[:, 0], return_inverse=True)
        self._sh_fy, self._sh_iy = np.unique(self.sh_freqs[:, 1], return_inverse=True)

        def first(start, stop):
            for i in range(start, stop):
                self.spectrum[i] = _draw_half_spectrum(self._generators[i], self._scale, self._self_paired)
                if len(self.sh_freqs):
                    self.sh_coeffs[i] = _draw_plane_waves(self._generators[i], self._sh_amp)

        map_chunks(first, n_screens, 1)

    @property
    def _chunk(self):
        """Screens per internal batch: about 2^16 modes, in cache."""
        return max(1, min(_CHUNK_WINDOWS, 2**16 // self._scale.numel()))

    def step(self):
        """Advance every screen by one frame in the frame moving with the wind (nothing when frozen)."""
        if self.frozen:
            return

        def advance(start, stop):
            # each screen's innovations from its own generator, in the order of the first frame's draws
            noise = torch.empty((stop - start,) + tuple(self._scale.shape) + (2,))
            xi_sh = np.empty((stop - start, len(self.sh_freqs)), complex)
            for j, i in enumerate(range(start, stop)):
                torch.randn(noise.shape[1:], generator=self._generators[i], out=noise[j])
                if len(self.sh_freqs):
                    xi_sh[j] = _draw_plane_waves(self._generators[i], self._sh_amp)
            xi = _hermitian(torch.view_as_complex(noise) * self._scale, self._self_paired)
            part = slice(start, stop)
            # psi_(t+1) = alpha psi_t + sqrt(1 - alpha^2) xi_t
            self.spectrum[part] = self._alpha * self.spectrum[part] + self._beta * xi
            self.sh_coeffs[part] = self.alpha_sh * self.sh_coeffs[part] + self._beta_sh * xi_sh

        map_chunks(advance, len(self.seeds), self._chunk)

    def sample(self, x0, y0, n_out):
        """Every screen's ``n_out x n_out`` window at sub-pixel positions, at the present frame.

        Parameters
        ----------
        x0, y0 : array_like of float, shape (n_screens,)
            Position of each window's first pixel in pixels (any real value; wraps).
        n_out : int
            Window side in pixels, at most ``n``.

        Returns
        -------
        numpy.ndarray, shape (n_screens, n_out, n_out), float32
            Phase in rad at 500 nm; axis 1 is y, axis 2 is x.
        """
        n, ps = self.n, self.pixel_scale
        if not 1 <= n_out <= n:
            raise ValueError(f"n_out = {n_out} must be in [1, n = {n}]")
        x0 = np.asarray(x0, dtype=float)
        y0 = np.asarray(y0, dtype=float)
        out = np.empty((len(self.seeds), n_out, n_out), np.float32)
        kx = np.arange(self.spectrum.shape[2])
        ky = np.round(scipy.fft.fftfreq(n) * n)
        coords = np.arange(n_out) * ps
        e_y = torch.from_numpy(np.exp(2j * np.pi * self._sh_fy[None, :] * coords[:, None]).astype(np.complex64))
        e_x = torch.from_numpy(np.exp(2j * np.pi * self._sh_fx[:, None] * coords[None, :]).astype(np.complex64))

        def windows(start, stop):
            part = slice(start, stop)
            # s(x + x0) has the spectrum h(k) exp(2 pi i k.x0 / n); the phases modulo 1 cycle in float64
            shift_x = torch.from_numpy(np.exp(2j * np.pi * ((np.outer(x0[part], kx) / n) % 1.0)).astype(np.complex64))
            shift_y = torch.from_numpy(np.exp(2j * np.pi * ((np.outer(y0[part], ky) / n) % 1.0)).astype(np.complex64))
            h = self.spectrum[part] * shift_y[:, :, None] * shift_x[:, None, :]
            window = torch.fft.irfft2(h, s=(n, n))[:, :n_out, :n_out]
            if len(self.sh_freqs):
                # Re sum_k c_k exp(2 pi i (fx (x + x0) + fy (y + y0))) = Re[E_y G E_x], G on the fx, fy grid
                c = self.sh_coeffs[part] * np.exp(2j * np.pi * ps * (np.outer(x0[part], self.sh_freqs[:, 0])
                                                                      + np.outer(y0[part], self.sh_freqs[:, 1])))
                grid = np.zeros((stop - start, len(self._sh_fy), len(self._sh_fx)), np.complex64)
                grid[:, self._sh_iy, self._sh_ix] = c
                window = window + (e_y @ torch.from_numpy(grid) @ e_x).real
            out[part] = window.numpy()

        map_chunks(windows, len(self.seeds), self._chunk)
        return out


#: Degree of the B-spline that interpolates the periodic screens (odd).
_SPLINE_DEGREE = 5


def _bspline(x, degree=_SPLINE_DEGREE):
    """Centred B-spline of odd ``degree`` at x, by the truncated-power formula."""
    x = np.asarray(x, dtype=float)
    half = (degree + 1) / 2
    total = np.zeros_like(x)
    for k in range(degree + 2):
        total += (-1) ** k * math.comb(degree + 1, k) * np.maximum(x + half - k, 0.0) ** degree
    return total / math.factorial(degree)


def _spline_weights(u):
    """B-spline weights of the taps ``-(d-1)/2 .. (d+1)/2`` at fractions u in [0, 1), shape (m, d+1)."""
    taps = np.arange(-(_SPLINE_DEGREE - 1) // 2, (_SPLINE_DEGREE + 1) // 2 + 1)
    return _bspline(np.asarray(u)[:, None] - taps[None, :]).astype(np.float32)


def _spline_prefilter(n):
    """DFT of the B-spline sampled at the integers, along one axis of n points."""
    k = np.arange(1, (_SPLINE_DEGREE + 1) // 2)
    omega = 2.0 * np.pi * np.fft.fftfreq(n)
    return _bspline(0.0) + 2.0 * np.sum(_bspline(k)[:, None] * np.cos(k[:, None] * omega[None, :]), axis=0)


#: Windows per internal batch of :meth:`PeriodicScreens.sample` (in cache).
_CHUNK_WINDOWS = 16


def phase_screen(n, pixel_scale, r0, L0, seed=None, subharmonics=True):
    """One von Karman phase screen by FFT with subharmonics.

    The core of the method, shown in the frozen-flow chapter::

        f = hypot(fx, fy)                               # cycles per m
        c = (randn + 1j randn) * sqrt(psd(f)) * df      # complex Fourier amplitudes
        phase = real(ifft2(c)) * n**2                   # + subharmonics

    Parameters
    ----------
    n : int
        Side in pixels.
    pixel_scale : float
        Pixel size in m.
    r0, L0 : float
        Fried parameter (m, at 500 nm) and outer scale (m).
    seed : int or numpy.random.Generator, optional
        Seed for ``numpy.random.default_rng``.
    subharmonics : bool, optional
        Add the Lane et al. subharmonics (default True).

    Returns
    -------
    numpy.ndarray, shape (n, n)
        Phase in rad at 500 nm, mean removed.
    """
    rng = np.random.default_rng(seed)
    screens = PeriodicScreens(1, n, pixel_scale, r0, L0, rng, subharmonics)
    phase = screens.sample(np.zeros(1, int), np.zeros(1), np.zeros(1), n)[0].astype(float)
    return phase - phase.mean()


@dataclass(frozen=True)
class LayerProfile:
    """A turbulence profile: layers with Cn2 fractions and winds.

    Parameters
    ----------
    r0 : float
        Integrated Fried parameter in m at 500 nm.
    L0 : float
        Outer scale in m.
    fractions : tuple of float
        Cn2 fraction of each layer; must sum to 1.
    wind_speeds : tuple of float
        Wind speed of each layer in m/s.
    wind_directions : tuple of float
        Direction each layer moves towards, in degrees (0 = +x, 90 = +y).
    altitudes : tuple of float, optional
        Layer altitudes in m (informative for an on-axis NGS).
    boiling : float or tuple of float, optional
        Boiling rate of each layer (a single value for every layer): the autoregressive
        coefficient ``alpha`` per frame, in (0, 1], of every Fourier mode in the frame
        moving with the wind (:class:`BoilingScreens`); 1 is frozen flow on the evolving
        screen. While ``boiling`` and ``boiling_time`` are both None (the default),
        :func:`phase_frames` makes frozen flow with :class:`PeriodicScreens`, the same
        phase on the same seed as before boiling existed.
    boiling_time : float or tuple of float, optional
        Boiling time of each layer's outer-scale mode in s (> 0), the mode-dependent part
        of :func:`boiling_coefficient` (smaller eddies boil faster, as ``|f|^(-2/3)``); with
        ``boiling`` too, the coefficients multiply.
    """

    r0: float = 0.16
    L0: float = 25.0
    fractions: tuple = (1.0,)
    wind_speeds: tuple = (15.0,)
    wind_directions: tuple = (0.0,)
    altitudes: tuple = (0.0,)
    boiling: tuple | None = None
    boiling_time: tuple | None = None

    def __post_init__(self):
        check_positive("r0", self.r0, "m")
        check_positive("L0", self.L0, "m")
        for name in ("fractions", "wind_speeds", "wind_directions", "altitudes"):
            object.__setattr__(self, name, tuple(float(v) for v in np.atleast_1d(getattr(self, name))))
        n = len(self.fractions)
        for name in ("wind_speeds", "wind_directions", "altitudes"):
            if len(getattr(self, name)) != n:
                raise ValueError(f"{name} has {len(getattr(self, name))} entries but fractions has {n}; "
                                 "give one value per layer")
        for i, frac in enumerate(self.fractions):
            check_range(f"fractions[{i}]", frac, 0.0, 1.0, low_inclusive=False)
        if abs(sum(self.fractions) - 1.0) > 1e-3:
            raise ValueError(f"fractions sum to {sum(self.fractions):.6f}; they must sum to 1 "
                             "(within 1e-3)")
        for i, v in enumerate(self.wind_speeds):
            check_range(f"wind_speeds[{i}]", v, 0.0, 1e3, unit="m/s")
        for i, d in enumerate(self.wind_directions):
            check_range(f"wind_directions[{i}]", d, -1e6, 1e6, unit="deg")
        for name, high, unit in (("boiling", 1.0, ""), ("boiling_time", math.inf, "s")):
            value = getattr(self, name)
            if value is None:
                continue
            values = np.atleast_1d(np.asarray(value, dtype=object))
            if len(values) not in (1, n):
                raise ValueError(f"{name} has {len(values)} entries but fractions has {n}; "
                                 "give one value, or one per layer")
            values = tuple(check_range(f"{name}[{i}]", v, 0.0, high, low_inclusive=False, unit=unit)
                           for i, v in enumerate(np.broadcast_to(values, (n,))))
            object.__setattr__(self, name, values)

    @property
    def n_layers(self):
        """Number of layers."""
        return len(self.fractions)

    def layer_r0(self):
        """Fried parameter of each layer, ``r0 * fraction^(-3/5)``, in m."""
        return self.r0 * np.asarray(self.fractions) ** (-3.0 / 5.0)

    @property
    def boils(self):
        """Whether any layer boils (``boiling`` or ``boiling_time`` set)."""
        return self.boiling is not None or self.boiling_time is not None

    def effective_wind_speed(self):
        """The ``V_5/3`` wind, ``(sum f_i v_i^(5/3))^(3/5)``, in m/s."""
        f, v = np.asarray(self.fractions), np.asarray(self.wind_speeds)
        return float(np.sum(f * v ** (5.0 / 3.0)) ** (3.0 / 5.0))


def single_layer(r0=0.16, L0=25.0, wind_speed=15.0, wind_direction=0.0, boiling=None):
    """One frozen-flow ground layer (the paper's training atmosphere); ``boiling`` as for :class:`LayerProfile`."""
    return LayerProfile(r0, L0, (1.0,), (wind_speed,), (wind_direction,), (0.0,), boiling=boiling)


def four_layer_profile(same_direction=False, r0=0.157, L0=25.0):
    """The paper's four-layer test profile (Table 4).

    Parameters
    ----------
    same_direction : bool
        All layers along 0 deg (the paper's second case) instead of 0, 330, 135, 240 deg.
    r0, L0 : float
        Fried parameter and outer scale in m (0.157 and 25).
    """
    directions = (0.0, 0.0, 0.0, 0.0) if same_direction else (0.0, 330.0, 135.0, 240.0)
    return LayerProfile(r0, L0, (0.65, 0.15, 0.10, 0.10), (7.6, 9.5, 11.4, 15.2), directions,
                        (0.0, 4000.0, 10000.0, 15500.0))


def eso35_profile(r0=0.157, L0=25.0, wind_scale=1.052, wind_directions=None, seed=None):
    """The ESO 35-layer median profile (Sarazin et al. 2013), from ``data/``.

    Parameters
    ----------
    r0, L0 : float
        Fried parameter and outer scale in m (0.157 and 25).
    wind_scale : float
        Factor applied to the tabulated winds; 1.052 gives the effective
        ``V_5/3`` = 9.21 m/s that the paper quotes.
    wind_directions : sequence of float, optional
        Directions in deg; by default a random integer in [0, 360) per layer drawn from
        ``seed``, as in the paper.
    seed : int, optional
        Seed for the random directions.
    """
    with resources.files("aobook.data").joinpath("eso35-median-profile.csv").open() as fh:
        rows = list(csv.DictReader(line for line in fh if not line.startswith("#")))
    altitudes = tuple(float(r["altitude_m"]) for r in rows)
    fractions = np.array([float(r["fraction"]) for r in rows])
    speeds = tuple(wind_scale * float(r["wind_speed_mps"]) for r in rows)
    if wind_directions is None:
        wind_directions = np.random.default_rng(seed).integers(0, 360, len(rows)).astype(float)
    return LayerProfile(r0, L0, tuple(fractions / fractions.sum()), speeds, tuple(wind_directions),
                        altitudes)


def wind_schedule(n_frames, values, switch_every=10, start_frame=20):
    """A per-frame wind quantity that switches value every ``switch_every`` frames.

    Parameters
    ----------
    n_frames : int
        Sequence length.
    values : sequence of float
        The values taken in turn; ``values[0]`` holds until ``start_frame``.
    switch_every : int
        Frames between switches (10 in the paper).
    start_frame : int
        First frame of the first switch (20 in the paper).

    Returns
    -------
    numpy.ndarray, shape (n_frames,)
        The quantity at each frame, e.g. wind speed in m/s or direction in deg.
    """
    values = np.asarray(values, dtype=float)
    frames = np.arange(n_frames)
    step = np.where(frames < start_frame, 0, 1 + (frames - start_frame) // switch_every)
    return values[np.minimum(step, len(values) - 1)]


def _broadcast_wind(value, default, n_sequences, n_frames, n_layers, name):
    """Wind quantity as an array of shape (n_sequences, n_frames, n_layers)."""
    if value is None:
        arr = np.asarray(default, dtype=float)[None, None, :]
    else:
        arr = np.asarray(value, dtype=float)
        # a scalar for all; (n_sequences,) per sequence; (n_sequences, n_frames) per frame
        if arr.ndim == 1:
            arr = arr[:, None, None]
        elif arr.ndim == 2:
            arr = arr[:, :, None]
    try:
        return np.broadcast_to(arr, (n_sequences, n_frames, n_layers))
    except ValueError:
        raise ValueError(f"{name} of shape {np.shape(value)} does not broadcast to (n_sequences, n_frames, "
                         f"n_layers) = ({n_sequences}, {n_frames}, {n_layers})") from None


def phase_frames(profile, config, n_sequences, n_frames, seed=None, wind_speed=None,
                 wind_direction=None, max_screen_size=2048):
    """Frozen-flow (or boiling) phase over the pupil grid for a batch of sequences.

    Each sequence gets independent screens, one per layer, translated by
    ``wind_speed / frame_rate`` per frame along ``wind_direction``. With a per-frame wind,
    each layer moves on from where it is: the displacement is the running sum of the
    per-frame steps. A profile that boils (``profile.boiling`` or ``boiling_time``) gets
    a :class:`BoilingScreens` per layer instead, the same size and seeded the same way,
    whose modes also evolve from frame to frame; one whose boiling is None is frozen flow
    with :class:`PeriodicScreens` exactly as it always was.

    Parameters
    ----------
    profile : LayerProfile
        The layers (r0, L0, fractions, winds).
    config : aobook.config.SystemConfig
        Gives the pupil grid (``n_pupil``, ``pixel_scale`` in m), the ``frame_rate`` in Hz
        and the subaperture size that bounds the step per frame.
    n_sequences, n_frames : int
        Batch size and sequence length.
    seed : int or numpy.random.Generator, optional
        Seed for ``numpy.random.default_rng``.
    wind_speed, wind_direction : array_like, optional
        Override the profile's winds, in m/s and deg; broadcastable to
        ``(n_sequences, n_frames, n_layers)``: a scalar, one value per sequence
        ``(n_sequences,)``, per sequence and frame ``(n_sequences, n_frames)``, or the
        full shape. The value at frame t moves the layer from frame t to t+1.
    max_screen_size : int, optional
        Largest periodic screen side in pixels; longer runs wrap around it.

    Returns
    -------
    numpy.ndarray, shape (n_sequences, n_frames, n_pupil, n_pupil), float32
        Phase in rad at 500 nm.
    """
    pixel_scale, n_pupil, frame_rate = config.pixel_scale, config.n_pupil, config.frame_rate
    if n_sequences < 1 or n_frames < 1:
        raise ValueError(f"n_sequences = {n_sequences} and n_frames = {n_frames} must be >= 1")
    rng = np.random.default_rng(seed)
    n_layers = profile.n_layers
    speed = _broadcast_wind(wind_speed, profile.wind_speeds, n_sequences, n_frames, n_layers, "wind_speed")
    direction = _broadcast_wind(wind_direction, profile.wind_directions, n_sequences, n_frames,
                                n_layers, "wind_direction")
    if not np.all(np.isfinite(speed)) or np.any(speed < 0):
        raise ValueError("wind_speed must be finite and >= 0 m/s")
    if not np.all(np.isfinite(direction)):
        raise ValueError("wind_direction must be finite (deg)")
    step = speed / frame_rate / pixel_scale  # pixels per frame
    subap_pixels = config.n_pix_subap
    if step.max() > subap_pixels:
        raise ValueError(
            f"wind_speed up to {speed.max():.3g} m/s moves the screen {step.max():.3g} pixels per frame "
            f"at frame_rate = {frame_rate:g} Hz, more than one subaperture ({subap_pixels:g} pixels); "
            f"allowed: wind_speed <= {subap_pixels * pixel_scale * frame_rate:.3g} m/s")
    theta = np.deg2rad(direction)
    # displacement before frame t: sum of the steps of frames 0..t-1
    dx = np.concatenate([np.zeros((n_sequences, 1, n_layers)),
                         np.cumsum(step * np.cos(theta), axis=1)[:, :-1]], axis=1)
    dy = np.concatenate([np.zeros((n_sequences, 1, n_layers)),
                         np.cumsum(step * np.sin(theta), axis=1)[:, :-1]], axis=1)
    # each layer's screen is as large as its own travel needs (slow layers get small ones)
    extent = np.maximum(np.ptp(dx, axis=1).max(axis=0), np.ptp(dy, axis=1).max(axis=0))   # (n_layers,)
    out = np.empty((n_sequences, n_frames, n_pupil, n_pupil), np.float32)
    seq_index = np.repeat(np.arange(n_sequences), n_frames)
    for layer, layer_r0 in enumerate(profile.layer_r0()):
        n_screen = scipy.fft.next_fast_len(int(max(2 * n_pupil, n_pupil + 4 + math.ceil(extent[layer]))))
        n_screen = min(n_screen, max_screen_size)
        if profile.boils:
            alpha = 1.0 if profile.boiling is None else profile.boiling[layer]
            boiling_time = None if profile.boiling_time is None else profile.boiling_time[layer]
            screens = BoilingScreens(n_sequences, n_screen, pixel_scale, layer_r0, profile.L0, rng, frame_rate,
                                     alpha, boiling_time)
        else:
            screens = PeriodicScreens(n_sequences, n_screen, pixel_scale, layer_r0, profile.L0, rng)
        start = rng.uniform(0, n_screen, size=(n_sequences, 2))
        # the pupil sees the screen at x - displacement: the layer moves along +direction
        x0 = start[:, None, 0] - dx[:, :, layer]
        y0 = start[:, None, 1] - dy[:, :, layer]
        if profile.boils:
            for t in range(n_frames):
                if t:
                    screens.step()
                window = screens.sample(x0[:, t], y0[:, t], n_pupil)
                if layer:
                    out[:, t] += window
                else:
                    out[:, t] = window
        else:
            screens.sample(seq_index, x0.ravel(), y0.ravel(), n_pupil, out=out.reshape(-1, n_pupil, n_pupil),
                           add=layer > 0)
    return out
