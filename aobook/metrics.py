"""Figures of merit of the loops and predictors.

The WFE means live beside the loop (:func:`aobook.loop.mean_wfe`); this module holds the
formulas every figure shares: the error a loop adds in quadrature (sigma_BW, sigma_pred),
the standard error of a mean, and the frame at which a loop settles.
"""

from __future__ import annotations

import warnings

import numpy as np

__all__ = ["H_BAND_NM", "PRACTICAL_STREHL", "SCORED_FROM_FRAME", "marechal_strehl", "paired_difference",
           "persistence_mse", "prediction_mse", "quadrature_excess", "stabilisation_frame", "standard_error",
           "strehl_threshold_nm", "verdict"]

#: Science wavelength of the book's verdicts: H band, nm.
H_BAND_NM = 1650.0

#: The smallest change of Strehl ratio the book calls of practical significance: one
#: percentage point.
PRACTICAL_STREHL = 0.01

#: First frame of the prediction error of 30-frame test sequences: frames 12-29, where
#: the predictors have seen enough history (the window the scaled training recipes
#: take their loss on).
SCORED_FROM_FRAME = 12


def quadrature_excess(value, reference):
    """``sqrt(value^2 - reference^2)``, 0 where ``value <= reference``: the error a loop adds (nm).

    With the delayed loop's mean WFE and the zero-delay loop's it is the bandwidth error
    sigma_BW; with a predictive loop's, the prediction error sigma_pred.
    """
    value, reference = float(value), float(reference)
    return float(np.sqrt(max(value * value - reference * reference, 0.0)))


def prediction_mse(predicted, slopes, start_frame=SCORED_FROM_FRAME):
    """Mean square error (arcsec^2) of predicted slopes over frames ``start_frame`` on.

    Parameters
    ----------
    predicted, slopes : array, shape (n_sequences, n_frames, n_slopes)
        ``predicted[:, t]`` is the prediction of ``slopes[:, t]``.
    start_frame : int
        First frame scored.
    """
    predicted, slopes = np.asarray(predicted), np.asarray(slopes)
    return float(np.mean((predicted[:, start_frame:] - slopes[:, start_frame:]) ** 2))


def persistence_mse(slopes, start_frame=SCORED_FROM_FRAME, latency_frames=1):
    """:func:`prediction_mse` of persistence, ``s_{t - latency}`` taken for ``s_t``: the delayed loop's error."""
    slopes = np.asarray(slopes)
    lag = int(latency_frames)
    return float(np.mean((slopes[:, start_frame - lag:-lag] - slopes[:, start_frame:]) ** 2))


def marechal_strehl(wfe_nm, wavelength_nm=H_BAND_NM):
    """Strehl ratio of an RMS WFE by the Marechal approximation, ``exp(-(2 pi W / lambda)^2)``.

    Parameters
    ----------
    wfe_nm : float or array_like
        RMS wavefront error (nm).
    wavelength_nm : float
        Science wavelength (nm); H band by default.
    """
    return np.exp(-(2 * np.pi * np.asarray(wfe_nm, dtype=float) / wavelength_nm) ** 2)


def strehl_threshold_nm(reference_nm, strehl=PRACTICAL_STREHL, wavelength_nm=H_BAND_NM):
    """The WFE increase (nm) over ``reference_nm`` that costs ``strehl`` of Strehl ratio (Marechal)."""
    target = marechal_strehl(reference_nm, wavelength_nm) - strehl
    return float(np.sqrt(-np.log(target)) * wavelength_nm / (2 * np.pi) - reference_nm)


def verdict(difference, reference_nm, strehl=PRACTICAL_STREHL, wavelength_nm=H_BAND_NM):
    """The book's verdict on a paired difference of two loops, A - B.

    Unresolved within two standard errors; otherwise negligible when it changes the
    Strehl ratio (Marechal, at ``wavelength_nm``) by less than ``strehl``; otherwise A is
    better (lower WFE) or worse.

    Parameters
    ----------
    difference : (float, float)
        Mean per-sequence difference of A minus B and its standard error (nm).
    reference_nm : float
        B's mean WFE (nm).

    Returns
    -------
    word : {"better", "worse", "negligible", "unresolved"}
    gain : float
        A's Strehl ratio minus B's.
    """
    mean, sem = difference
    gain = float(marechal_strehl(reference_nm + mean, wavelength_nm) - marechal_strehl(reference_nm, wavelength_nm))
    if abs(mean) <= 2 * sem:
        return "unresolved", gain
    if abs(gain) < strehl:
        return "negligible", gain
    return ("better" if mean < 0 else "worse"), gain


def paired_difference(values, reference):
    """Mean of ``values - reference`` sample by sample and its standard error (:func:`standard_error`).

    Parameters
    ----------
    values, reference : array_like, shape (n,)
        Per-sequence (or per-run) means of two loops on the same sequences (nm).

    Returns
    -------
    (float, float)
        The mean difference and its standard error, in the units of the inputs.
    """
    diff = np.asarray(values, dtype=float) - np.asarray(reference, dtype=float)
    return float(np.mean(diff)), float(standard_error(diff))


def standard_error(values, axis=0):
    """Standard error of the mean along ``axis``, ignoring NaN: ``std(ddof=1) / sqrt(n)``.

    The one definition the book uses, for a mean over sequences and for the per-frame
    bands alike; NaN where fewer than two values are finite.

    Parameters
    ----------
    values : array_like
        E.g. per-sequence means, or WFE of shape (n_sequences, n_frames) for per-frame
        bands (axis 0).
    axis : int
        Axis of the samples.

    Returns
    -------
    float or numpy.ndarray
    """
    values = np.asarray(values, dtype=float)
    n = np.sum(np.isfinite(values), axis=axis)
    with warnings.catch_warnings():               # columns with fewer than two values: NaN, silently
        warnings.simplefilter("ignore", RuntimeWarning)
        spread = np.nanstd(values, axis=axis, ddof=1)
    out = np.where(n > 1, spread / np.sqrt(np.maximum(n, 1)), np.nan)
    return float(out) if np.ndim(out) == 0 else out


def stabilisation_frame(wfe, tolerance=0.02, tail=0.5):
    """First frame after which the mean WFE stays within ``tolerance`` of its settled value.

    Parameters
    ----------
    wfe : numpy.ndarray, shape (n_sequences, n_frames)
        WFE of a loop (nm); the predictor's state is zeroed at frame 0.
    tolerance : float
        Relative band around the settled value (2%).
    tail : float
        Fraction of the sequence at its end that defines the settled value (the last half).

    Returns
    -------
    int
        Frame index; ``n_frames`` if the WFE never settles.
    """
    wfe = np.asarray(wfe, dtype=float)
    valid = np.isfinite(wfe)
    counts = valid.sum(axis=0)  # frames without a value in any sequence (e.g. frame 0) stay NaN
    curve = np.divide(np.where(valid, wfe, 0.0).sum(axis=0), counts, out=np.full(wfe.shape[1], np.nan),
                      where=counts > 0)
    settled = np.nanmean(curve[int(len(curve) * (1 - tail)):])
    outside = np.flatnonzero(~(np.abs(curve - settled) <= tolerance * settled))
    return int(outside[-1] + 1) if len(outside) else 0
