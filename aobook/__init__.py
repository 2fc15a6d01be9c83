"""aobook: open- and closed-loop SCAO simulation and LSTM wavefront prediction, the helper package of
the aobook textbook (after Liu et al., MNRAS, *Wavefront prediction using artificial
neural networks for open-loop adaptive optics*).

Modules, in import order: :mod:`aobook.config`, :mod:`aobook.provenance` (atomic
writes, commits, checksums), :mod:`aobook.metrics`, :mod:`aobook.atmosphere`,
:mod:`aobook.wfs`, :mod:`aobook.dm`, :mod:`aobook.loop`, :mod:`aobook.science` (the
science camera: the long-exposure PSF, its Strehl ratio and halo profiles),
:mod:`aobook.predictors` (a
package: ``base``, the streaming protocol; ``lstm``, ``streaming``, ``linear``,
``adaptive``, ``bank``, ``kalman``, ``frozen_flow``, ``storage``), :mod:`aobook.training`,
:mod:`aobook.datasets`,
:mod:`aobook.baselines` (the registry of the predictors that are not networks and
their fitting sets), :mod:`aobook.evaluation` (the test protocol),
:mod:`aobook.error_budget` (the loop's error split into its terms),
:mod:`aobook.controllers` (the closed-loop controllers: the integrator and POLC),
:mod:`aobook.closed_loop` (the closed loop and its test protocol),
:mod:`aobook.results` (the results store), :mod:`aobook.comparison` (the paper's values
beside ours), :mod:`aobook.studies` (the paper's studies as data),
:mod:`aobook.calibration`, :mod:`aobook.presets` (the ``paper`` system preset against
the paper's absolute figures, factor by factor) and :mod:`aobook.recipes` (experiments),
then on top
:mod:`aobook.plotting`, :mod:`aobook.book` (the chapters' setup cell) and
:mod:`aobook.cli` (``python -m aobook``). Private: ``aobook._parallel`` (batches in
threads) and ``aobook._kernels`` (the simulator's fused CPU kernels, compiled by numba).
``aobook.data`` holds the turbulence profiles the package reads.
"""

from aobook.config import QUICK, SystemConfig, budget, run_mode

__version__ = "0.1.0"

__all__ = ["QUICK", "SystemConfig", "budget", "run_mode", "__version__"]
