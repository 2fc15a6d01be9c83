"""The error budget: its terms add up to the loop's WFE, and three of them follow their theory."""

import numpy as np
import pytest

from aobook import predictors
from aobook.atmosphere import phase_frames, single_layer
from aobook.config import SystemConfig
from aobook.error_budget import PREDICTIVE_TERMS, TERMS, error_budget
from aobook.loop import OpenLoopAO, rad_to_nm
from aobook.wfs import slope_noise_covariance

CONFIG = SystemConfig(magnitude=10.0)


@pytest.fixture(scope="module")
def system():
    return OpenLoopAO(CONFIG)


@pytest.fixture(scope="module")
def budgets(system):
    return {k: error_budget(system, single_layer(), 8, 14, seed=5, latency_frames=k, start_frame=2)
            for k in (0, 1, 2)}


def test_the_terms_and_their_cross_terms_are_the_loops_mean_square(budgets, system):
    for k, budget in budgets.items():
        assert tuple(budget.terms) == TERMS
        total = sum(v ** 2 for v in budget.terms.values()) + sum(budget.cross_nm2.values())
        assert total == pytest.approx(budget.loop_nm ** 2, rel=1e-6)
        # the fitting error lies outside the DM's range, every other term inside it
        assert all(abs(v) < 1e-6 * budget.loop_nm ** 2 for (a, b), v in budget.cross_nm2.items() if a == "fitting")
        assert abs(budget.closure) < 0.10, (k, budget.closure)
    assert budgets[0].terms["temporal"] == 0.0
    # the loop's WFE is the simulator's on the same phase and noise
    phase = phase_frames(single_layer(), CONFIG, 8, 14, seed=5)
    slopes = system.wfs.measure(phase, seed=6)
    direct = system.wfe(phase[:, 2:], slopes[:, 1:-1])
    assert budgets[1].loop_nm == pytest.approx(np.sqrt(np.mean(direct ** 2)), rel=1e-4)


def test_the_temporal_term_grows_linearly_with_the_latency(budgets):
    """Physics check. The DM-corrected phase is smooth at the 0.1 m that 15 m/s moves in a
    frame (the pitch is 0.6 m), so its change over L frames is L times the wind's shift times
    its gradient: the temporal term at two frames is twice that at one, within 8 %."""
    ratio = budgets[2].terms["temporal"] / budgets[1].terms["temporal"]
    assert ratio == pytest.approx(2.0, rel=0.08)


def test_the_noise_term_is_the_slope_noise_covariance_through_the_reconstructor(budgets, system):
    """Physics check. At magnitude 10 the centroider is linear in the noise, so the noise term
    is tr(B N B^T) / n_pixels, with N the slope-noise covariance of the sensor model (another
    noise draw) and B the map from slopes to the piston-free DM shape over the pupil: within 10 %."""
    phase = phase_frames(single_layer(), CONFIG, 8, 14, seed=5)
    covariance = slope_noise_covariance(CONFIG, phase, seed=99)
    mask = system.mask
    shapes = system.dm.influence[:, mask].astype(float)
    shapes -= shapes.mean(axis=1, keepdims=True)
    b = shapes.T @ system.control                                   # (n_pixels, n_slopes), rad per arcsec
    expected = np.sqrt(np.trace(b @ covariance @ b.T) / mask.sum()) * rad_to_nm
    assert budgets[1].terms["noise"] == pytest.approx(expected, rel=0.10)
    clean = error_budget(system.config.replace(noise=False), single_layer(), 4, 6, seed=5)
    assert clean.terms["noise"] == 0.0


def test_a_predictive_loops_budget_replaces_the_temporal_and_noise_terms(system):
    model, _ = predictors.load_predictor("data/weights/mag10.pt")
    budget = error_budget(system, single_layer(), 6, 24, seed=5, latency_frames=1, start_frame=14,
                          predictor=predictors.StreamingLSTM(model))
    assert tuple(budget.terms) == PREDICTIVE_TERMS
    total = sum(v ** 2 for v in budget.terms.values()) + sum(budget.cross_nm2.values())
    assert total == pytest.approx(budget.loop_nm ** 2, rel=1e-6)
    with pytest.raises(ValueError, match="predicts 1 frame"):
        error_budget(system, single_layer(), 2, 8, latency_frames=2, predictor=predictors.StreamingLSTM(model))
    with pytest.raises(ValueError, match="n_sequences"):
        error_budget(system, single_layer(), 0, 8)
