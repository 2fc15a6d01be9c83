"""The simulator's fused CPU kernels against distributions and their tensor versions."""

import numpy as np
import pytest
import scipy.stats
import torch

from aobook import _kernels
from aobook import atmosphere as at
from aobook import wfs as W
from aobook.config import SystemConfig


def _detect(expected, read_noise, seed):
    """Counts from the CPU detector (the fused kernel) for these expected photo-electrons."""
    sh = W.ShackHartmann(SystemConfig().replace(read_noise=read_noise))
    return sh.detect(torch.as_tensor(expected, dtype=torch.float32), torch.Generator().manual_seed(seed)).numpy()


@pytest.mark.parametrize("mean", [0.02, 0.7, 4.0, 11.99, 12.0, 40.0, 300.0])
def test_poisson_counts_follow_the_poisson_distribution(mean):
    """200,000 draws on each side of the inversion / PTRS switch at a mean of 12.

    Chi-square over the bins expecting at least 20 counts, with a p-value above 1e-3;
    mean and variance within 4 standard errors.
    """
    n = 200_000
    counts = _detect(np.full(n, mean), 0.0, seed=int(mean * 100))
    assert np.array_equal(counts, np.round(counts)) and counts.min() >= 0
    k = np.arange(int(mean + 10 * np.sqrt(mean) + 10))
    expected = n * scipy.stats.poisson.pmf(k, mean)
    observed = np.bincount(counts.astype(int), minlength=len(k))[:len(k)]
    keep = expected >= 20
    chi2 = np.sum((observed[keep] - expected[keep]) ** 2 / expected[keep])
    assert scipy.stats.chi2.sf(chi2, keep.sum() - 1) > 1e-3, (chi2, keep.sum())
    assert abs(counts.mean() - mean) < 4 * np.sqrt(mean / n)
    assert abs(counts.var() / mean - 1) < 4 * np.sqrt(2 / n) + 4 / np.sqrt(n * mean)


def test_read_noise_is_gaussian_with_its_rms():
    out = _detect(np.zeros(100_000), 1.7, seed=1)
    assert out.std() == pytest.approx(1.7, rel=0.01)
    assert abs(scipy.stats.skew(out)) < 0.03 and abs(scipy.stats.kurtosis(out)) < 0.06


def test_same_seed_same_counts_and_the_tensor_version_agrees_in_distribution():
    sh = W.ShackHartmann(SystemConfig())
    full = int(np.argmax(sh.illumination))
    spots = sh.spots(np.zeros((1, sh.config.n_pupil, sh.config.n_pupil)))[:, full].expand(8000, -1, -1).contiguous()
    a = sh.detect(spots, torch.Generator().manual_seed(5))
    assert torch.equal(a, sh.detect(spots, torch.Generator().manual_seed(5)))
    b = W._detect_tensors(spots, sh.config.read_noise, torch.Generator().manual_seed(5))
    flux_a, flux_b = a.sum(dim=(-2, -1)).double(), b.sum(dim=(-2, -1)).double()
    assert flux_a.mean().item() == pytest.approx(flux_b.mean().item(), rel=0.005)
    assert flux_a.var().item() == pytest.approx(flux_b.var().item(), rel=0.07)  # 1.6% per estimate
    pixel_var_a, pixel_var_b = a.double().var(dim=0), b.double().var(dim=0)
    assert torch.allclose(pixel_var_a, pixel_var_b, rtol=0.1, atol=0.05)


def test_fused_tcog_equals_the_tensor_version():
    rng = np.random.default_rng(0)
    images = torch.from_numpy((rng.poisson(30 * rng.random((500, 16, 16)) ** 4) + rng.normal(size=(500, 16, 16)))
                              .astype(np.float32))
    sh = W.ShackHartmann(SystemConfig())
    fused = np.empty((500, 2), np.float32)
    _kernels.thresholded_cog(images.view(500, -1).numpy(), 0.1, sh._coord_x, sh._coord_y, fused)
    assert np.allclose(fused, W.thresholded_cog(images, 0.1).numpy(), atol=2e-5)


def test_fused_binning_equals_the_tensor_version():
    focal = torch.randn(40, 96, 48, generator=torch.Generator().manual_seed(0))
    fused, tensors = torch.empty(40, 16, 16), torch.empty(40, 16, 16)
    W._bin_intensity(focal, 3, fused)
    W._bin_intensity_tensors(focal, 3, tensors)
    assert torch.allclose(fused, tensors, rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("n, n_out", [(32, 20), (32, 40)])
def test_spline_windows_equal_the_b_spline_sum(n, n_out):
    """Windows at fractional offsets, wrapping around the screen (once or more), against
    sum_ij w_y[i] w_x[j] c[(r + i + y) % n, (c + j + x) % n] in float64."""
    screens = at.PeriodicScreens(2, n, 0.0375, 0.16, 25.0, np.random.default_rng(3), subharmonics=False)
    x0 = np.array([0.0, 3.25, n - 1.6, -7.9])
    y0 = np.array([0.5, n - 0.3, 11.1, 2 * n + 0.7])
    idx = np.array([0, 1, 0, 1])
    windows = screens.sample(idx, x0, y0, n_out).astype(float)
    coeffs = screens._spline.astype(float)
    taps = np.arange(-2, 4)
    for w in range(len(idx)):
        ix, iy = int(np.floor(x0[w])), int(np.floor(y0[w]))
        wx, wy = at._spline_weights(np.array([x0[w] - ix]))[0], at._spline_weights(np.array([y0[w] - iy]))[0]
        rows = (iy + taps[:, None] + np.arange(n_out)[None, :]) % n  # (taps, n_out)
        cols = (ix + taps[:, None] + np.arange(n_out)[None, :]) % n
        direct = np.einsum("i,j,iyjx->yx", wy, wx, coeffs[idx[w]][rows[:, :, None, None], cols[None, None]])
        assert np.allclose(windows[w], direct, atol=1e-4 * np.abs(direct).max()), w
