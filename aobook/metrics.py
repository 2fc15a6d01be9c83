"""Figures of merit of the loops and predictors.

The WFE means and the bandwidth error live beside the loop (:func:`aobook.loop.mean_wfe`,
:func:`aobook.loop.bandwidth_error`); this module adds what the predictor studies need.
"""

from __future__ import annotations

import numpy as np

__all__ = ["prediction_error", "slope_error_mas", "stabilisation_frame", "standard_error"]


def prediction_error(wfe_predictive, wfe_zero, start_frame=0):
    """``sigma_pred = sqrt(<WFE_pred>^2 - <WFE_0>^2)`` in nm (0 if the predictor is better)."""
    p = float(np.nanmean(np.asarray(wfe_predictive)[..., start_frame:]))
    z = float(np.nanmean(np.asarray(wfe_zero)[..., start_frame:]))
    return float(np.sqrt(max(p * p - z * z, 0.0)))


def standard_error(wfe):
    """Standard error of the mean over sequences, per frame (nm), for shaded bands.

    Parameters
    ----------
    wfe : numpy.ndarray, shape (n_sequences, n_frames)
    """
    wfe = np.asarray(wfe)
    return np.nanstd(wfe, axis=0) / np.sqrt(np.sum(np.isfinite(wfe), axis=0).clip(1))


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


def slope_error_mas(slopes, reference, start_frame=0):
    """RMS slope error per subaperture in mas, as the paper's Figs. 5-6 plot it.

    Parameters
    ----------
    slopes, reference : numpy.ndarray, shape (n_sequences, n_frames, n_slopes)
        Slopes in arcsec (NaN frames ignored).
    start_frame : int
        First frame included.

    Returns
    -------
    float
        ``sqrt(mean((slopes - reference)^2))`` over sequences, frames and slopes, in mas.
    """
    diff = np.asarray(slopes)[:, start_frame:] - np.asarray(reference)[:, start_frame:]
    return float(np.sqrt(np.nanmean(diff**2)) * 1e3)
