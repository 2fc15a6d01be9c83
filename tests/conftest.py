"""Shared pytest options and fixtures: slow statistical checks run only with ``--runslow``.

Under pytest-xdist (``make test`` runs ``pytest -n auto``) each worker takes its share of
the cores as its thread count (OpenMP, that is torch, and the BLAS libraries), set before
torch loads, unless ``OMP_NUM_THREADS`` is set already: workers that each run a team of
threads as wide as the machine wait on one another at every operation.
"""

import os

_WORKERS = int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "0"))
if _WORKERS > 1 and not os.environ.get("OMP_NUM_THREADS"):
    # the cores this process may use (os.sched_getaffinity is Linux-only)
    _CORES = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1
    for _name in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ[_name] = str(max(1, _CORES // _WORKERS))

import pytest  # noqa: E402
import torch  # noqa: E402


@pytest.fixture(scope="module")
def one_torch_thread():
    """Small torch products on one thread (the fastest on a busy machine), restored afterwards."""
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


def pytest_addoption(parser):
    parser.addoption("--runslow", action="store_true", default=False,
                     help="run the slow statistical physics checks")


def pytest_collection_modifyitems(config, items):
    if config.getoption("--runslow"):
        return
    skip = pytest.mark.skip(reason="slow statistical check: run with --runslow")
    for item in items:
        if "slow" in item.keywords:
            item.add_marker(skip)
