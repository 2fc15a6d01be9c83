"""Figures of merit."""

import warnings

import numpy as np
import pytest

from aobook import metrics


def test_prediction_error_and_standard_error():
    zero = np.full((4, 10), 30.0)
    pred = np.full((4, 10), 50.0)
    assert metrics.prediction_error(pred, zero) == pytest.approx(40.0)
    assert metrics.prediction_error(zero, pred) == 0.0
    wfe = np.array([[1.0, 2.0], [3.0, 6.0]])
    assert np.allclose(metrics.standard_error(wfe), [1.0 / np.sqrt(2), 2.0 / np.sqrt(2)])


def test_stabilisation_frame():
    frames = np.arange(100)
    curve = 200.0 + 100.0 * np.exp(-frames / 4.0)  # within 2% of 200 nm after frame 4 ln(25)
    wfe = np.tile(curve, (3, 1))
    assert metrics.stabilisation_frame(wfe) == int(np.ceil(4 * np.log(100 / 4.0)))
    assert metrics.stabilisation_frame(np.full((2, 20), 5.0)) == 0
    # a frame without a prediction in any sequence (NaN) counts as not settled, silently
    wfe[:, 0] = np.nan
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert metrics.stabilisation_frame(wfe) == int(np.ceil(4 * np.log(100 / 4.0)))
        assert metrics.stabilisation_frame(np.where(frames < 3, np.nan, 5.0)[None]) == 3


def test_slope_error_in_mas():
    a = np.zeros((2, 5, 72))
    b = a + 0.01  # 10 mas everywhere
    assert metrics.slope_error_mas(b, a) == pytest.approx(10.0)
    b[:, 0] = np.nan
    assert metrics.slope_error_mas(b, a) == pytest.approx(10.0)
