"""Slope predictors: the streaming protocol, the paper's LSTM, the linear predictors, storage.

One module per concept:

- :mod:`aobook.predictors.base`: :class:`StreamingPredictor`, the protocol every
  predictor implements (``reset``, ``step``, ``get_state``, ``set_state``,
  ``flop_per_frame``, ``latency_frames``, ``n_slopes``, ``metadata``),
  :func:`predictor_classes`, which finds them all, and :class:`History`, the regressor
  buffer of the linear ones.
- :mod:`aobook.predictors.lstm`: :class:`LSTMPredictor` (the torch network of Liu et
  al.), its parameter count and the FLOP table of the paper's Table 2.
- :mod:`aobook.predictors.streaming`: :class:`StreamingLSTM` (the fused LSTM step),
  :class:`IteratedPredictor`, :func:`predict_sequences` for whole sequences and
  :func:`step_time_us`.
- :mod:`aobook.predictors.linear`: :class:`LinearPredictor`, the ridge LMMSE filter and
  its EOF variant.
- :mod:`aobook.predictors.adaptive`: :class:`AdaptivePredictor`, a linear filter learnt
  on the running sequence itself (forgetting-factor least squares), with no training set.
- :mod:`aobook.predictors.bank`: :class:`PredictorBank`, filters combined by their
  recent errors, and :func:`wind_sectors`, the grid of the wind bank.
- :mod:`aobook.predictors.kalman`: :class:`KalmanPredictor`, a Kalman filter on one
  AR(2) model per Karhunen-Loeve mode of the slopes, identified from telemetry, its
  measurement noise from the sensor model (the open-loop half of LQG).
- :mod:`aobook.predictors.frozen_flow`: :class:`FrozenFlowPredictor`, the slope maps
  translated by a wind estimated from the running lag-k cross-correlation of the telemetry.
- :mod:`aobook.predictors.sliding`: :class:`SlidingLinearPredictor`, the LMMSE filter
  refitted as it runs on a sliding window of its own telemetry.
- :mod:`aobook.predictors.storage`: :func:`save_predictor` and :func:`load_predictor`,
  weights with JSON metadata, written atomically and checked on load.

Nothing here simulates or reads a data set: the fitting sets of the baselines are made
by :mod:`aobook.baselines`. Every name below is importable from
:mod:`aobook.predictors` itself.
"""

from aobook.predictors.adaptive import AdaptivePredictor
from aobook.predictors.bank import PredictorBank, wind_sectors
from aobook.predictors.base import History, StreamingPredictor, predictor_classes
from aobook.predictors.frozen_flow import FrozenFlowPredictor
from aobook.predictors.kalman import KalmanPredictor
from aobook.predictors.linear import LinearPredictor
from aobook.predictors.lstm import (
    FlopRow,
    LSTMPredictor,
    count_parameters,
    dense_flop,
    flop_table,
    format_lstm_info,
    lstm_flop,
)
from aobook.predictors.sliding import SlidingLinearPredictor
from aobook.predictors.storage import load_predictor, save_predictor
from aobook.predictors.streaming import IteratedPredictor, StreamingLSTM, predict_sequences, step_time_us

__all__ = [
    "AdaptivePredictor",
    "FlopRow",
    "FrozenFlowPredictor",
    "History",
    "IteratedPredictor",
    "KalmanPredictor",
    "LSTMPredictor",
    "LinearPredictor",
    "PredictorBank",
    "SlidingLinearPredictor",
    "StreamingLSTM",
    "StreamingPredictor",
    "count_parameters",
    "dense_flop",
    "flop_table",
    "format_lstm_info",
    "load_predictor",
    "lstm_flop",
    "predict_sequences",
    "predictor_classes",
    "save_predictor",
    "step_time_us",
    "wind_sectors",
]
