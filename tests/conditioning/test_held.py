"""Reconstruction of sample-and-hold channels (hstid.conditioning.held)."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hstid.conditioning.held import interpolate_held, update_phase


def staircase(true: np.ndarray, hold: int, phase: int) -> np.ndarray:
    """What a logger records: the reading taken at each update row, held until the next."""
    rows = np.arange(phase - hold if phase else 0, true.size, hold)
    out = np.empty_like(true)
    for r in rows:
        out[max(r, 0) : r + hold] = true[max(r, 0)]
    return out


@pytest.mark.parametrize("phase", [0, 1, 37, 99])
def test_phase_found_and_a_ramp_recovered_exactly(phase):
    t = np.arange(5000) / 1000.0
    ramp = 100.0 + 30.0 * t
    held = staircase(ramp, 100, phase)
    assert update_phase(held, 100) == phase
    rec = interpolate_held(held, 1000.0, 10.0)
    inner = slice(phase, phase + 4800)  # between the first and the last update the line is exact
    np.testing.assert_allclose(
        rec[inner][: 4800 - 100], ramp[inner][: 4800 - 100], rtol=0, atol=1e-9
    )
    assert (
        np.max(np.abs(rec - ramp)[inner][:4700]) < 1e-9 < np.min(np.abs(held - ramp)[inner][1:99])
    )


def test_a_sine_is_far_closer_than_the_staircase():
    t = np.arange(20000) / 1000.0
    true = 1400.0 + 40.0 * np.sin(2 * np.pi * 0.7 * t)
    held = staircase(true, 100, 13)
    rec = interpolate_held(held, 1000.0, 10.0)
    err_rec, err_held = np.std(rec - true), np.std(held - true)
    assert err_rec < 0.15 * err_held  # linear interpolation: error ~ A (ωh)² / 8, not the step size


def test_readings_equal_to_the_previous_one_do_not_move_the_phase():
    """At a constant speed most readings repeat: the changing ones still define the grid."""
    rng = np.random.default_rng(0)
    true = 1000.0 + np.round(rng.standard_normal(3000).cumsum() * 0.05)  # mostly repeated values
    held = staircase(true, 100, 42)
    assert update_phase(held, 100) == 42


def test_constant_and_short_signals_are_returned_unchanged():
    np.testing.assert_array_equal(
        interpolate_held(np.full(1000, 5.0), 1000.0, 10.0), np.full(1000, 5.0)
    )
    short = np.array([1.0, 1.0, 2.0])
    np.testing.assert_array_equal(interpolate_held(short, 1000.0, 10.0), short)
    assert update_phase(np.ones(10), 5) is None


@settings(max_examples=50, deadline=None)
@given(st.lists(st.floats(-1e4, 1e4), min_size=0, max_size=400), st.integers(2, 50))
def test_never_leaves_the_range_of_the_readings(values, hold):
    x = np.asarray(values, dtype=float)
    rec = interpolate_held(x, 1000.0, 1000.0 / hold)
    assert rec.shape == x.shape
    if x.size:
        assert np.all(rec >= x.min() - 1e-9) and np.all(rec <= x.max() + 1e-9)
