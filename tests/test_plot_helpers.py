"""The figure helpers of the frozen-flow and shack-hartmann chapters (aobook.plotting)."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

from aobook import plotting, wfs  # noqa: E402
from aobook.config import SystemConfig  # noqa: E402


def test_compare_draws_lines_points_and_reference_lines():
    fig, ax = plt.subplots()
    x = np.linspace(1, 10, 5)
    plotting.compare(ax, "r [m]", "D [rad^2]", lines={"theory": (x, x**2)},
                     points={"measured": (x, x**2, 0.1 * x), "other": (x, x)},
                     vlines={"n/4": 4.0}, xscale="log", yscale="log")
    labels = [t.get_text() for t in ax.get_legend().get_texts()]
    assert labels == ["theory", "n/4", "measured", "other"]
    assert ax.get_xlabel() == "r [m]" and ax.get_xscale() == "log"
    # lines take the first palette colours, points the next ones
    assert ax.lines[0].get_color() == list(plotting.LOOP_COLORS.values())[0]
    plt.close(fig)


def test_compare_refuses_malformed_points():
    fig, ax = plt.subplots()
    with pytest.raises(ValueError, match="yerr"):
        plotting.compare(ax, "x", "y", points={"bad": ([1], [2], [3], [4])})
    plt.close(fig)


def test_spot_mosaic_places_each_subaperture_in_the_lenslet_layout():
    sh = wfs.ShackHartmann(SystemConfig())
    images = np.arange(sh.n_subaps, dtype=float)[:, None, None] * np.ones((1, 16, 16))
    fig, ax = plt.subplots()
    im = plotting.spot_mosaic(ax, images, sh.active, "test", gap=1)
    mosaic = im.get_array()
    rows, cols = np.nonzero(sh.active)
    for k in (0, 17, sh.n_subaps - 1):
        i, j = rows[k], cols[k]
        assert np.all(mosaic[i * 17:i * 17 + 16, j * 17:j * 17 + 16] == k)
    assert np.ma.is_masked(mosaic[0, 0]) or np.isnan(mosaic[0, 0])      # corner: inactive
    with pytest.raises(ValueError, match="active subaperture"):
        plotting.spot_mosaic(ax, images[:-1], sh.active, "test")
    plt.close(fig)


def test_subaperture_grid_outlines_every_subaperture():
    config = SystemConfig()
    illum = wfs.subaperture_illumination(config)
    fig, ax = plt.subplots()
    plotting.subaperture_grid(ax, wfs.pupil_mask(config), illum, illum >= 0.5, config.telescope_diameter)
    assert len(ax.patches) == 49 and len(ax.texts) == 49
    assert ax.get_xlabel() == "x [m]"
    plt.close(fig)


def test_summary_curve_draws_a_stored_loop_with_its_band():
    fig, ax = plt.subplots()
    loop = {"per_frame_mean_nm": [None, 150.0, 149.0], "per_frame_sem_nm": [None, 1.0, 0.5]}
    line = plotting.summary_curve(ax, np.arange(3), loop, **plotting.loop_style("delayed"))
    assert np.isnan(line.get_ydata()[0]) and list(line.get_ydata()[1:]) == [150.0, 149.0]
    assert line.get_label() == "delayed" and len(ax.collections) == 1
    with pytest.raises(ValueError, match="expected 4"):
        plotting.summary_curve(ax, np.arange(4), loop)
    plt.close(fig)


def test_psf_image_shows_the_field_in_lambda_over_d_on_a_log_scale_with_the_wind():
    from matplotlib.colors import LogNorm

    from aobook import science

    flat = science.psf(np.zeros((1, 112, 112)), SystemConfig(), oversampling=2)
    fig, ax = plt.subplots()
    im = plotting.psf_image(ax, flat, "flat", field=5.0, vmin=1e-4, vmax=1.0, wind_direction=90.0)
    # pixels of 1/2 lambda/D: the 21 centres from -5 to 5, the extent out to their edges
    assert im.get_array().shape == (21, 21)
    assert np.allclose(im.get_extent(), (-5.25, 5.25, -5.25, 5.25))
    assert isinstance(im.norm, LogNorm) and (im.norm.vmin, im.norm.vmax) == (1e-4, 1.0)
    assert im.get_array().max() == pytest.approx(1.0) and im.get_array().min() >= 1e-4   # dark rings clipped
    (arrow,) = [t for t in ax.texts if isinstance(t, matplotlib.text.Annotation)]
    assert ax.get_xlabel() == "x [lambda/D]" and [t.get_text() for t in ax.texts if t is not arrow] == ["wind"]
    (x0, y0), (x1, y1) = arrow.xyann, arrow.xy
    assert x1 == pytest.approx(x0) and y1 > y0                      # 90 deg: the arrow points along +y
    with pytest.raises(ValueError, match="vmin"):
        plotting.psf_image(ax, flat, "flat", vmin=1.0, vmax=1e-3)
    # the ratio to a reference: a PSF twice as bright is 2 everywhere, on the linear 0-2 scale
    brighter = science.PSF(2 * flat.image, flat.oversampling, flat.wavelength, flat.diameter, 1, 0.0)
    ratio = plotting.psf_image(ax, brighter, "ratio", field=5.0, reference=flat, control_radius=3.5)
    assert np.allclose(ratio.get_array(), 2.0) and (ratio.norm.vmin, ratio.norm.vmax) == (0.0, 2.0)
    assert ax.patches[-1].get_radius() == 3.5
    coarse = science.psf(np.zeros((1, 112, 112)), SystemConfig(), oversampling=3)
    with pytest.raises(ValueError, match="grid"):
        plotting.psf_image(ax, flat, "ratio", reference=coarse)
    with pytest.raises(ValueError, match="field"):
        plotting.psf_image(ax, flat, "flat", field=0.0)
    plt.close(fig)
