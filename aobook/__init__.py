"""aobook: open-loop SCAO simulation and LSTM wavefront prediction, the helper package of
the aobook textbook (after Liu et al., MNRAS, *Wavefront prediction using artificial
neural networks for open-loop adaptive optics*).

Modules, in import order: :mod:`aobook.config`, :mod:`aobook.atmosphere`,
:mod:`aobook.wfs`, :mod:`aobook.dm`, :mod:`aobook.loop`, :mod:`aobook.metrics`,
:mod:`aobook.predictors` (a package: ``lstm``, ``streaming``, ``linear``, ``storage``),
:mod:`aobook.training`, :mod:`aobook.datasets`, :mod:`aobook.evaluation` (the test
protocol), :mod:`aobook.recipes` (training recipes compared), then on top
:mod:`aobook.plotting`, :mod:`aobook.book` (the chapters' setup cell) and
:mod:`aobook.cli` (``python -m aobook``). Private: ``aobook._parallel`` (batches in
threads) and ``aobook._kernels`` (the simulator's fused CPU kernels, compiled by numba).
"""

from aobook.config import QUICK, SystemConfig, budget, run_mode

__version__ = "0.1.0"

__all__ = ["QUICK", "SystemConfig", "budget", "run_mode", "__version__"]
