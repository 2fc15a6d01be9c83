"""The book's single plot style and the small figure helpers its chapters share.

Every chapter figure goes through this module, so that sizes, colours, units and axis
labels agree across the book (as ``d2l.plot`` and the Kalman book's ``book_plots`` do).
Chapters call :func:`set_style` once, through :func:`aobook.book.setup_chapter`, and set
no rcParams of their own.

This is a top layer of :mod:`aobook`: no physics module imports it. It imports
matplotlib lazily inside the functions, so ``import aobook.plotting`` stays cheap.

The three correction loops of Liu et al. (MNRAS 2020) always have the same colour and
line style: zero-delay (the latency-free reference), delayed (one or more frames of
latency) and predictive (the delayed loop fed with predicted slopes). The palette is
Okabe & Ito's colour-blind-safe one.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "LOOP_COLORS",
    "LOOP_LABELS",
    "LOOP_LINESTYLES",
    "STYLE",
    "actuator_map",
    "compare",
    "image",
    "loop_color",
    "loop_style",
    "matrix_image",
    "psf_image",
    "pupil_image",
    "set_style",
    "spot_mosaic",
    "subaperture_grid",
    "summary_curve",
    "training_curves",
    "wfe_time_series",
]

#: Colour of each correction loop (Okabe-Ito palette). ``linear`` is for the linear
#: predictors of the early chapters, ``two-step`` for the LSTM applied twice,
#: ``generalist`` for the network trained across conditions (``generalist-relative`` with
#: the relative loss), the last three for the filters the telemetry study fits on a run's
#: own slopes; each baseline of :data:`aobook.baselines.BASELINES` has its own style there.
LOOP_COLORS = {
    "zero-delay": "#0072B2",   # blue
    "delayed": "#D55E00",      # vermillion
    "predictive": "#009E73",   # bluish green
    "linear": "#CC79A7",       # reddish purple
    "two-step": "#E69F00",     # orange
    "generalist": "#E69F00",   # orange too: no figure shows both
    "generalist-relative": "#882255",  # wine (Tol): the generalist trained with the relative loss
    "open-loop": "#7F7F7F",    # grey: the uncorrected phase
    "telemetry-lmmse": "#AA4499",  # purple (Tol)
    "sliding-lmmse": "#44AA99",    # teal (Tol)
    "rls": "#332288",              # indigo (Tol)
}

#: Line style of each loop, so that the figures also read in grey scale.
LOOP_LINESTYLES = {
    "zero-delay": "-",
    "delayed": "--",
    "predictive": "-",
    "linear": "-.",
    "two-step": ":",
    "generalist": "-",
    "generalist-relative": "-.",
    "open-loop": "-",
    "telemetry-lmmse": "-",
    "sliding-lmmse": "-.",
    "rls": "--",
}

#: Legend label of each loop.
LOOP_LABELS = {
    "zero-delay": "zero-delay",
    "delayed": "delayed",
    "predictive": "predictive (LSTM)",
    "linear": "predictive (linear)",
    "two-step": "two-step LSTM",
    "generalist": "LSTM generalist",
    "generalist-relative": "LSTM generalist, relative loss",
    "open-loop": "uncorrected",
    "telemetry-lmmse": "LMMSE on the run's first T s",
    "sliding-lmmse": "LMMSE on a sliding window",
    "rls": "recursive least squares",
}


def _baseline_styles():
    """The plot style of every registered baseline, by normalised loop name.

    Read from :data:`aobook.baselines.BASELINES` when first asked (importing it loads
    the simulator, which ``import aobook.plotting`` does not need).
    """
    from aobook.baselines import BASELINES

    return {_loop_key(name): dict(baseline.style) for name, baseline in BASELINES.items() if baseline.style}


def _palette():
    """The colour cycle: the loops' colours, then the baselines', each once."""
    colours = list(LOOP_COLORS.values()) + [style["color"] for style in _baseline_styles().values()
                                            if "color" in style]
    return list(dict.fromkeys(colours))


#: The rcParams that :func:`set_style` applies: readable sizes, constrained layout,
#: the loop palette as the colour cycle, and a fixed save resolution.
STYLE = {
    "figure.figsize": (6.4, 4.0),
    "figure.dpi": 100,
    "figure.constrained_layout.use": True,
    "savefig.dpi": 150,
    "savefig.bbox": "tight",
    "font.size": 11,
    "axes.titlesize": 11,
    "axes.labelsize": 11,
    "legend.fontsize": 10,
    "xtick.labelsize": 10,
    "ytick.labelsize": 10,
    "axes.grid": True,
    "grid.alpha": 0.3,
    "axes.spines.top": False,
    "axes.spines.right": False,
    "lines.linewidth": 1.6,
    "image.cmap": "viridis",
    "image.origin": "lower",
    "image.interpolation": "nearest",
    "legend.frameon": False,
    # Deterministic files: the same data give byte-identical SVG/PDF output.
    "svg.hashsalt": "aobook",
}


#: Line style of a delayed loop by its latency in frames (``"latency k"`` keys).
_LATENCY_LINESTYLES = {1: "--", 2: "-.", 3: ":"}


def _loop_key(name):
    """Normalise a loop name: ``"zero_delay"``, ``"Zero delay"`` -> ``"zero-delay"``."""
    return str(name).strip().lower().replace("_", "-").replace(" ", "-")


def _latency(name):
    """The latency k of an :func:`aobook.loop.simulate` key ``"latency k"``, else None."""
    parts = str(name).strip().lower().split()
    if len(parts) == 2 and parts[0] == "latency" and parts[1].isdigit():
        return int(parts[1])
    return None


def loop_color(name):
    """Return the colour of a correction loop.

    Parameters
    ----------
    name : str
        ``"zero-delay"``, ``"delayed"``, ``"predictive"``, ``"linear"``, ``"two-step"``,
        ``"open-loop"`` or the name of a baseline of :data:`aobook.baselines.BASELINES`;
        underscores and spaces are accepted for hyphens. The keys of
        :func:`aobook.loop.simulate` are understood too: ``"latency 0"`` is the
        zero-delay loop and ``"latency k"`` (k >= 1) a delayed one.

    Returns
    -------
    str
        A hex colour.

    Raises
    ------
    KeyError
        For an unknown loop name; the message lists the known ones.
    """
    k = _latency(name)
    if k is not None:
        return LOOP_COLORS["zero-delay" if k == 0 else "delayed"]
    key = _loop_key(name)
    if key in LOOP_COLORS:
        return LOOP_COLORS[key]
    baselines = _baseline_styles()
    if key not in baselines:
        raise KeyError(f"unknown loop {name!r}; known loops: {', '.join([*LOOP_COLORS, *baselines])} "
                       "or 'latency k'")
    return baselines[key]["color"]


def loop_style(name):
    """Return the matplotlib line keywords of a correction loop.

    Parameters
    ----------
    name : str
        A loop name, as for :func:`loop_color`. An unknown name gets the next colour
        of the cycle and the name itself as its label.

    Returns
    -------
    dict
        ``color``, ``linestyle`` and ``label``, ready for ``ax.plot(..., **style)``.
        ``"latency k"`` gets the delayed colour, a line style per k and the label
        ``"delayed (k frames)"``; ``"latency 0"`` is the zero-delay loop.
    """
    k = _latency(name)
    if k == 0:
        return loop_style("zero-delay")
    if k is not None:
        return {"color": LOOP_COLORS["delayed"], "linestyle": _LATENCY_LINESTYLES.get(k, ":"),
                "label": f"delayed ({k} frame{'s' if k > 1 else ''})"}
    key = _loop_key(name)
    if key in LOOP_COLORS:
        return {"color": LOOP_COLORS[key], "linestyle": LOOP_LINESTYLES[key], "label": LOOP_LABELS[key]}
    return dict(_baseline_styles().get(key, {"label": str(name)}))


def set_style():
    """Apply the book's plot style to matplotlib's rcParams.

    Call it once per chapter (``aobook.book.setup_chapter`` does). It imports
    ``matplotlib.pyplot`` first, so that a notebook's inline backend has set its own
    defaults before these are applied, and the style is not overwritten later.

    Returns
    -------
    dict
        The rcParams that were applied (:data:`STYLE`).
    """
    import matplotlib
    import matplotlib.pyplot  # noqa: F401  (activates the inline backend first)
    from cycler import cycler

    matplotlib.rcParams.update(STYLE)
    matplotlib.rcParams["axes.prop_cycle"] = cycler(color=_palette())
    return dict(STYLE)


def wfe_time_series(ax, frames, wfe, unit="nm", start=None, shade="sem", legend=True):
    """Plot RMS wavefront error against frame number, one line per correction loop.

    Parameters
    ----------
    ax : matplotlib.axes.Axes
        Axes to draw on.
    frames : array_like, shape (time,)
        Frame numbers (the x axis).
    wfe : dict of str to array_like
        Loop name (``"zero-delay"``, ``"delayed"``, ``"predictive"``, ..., or the
        ``"latency k"`` keys of :attr:`aobook.loop.SimulationResult.wfe`) to RMS WFE in
        ``unit``, either of shape (time,) or (sequences, time). For 2-D input the mean
        over sequences is drawn with a shaded band.
    unit : str, optional
        Unit of the WFE values, used in the axis label (``"nm"``).
    start : int, optional
        First frame of the averaging window (the frames before it are discarded as the
        predictor stabilises): drawn as a vertical dotted line.
    shade : {"sem", "std", None}, optional
        Band around the mean of 2-D input: standard error of the mean (as in the paper),
        standard deviation, or none.
    legend : bool, optional
        Draw the legend.

    Returns
    -------
    dict of str to float
        Each loop's mean WFE in ``unit`` over the frames from ``start`` on (all frames
        when ``start`` is None), so a chapter can quote the numbers it plots.
    """
    frames = np.asarray(frames)
    if shade not in ("sem", "std", None):
        raise ValueError(f"shade = {shade!r}; allowed: 'sem', 'std' or None")
    means = {}
    keep = slice(None) if start is None else frames >= start
    for name, values in wfe.items():
        values = np.asarray(values, dtype=float)
        if values.ndim not in (1, 2) or values.shape[-1] != frames.shape[0]:
            raise ValueError(f"wfe[{name!r}] has shape {values.shape}; expected "
                             f"({frames.shape[0]},) or (sequences, {frames.shape[0]})")
        style = loop_style(name)
        if values.ndim == 1:
            mean = values
            ax.plot(frames, mean, **style)
        else:
            mean = values.mean(axis=0)
            (line,) = ax.plot(frames, mean, **style)
            if shade is not None and values.shape[0] > 1:
                spread = values.std(axis=0, ddof=1)
                if shade == "sem":
                    spread = spread / np.sqrt(values.shape[0])
                ax.fill_between(frames, mean - spread, mean + spread,
                                color=line.get_color(), alpha=0.2, linewidth=0)
        means[name] = float(np.mean(mean[keep]))
    if start is not None:
        ax.axvline(start, color="0.5", linestyle=":", linewidth=1.0)
    ax.set_xlabel("frame")
    ax.set_ylabel(f"RMS WFE [{unit}]")
    if legend:
        ax.legend()
    return means


def image(ax, array, label, unit, extent=None, cmap=None, symmetric=False, colorbar=True,
          **kwargs):
    """Show a 2-D map (phase, DM surface, residual, spot image) with a labelled colour bar.

    Parameters
    ----------
    ax : matplotlib.axes.Axes
        Axes to draw on.
    array : array_like, shape (ny, nx)
        The map, in ``unit``. NaN (for example outside the pupil) is left blank.
    label : str
        Title of the panel, for example ``"phase at 500 nm"``.
    unit : str
        Unit of the values, shown on the colour bar, for example ``"rad"`` or ``"nm"``.
    extent : sequence of 4 floats, optional
        ``(left, right, bottom, top)`` in physical units (for example m across the
        pupil); without it the axes are in pixels.
    cmap : str, optional
        Colour map; the style's default (viridis) when None, ``"RdBu_r"`` when
        ``symmetric``.
    symmetric : bool, optional
        Centre the colour scale on zero (for signed quantities such as residuals).
    colorbar : bool, optional
        Draw the colour bar.
    **kwargs
        Passed to ``ax.imshow``.

    Returns
    -------
    matplotlib.image.AxesImage
        The image, for example to share one colour scale between panels.
    """
    array = np.asarray(array, dtype=float)
    if array.ndim != 2:
        raise ValueError(f"image() needs a 2-D array; got shape {array.shape}")
    if symmetric:
        finite = array[np.isfinite(array)]
        vmax = float(np.max(np.abs(finite))) if finite.size else 1.0
        kwargs.setdefault("vmin", -vmax)
        kwargs.setdefault("vmax", vmax)
        cmap = cmap or "RdBu_r"
    im = ax.imshow(array, extent=extent, cmap=cmap, **kwargs)
    ax.set_title(label)
    ax.grid(False)
    if extent is None:
        ax.set_xlabel("pixel")
        ax.set_ylabel("pixel")
    if colorbar:
        ax.figure.colorbar(im, ax=ax, label=unit)
    return im


#: Line styles and markers that :func:`compare` cycles through, so that its figures
#: also read in grey scale.
_COMPARE_LINESTYLES = ("-", "--", "-.", ":")
_COMPARE_MARKERS = ("o", "s", "^", "D", "v", "P")


def compare(ax, xlabel, ylabel, lines=None, points=None, vlines=None, styles=None,
            xscale="linear", yscale="linear", legend=True):
    """Theory as lines and simulation as markers, on one axes.

    The book's figure for "what we measured against what theory says": a structure
    function against von Karman, variances against Noll, a measured shift against
    ``v / f``, an SNR against its formula.

    Parameters
    ----------
    ax : matplotlib.axes.Axes
        Axes to draw on.
    xlabel, ylabel : str
        Axis labels with their unit in square brackets, for example
        ``"separation r [m]"`` and ``"D(r) [rad^2]"``.
    lines : dict of str to (array_like, array_like), optional
        Curves drawn as lines (theory, laws, references): label -> ``(x, y)``.
    points : dict of str to tuple, optional
        Measurements drawn as markers: label -> ``(x, y)`` or ``(x, y, yerr)`` with
        ``yerr`` the one-sigma error bar, in the units of ``y``.
    vlines : dict of str to float, optional
        Labelled vertical dotted reference lines at these x values, in the units of x
        (for example the lowest frequency of the FFT grid, or one detector pixel).
    styles : dict of str to dict, optional
        Matplotlib keywords for particular labels, overriding the defaults (for
        example ``{"1:1": {"color": "0.5"}}``).
    xscale, yscale : {"linear", "log"}, optional
        Axis scales.
    legend : bool or dict, optional
        Draw the legend; a dict is passed to ``ax.legend`` (for example
        ``{"loc": "upper left", "bbox_to_anchor": (1, 1)}``).

    Returns
    -------
    matplotlib.axes.Axes
        ``ax``.

    Notes
    -----
    Colours come from the book's palette in a fixed order: the lines take the first
    ones and the points the next, so that two panels drawn with the same number of
    lines give the same series the same colour. A label starting with ``_`` is left
    out of the legend (matplotlib's rule).
    """
    styles = styles or {}
    palette = _palette()
    lines, points = dict(lines or {}), dict(points or {})
    for k, (label, (x, y)) in enumerate(lines.items()):
        kw = {"linestyle": _COMPARE_LINESTYLES[k % len(_COMPARE_LINESTYLES)], "label": label,
              "color": palette[k % len(palette)]}
        kw.update(styles.get(label, {}))
        ax.plot(np.asarray(x, dtype=float), np.asarray(y, dtype=float), **kw)
    for k, (label, values) in enumerate(points.items()):
        if len(values) not in (2, 3):
            raise ValueError(f"points[{label!r}] must be (x, y) or (x, y, yerr); "
                             f"got {len(values)} arrays")
        x, y = np.asarray(values[0], dtype=float), np.asarray(values[1], dtype=float)
        yerr = None if len(values) == 2 else np.asarray(values[2], dtype=float)
        kw = {"marker": _COMPARE_MARKERS[k % len(_COMPARE_MARKERS)], "linestyle": "none",
              "markersize": 5, "capsize": 2, "label": label,
              "color": palette[(len(lines) + k) % len(palette)]}
        kw.update(styles.get(label, {}))
        ax.errorbar(x, y, yerr=yerr, **kw)
    for label, x in (vlines or {}).items():
        kw = {"color": "0.5", "linestyle": ":", "linewidth": 1.0, "label": label}
        kw.update(styles.get(label, {}))
        ax.axvline(float(x), **kw)
    ax.set_xscale(xscale)
    ax.set_yscale(yscale)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    if legend:
        ax.legend(**(legend if isinstance(legend, dict) else {}))
    return ax


def pupil_image(ax, array, label, unit, diameter, **kwargs):
    """Show a map over the pupil (or a phase screen) with its axes in metres.

    Parameters
    ----------
    ax : matplotlib.axes.Axes
        Axes to draw on.
    array : array_like, shape (n, n)
        The map in ``unit``; axis 0 is y, axis 1 is x, as everywhere in :mod:`aobook`.
    label, unit : str
        Panel title and colour-bar unit, as for :func:`image`.
    diameter : float
        Side of the map in m (the telescope diameter for a pupil map, ``n`` times the
        pixel scale for a screen); the axes run from ``-diameter / 2`` to
        ``diameter / 2``.
    **kwargs
        Passed to :func:`image` (``symmetric``, ``vmin``, ``vmax``, ``colorbar``, ...).

    Returns
    -------
    matplotlib.image.AxesImage
    """
    half = float(diameter) / 2
    im = image(ax, array, label, unit, extent=(-half, half, -half, half), **kwargs)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    return im


def psf_image(ax, psf, label, field=None, vmin=None, vmax=None, wind_direction=None, reference=None,
              control_radius=None, colorbar=True):
    """Show a long-exposure PSF on a log colour scale, or its ratio to another, in lambda/D.

    Parameters
    ----------
    ax : matplotlib.axes.Axes
        Axes to draw on.
    psf : aobook.science.PSF
        The image (in units of the diffraction-limited peak, so its colours are contrasts),
        with its ``offsets`` (lambda/D) and ``pixel_scale``; axis 0 is y, axis 1 is x.
    label : str
        Title of the panel, for example ``"zero-delay, S = 0.73"``.
    field : float, optional
        Half-width of the field shown (lambda/D), centred on the optical axis; the whole
        image when None.
    vmin, vmax : float, optional
        Colour range. For a PSF, the contrasts of the log scale (``0 < vmin < vmax``; the
        smallest and largest pixel of the field shown when None): give two panels the same
        range to compare them. For a ratio, the linear scale's ends (0 and 2 when None).
    wind_direction : float, optional
        Wind direction (deg, from +x towards +y, as :mod:`aobook.atmosphere`): drawn as an
        arrow labelled "wind" in the lower-left corner.
    reference : aobook.science.PSF, optional
        Another PSF on the same grid (a zero-delay loop's): the panel shows ``psf /
        reference`` pixel by pixel on a diverging linear scale, white at 1, where a loop's
        extra halo stands out from the Airy rings both images share.
    control_radius : float, optional
        Radius (lambda/D) of the DM's control region, ``D / (2 d)`` for actuators ``d``
        apart: drawn as a dotted circle.
    colorbar : bool, optional
        Draw the colour bar.

    Returns
    -------
    matplotlib.image.AxesImage
        The image, for example to draw one colour bar for several panels.

    Raises
    ------
    ValueError
        For a ``field`` that is not > 0, a ``reference`` on another grid, or a colour range
        that is not ``vmin < vmax`` (with ``0 < vmin`` for a PSF).
    """
    import matplotlib.pyplot as plt
    from matplotlib.colors import LogNorm

    offsets = np.asarray(psf.offsets, dtype=float)
    half_pixel = psf.pixel_scale / 2
    if field is None:
        field = float(offsets[-1]) + half_pixel
    field = float(field)
    if not np.isfinite(field) or field <= 0:
        raise ValueError(f"field = {field!r} lambda/D must be finite and > 0")
    keep = np.ix_(np.abs(offsets) <= field, np.abs(offsets) <= field)
    lo, hi = offsets[np.abs(offsets) <= field][[0, -1]] + np.array([-half_pixel, half_pixel])
    array = np.asarray(psf.image, dtype=float)
    if reference is None:
        array = array[keep]
        vmin = float(np.min(array[array > 0])) if vmin is None else float(vmin)
        vmax = float(np.max(array)) if vmax is None else float(vmax)
        if not 0 < vmin < vmax:
            raise ValueError(f"the colour range vmin = {vmin!r}, vmax = {vmax!r} must have 0 < vmin < vmax")
        im = image(ax, np.maximum(array, vmin), label, "contrast (PSF / diffraction-limited peak)",
                   extent=(lo, hi, lo, hi), colorbar=colorbar, norm=LogNorm(vmin=vmin, vmax=vmax))
        marks = "white"
    else:
        if np.shape(reference.image) != array.shape or reference.pixel_scale != psf.pixel_scale:
            raise ValueError(f"the reference PSF's grid ({np.shape(reference.image)}, {reference.pixel_scale} "
                             f"lambda/D) is not the PSF's ({array.shape}, {psf.pixel_scale} lambda/D)")
        vmin, vmax = 0.0 if vmin is None else float(vmin), 2.0 if vmax is None else float(vmax)
        if not vmin < vmax:
            raise ValueError(f"the colour range vmin = {vmin!r}, vmax = {vmax!r} must have vmin < vmax")
        with np.errstate(invalid="ignore", divide="ignore"):     # a dark pixel of both: NaN, left blank
            ratio = (array / np.asarray(reference.image, dtype=float))[keep]
        im = image(ax, ratio, label, "ratio of the images", extent=(lo, hi, lo, hi), cmap="RdBu_r",
                   colorbar=colorbar, vmin=vmin, vmax=vmax)
        marks = "0.2"
    ax.set_xlabel("x [lambda/D]")
    ax.set_ylabel("y [lambda/D]")
    if control_radius is not None:
        ax.add_patch(plt.Circle((0.0, 0.0), float(control_radius), fill=False, color=marks, linestyle=":",
                                linewidth=1.0))
    if wind_direction is not None:
        u = np.array([np.cos(np.deg2rad(wind_direction)), np.sin(np.deg2rad(wind_direction))])
        centre, length = np.array([-0.7, -0.7]) * field, 0.3 * field
        ax.annotate("", xy=centre + length / 2 * u, xytext=centre - length / 2 * u,
                    arrowprops={"arrowstyle": "->", "color": marks, "lw": 1.5})
        ax.text(*(centre + 0.13 * field * np.array([-u[1], u[0]])), "wind", color=marks,
                ha="center", va="center", fontsize=9)
    return im


def spot_mosaic(ax, images, active, label, unit="e-", gap=1, gamma=None, **kwargs):
    """Tile the subaperture images of a Shack-Hartmann frame in their lenslet layout.

    Parameters
    ----------
    ax : matplotlib.axes.Axes
        Axes to draw on.
    images : array_like, shape (n_subaps, n_det_pix, n_det_pix)
        One frame's images of the active subapertures, in the order of
        :class:`aobook.wfs.ShackHartmann` (row-major over the lenslet grid), in
        ``unit`` per pixel.
    active : array_like of bool, shape (n_subaps_across, n_subaps_across)
        The active subapertures (``ShackHartmann.active``); inactive ones stay blank.
    label : str
        Panel title.
    unit : str, optional
        Unit of the pixel values ("e-": photo-electrons per pixel per frame).
    gap : int, optional
        Blank pixels between neighbouring subapertures.
    gamma : float, optional
        Show the values on a power-law colour scale (``0.5``: square root), which brings
        out the faint wings of the spots; for images without negative pixels.
    **kwargs
        Passed to :func:`image` (``vmin``, ``vmax``, ``cmap``, ``colorbar``, ...).

    Returns
    -------
    matplotlib.image.AxesImage
    """
    images = np.asarray(images, dtype=float)
    active = np.asarray(active, dtype=bool)
    if images.ndim != 3 or images.shape[0] != active.sum():
        raise ValueError(f"images has shape {images.shape}; expected ({int(active.sum())}, "
                         "n_det_pix, n_det_pix), one image per active subaperture")
    s, p = active.shape[0], images.shape[-1]
    step = p + gap
    mosaic = np.full((s * step - gap, s * step - gap), np.nan)
    for k, (i, j) in enumerate(zip(*np.nonzero(active))):
        mosaic[i * step:i * step + p, j * step:j * step + p] = images[k]
    if gamma is not None:
        from matplotlib.colors import PowerNorm

        kwargs["norm"] = PowerNorm(gamma, vmin=kwargs.pop("vmin", 0.0),
                                   vmax=kwargs.pop("vmax", float(np.nanmax(mosaic))))
    im = image(ax, mosaic, label, unit, **kwargs)
    ticks = np.arange(s) * step + (p - 1) / 2
    ax.set_xticks(ticks, [str(j) for j in range(s)])
    ax.set_yticks(ticks, [str(i) for i in range(s)])
    ax.set_xlabel(f"subaperture column ({p} pixels each)")
    ax.set_ylabel("subaperture row")
    return im


def subaperture_grid(ax, pupil, illumination, active, diameter, label="pupil and lenslet grid"):
    """The pupil with the lenslet grid on it, each subaperture's illuminated fraction written in.

    Parameters
    ----------
    ax : matplotlib.axes.Axes
        Axes to draw on.
    pupil : array_like, shape (n_pupil, n_pupil)
        Illuminated fraction of each phase pixel (``aobook.wfs.pupil_mask``).
    illumination : array_like, shape (n_subaps_across, n_subaps_across)
        Illuminated fraction of each subaperture (``aobook.wfs.subaperture_illumination``).
    active : array_like of bool, shape (n_subaps_across, n_subaps_across)
        The active subapertures, outlined in colour; the others are drawn dashed grey.
    diameter : float
        Telescope diameter in m (the side of the pupil grid).
    label : str, optional
        Panel title.

    Returns
    -------
    matplotlib.image.AxesImage
    """
    from matplotlib.patches import Rectangle

    illumination = np.asarray(illumination, dtype=float)
    active = np.asarray(active, dtype=bool)
    s = illumination.shape[0]
    d = float(diameter) / s
    im = pupil_image(ax, pupil, label, "illuminated fraction", diameter, cmap="Greys",
                     vmin=0.0, vmax=2.5, colorbar=False)
    for i in range(s):
        for j in range(s):
            x0, y0 = -diameter / 2 + j * d, -diameter / 2 + i * d
            if active[i, j]:
                kw = {"edgecolor": LOOP_COLORS["zero-delay"], "linewidth": 1.6, "linestyle": "-"}
            else:
                kw = {"edgecolor": "0.55", "linewidth": 0.8, "linestyle": "--"}
            ax.add_patch(Rectangle((x0 + 0.02 * d, y0 + 0.02 * d), 0.96 * d, 0.96 * d,
                                   fill=False, **kw))
            ax.text(x0 + d / 2, y0 + d / 2, f"{illumination[i, j]:.2f}", ha="center",
                    va="center", fontsize=8, color="black" if active[i, j] else "0.45")
    return im


def matrix_image(ax, matrix, label, unit, xlabel, ylabel, symmetric=True, colorbar=True,
                 **kwargs):
    """Show a matrix (an interaction or control matrix) as an image, row 0 at the top.

    Parameters
    ----------
    ax : matplotlib.axes.Axes
        Axes to draw on.
    matrix : array_like, shape (n_rows, n_columns)
        The matrix, in ``unit`` per entry.
    label : str
        Panel title.
    unit : str
        Unit of the entries, on the colour bar (for example ``"arcsec per rad"``).
    xlabel, ylabel : str
        What the columns and the rows index (for example ``"actuator"`` and
        ``"slope (36 x, then 36 y)"``).
    symmetric : bool, optional
        Centre the colour scale on zero (signed entries), with the ``RdBu_r`` map.
    colorbar : bool, optional
        Draw the colour bar.
    **kwargs
        Passed to :func:`image` (``vmin``, ``vmax``, ``cmap``, ...).

    Returns
    -------
    matplotlib.image.AxesImage
    """
    matrix = np.asarray(matrix, dtype=float)
    kwargs.setdefault("origin", "upper")
    kwargs.setdefault("aspect", "auto")
    im = image(ax, matrix, label, unit, symmetric=symmetric, colorbar=colorbar, **kwargs)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    return im


def actuator_map(ax, surface, actuator_positions, label, unit, diameter, highlight=None,
                 **kwargs):
    """A DM map over the pupil with the actuator positions marked on it.

    Parameters
    ----------
    ax : matplotlib.axes.Axes
        Axes to draw on.
    surface : array_like, shape (n_pupil, n_pupil)
        The map (a DM shape, an influence function), in ``unit``; NaN is left blank.
    actuator_positions : array_like, shape (n_actuators, 2)
        (x, y) of each actuator in m from the pupil centre
        (``DeformableMirror.actuator_positions``).
    label, unit : str
        Panel title and colour-bar unit, as for :func:`image`.
    diameter : float
        Side of the map in m (the telescope diameter).
    highlight : int or sequence of int, optional
        Actuators drawn with a larger, filled marker (for example the one poked).
    **kwargs
        Passed to :func:`image` (``symmetric``, ``vmin``, ``vmax``, ``colorbar``, ...).

    Returns
    -------
    matplotlib.image.AxesImage
    """
    positions = np.asarray(actuator_positions, dtype=float)
    if positions.ndim != 2 or positions.shape[1] != 2:
        raise ValueError(f"actuator_positions has shape {positions.shape}; expected (n_actuators, 2)")
    half = float(diameter) / 2
    im = pupil_image(ax, surface, label, unit, diameter, **kwargs)
    ax.plot(positions[:, 0], positions[:, 1], linestyle="none", marker="o", markersize=4,
            markerfacecolor="none", markeredgecolor="black", label="actuators")
    if highlight is not None:
        chosen = positions[np.atleast_1d(highlight)]
        ax.plot(chosen[:, 0], chosen[:, 1], linestyle="none", marker="o", markersize=7,
                markerfacecolor=LOOP_COLORS["delayed"], markeredgecolor="black")
    pad = 0.08 * half
    ax.set_xlim(min(-half, positions[:, 0].min()) - pad, max(half, positions[:, 0].max()) + pad)
    ax.set_ylim(min(-half, positions[:, 1].min()) - pad, max(half, positions[:, 1].max()) + pad)
    ax.set_aspect("equal")
    return im


def summary_curve(ax, frames, loop, **style):
    """Draw one loop of a stored evaluation: its per-frame mean WFE with the standard error shaded.

    Parameters
    ----------
    ax : matplotlib.axes.Axes
        Axes to draw on.
    frames : array_like, shape (time,)
        Frame numbers.
    loop : dict
        One entry of the ``loops`` of :meth:`aobook.evaluation.LoopScores.summary` (or of
        a results file): ``per_frame_mean_nm`` and ``per_frame_sem_nm``, lists in nm with
        ``None`` for frames the loop has not reached.
    **style
        Line keywords, e.g. ``**loop_style("delayed")`` or ``label=..., color=...``.

    Returns
    -------
    matplotlib.lines.Line2D
        The mean's line (the band has its colour).
    """
    mean, sem = (np.array([np.nan if v is None else v for v in loop[key]], dtype=float)
                 for key in ("per_frame_mean_nm", "per_frame_sem_nm"))
    if mean.shape != (len(frames),) or sem.shape != mean.shape:
        raise ValueError(f"the loop has {mean.shape[0]} per-frame means and {sem.shape[0]} standard errors; "
                         f"expected {len(frames)} (one per frame)")
    (line,) = ax.plot(frames, mean, **style)
    ax.fill_between(frames, mean - sem, mean + sem, color=line.get_color(), alpha=0.2, linewidth=0)
    return line


def training_curves(ax, curves, ylabel, yscale="log", references=None, styles=None, legend=True):
    """Plot per-epoch training figures (losses, validation MSE, learning rate) against epoch.

    Parameters
    ----------
    ax : matplotlib.axes.Axes
        Axes to draw on.
    curves : dict of str to array_like
        Label -> values of epochs 1, 2, ..., n (shape (n,)), or ``(epochs, values)``.
        NaN or None values (an epoch without that figure) are left out.
    ylabel : str
        Axis label with its unit in square brackets, e.g. ``"MSE [arcsec^2]"``.
    yscale : {"log", "linear"}, optional
        Scale of the y axis (log: losses and learning rates span decades).
    references : dict of str to float, optional
        Labelled horizontal dotted lines at these y values, in the units of y (a
        baseline predictor's MSE, for example).
    styles : dict of str to dict, optional
        Matplotlib keywords for particular labels, overriding the defaults.
    legend : bool, optional
        Draw the legend.

    Returns
    -------
    matplotlib.axes.Axes
        ``ax``.

    Notes
    -----
    Curves take the book's palette in order, each with a marker per epoch and its own
    line style, so that the figure also reads in grey scale; reference lines are grey.
    """
    styles = styles or {}
    palette = _palette()
    markers, linestyles = ("o", "s", "^", "D", "v", "P"), ("-", "--", "-.", ":")
    for k, (label, values) in enumerate(curves.items()):
        if isinstance(values, tuple) and len(values) == 2:
            epochs, values = values
        else:
            epochs = None
        values = np.array([np.nan if v is None else v for v in np.ravel(values)], dtype=float)
        epochs = np.arange(1, len(values) + 1) if epochs is None else np.asarray(epochs, dtype=float)
        if epochs.shape != values.shape:
            raise ValueError(f"curves[{label!r}]: {epochs.shape[0]} epochs for {values.shape[0]} values")
        keep = np.isfinite(values)
        kw = {"color": palette[k % len(palette)], "marker": markers[k % len(markers)], "markersize": 4,
              "linestyle": linestyles[k % len(linestyles)], "label": label}
        kw.update(styles.get(label, {}))
        ax.plot(epochs[keep], values[keep], **kw)
    for k, (label, y) in enumerate((references or {}).items()):
        kw = {"color": str(0.35 + 0.2 * (k % 3)), "linestyle": ":", "linewidth": 1.2, "label": label}
        kw.update(styles.get(label, {}))
        ax.axhline(float(y), **kw)
    ax.set_yscale(yscale)
    ax.set_xlabel("epoch")
    ax.set_ylabel(ylabel)
    from matplotlib.ticker import MaxNLocator

    ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    if legend:
        ax.legend()
    return ax
