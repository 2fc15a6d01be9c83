"""Shared pytest options and fixtures: slow statistical checks run only with ``--runslow``."""

import pytest
import torch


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
