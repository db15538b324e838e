"""Signal conditioning: filter invariants, an independent reference, reflex repair, decimation."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import signal

from hstid.config import default_config
from hstid.data import Run
from hstid.conditioning.butterworth import design_lowpass, settling_samples, zero_phase
from hstid.conditioning.chain import decimation_indices
from hstid.conditioning.reflexes import repair_missed_reflexes
from hstid.stages.filter import filter_signals

FS = 1000.0


def _sine(f_hz: float, n: int = 20000) -> tuple[np.ndarray, np.ndarray]:
    t = np.arange(n) / FS
    return t, np.sin(2 * np.pi * f_hz * t)


@pytest.mark.parametrize(("order", "cutoff"), [(1, 25.0), (3, 50.0), (1, 5.0), (1, 2.5)])
def test_zero_phase_gain_at_cutoff_is_one_half(order, cutoff):
    # One pass is -3 dB at the cut-off; forward+backward squares it: |H|^2 = 1/2.
    t, x = _sine(cutoff)
    y = zero_phase(x, design_lowpass(order, cutoff, FS))
    mid = slice(5000, 15000)
    gain = np.linalg.lstsq(x[mid, None], y[mid], rcond=None)[0][0]
    assert gain == pytest.approx(0.5, abs=2e-3)
    # Zero phase: the output is an exact multiple of the input (no quadrature part).
    quadrature = np.cos(2 * np.pi * cutoff * t[mid])
    assert abs(np.dot(y[mid], quadrature) / np.dot(quadrature, quadrature)) < 2e-3


def test_passband_passes_and_stopband_stops():
    sos = design_lowpass(3, 50.0, FS)
    for f, lo, hi in [(2.0, 0.999, 1.0001), (200.0, 0.0, 1e-3)]:
        _, x = _sine(f)
        y = zero_phase(x, sos)
        ratio = np.std(y[5000:15000]) / np.std(x[5000:15000])
        assert lo <= ratio <= hi


@pytest.mark.parametrize(
    ("order", "cutoff", "overshoot"), [(1, 2.5, 1e-9), (1, 25.0, 1e-9), (3, 50.0, 0.06)]
)
def test_no_edge_blow_up(order, cutoff, overshoot):
    sos = design_lowpass(order, cutoff, FS)
    const = np.full(5000, 1234.5)
    np.testing.assert_allclose(zero_phase(const, sos), const, rtol=1e-12)
    ramp = np.linspace(0.0, 1.0, 5000)
    np.testing.assert_allclose(zero_phase(ramp, sos)[[0, -1]], [0.0, 1.0], atol=1e-4)
    # A step in the middle: no more overshoot than Butterworth's own (order 1: none; order 3
    # forward-backward: about 5.6 %), and the ends sit exactly at the levels on either side.
    step = (np.arange(5000) >= 2500).astype(float)
    y = zero_phase(step, sos)
    assert y.min() >= -overshoot and y.max() <= 1 + overshoot
    assert abs(y[0]) < 1e-6 and abs(y[-1] - 1.0) < 1e-6


@pytest.mark.parametrize(("order", "wn"), [(1, 0.05), (3, 0.1), (1, 0.01), (1, 0.005)])
def test_matches_the_thesis_butter_filtfilt_in_transfer_function_form(order, wn):
    """Independent path: MATLAB-style butter(n, Wn) as (b, a) and filtfilt, as filtrera.m did."""
    rng = np.random.default_rng(7)
    x = np.cumsum(rng.standard_normal(8000)) + 5 * np.sin(np.arange(8000) / 30)
    b, a = signal.butter(order, wn)
    sos = design_lowpass(order, wn * FS / 2, FS)
    ours = zero_phase(x, sos)
    same_padding = signal.filtfilt(b, a, x, padlen=settling_samples(sos))
    np.testing.assert_allclose(ours, same_padding, rtol=0, atol=1e-8 * np.abs(x).max())
    # With MATLAB's short padding the ends differ; 30 time constants in, rounding only.
    matlab = signal.filtfilt(b, a, x)
    inner = slice(6 * settling_samples(sos), -6 * settling_samples(sos))
    np.testing.assert_allclose(ours[inner], matlab[inner], rtol=0, atol=1e-8 * np.abs(x).max())


def test_cutoff_at_or_above_nyquist_is_refused():
    with pytest.raises(ValueError, match="Nyquist"):
        design_lowpass(1, 500.0, FS)


def test_decimation_matches_matlab_slicing():
    n = 12345
    x = np.arange(n)
    # MATLAB x(start:10:length(x)-1000) with start = 1 (1-based, inclusive end)
    matlab = x[np.arange(1, n - 1000 + 1, 10) - 1]
    np.testing.assert_array_equal(x[decimation_indices(n, 10, 0, 1000)], matlab)
    assert decimation_indices(500, 10, 0, 1000).size == 0


def test_filter_stage_core_on_a_run():
    cfg = default_config()
    t = np.arange(20000) / FS
    rng = np.random.default_rng(3)
    signals = {
        name: 1.0 + 0.1 * rng.standard_normal(t.size) for name in ("p_return", "p", "i_p", "i_m")
    }
    # The speeds are 10 Hz sample-and-hold channels in the config: give them staircases.
    signals |= {
        name: _held(1.0 + 0.1 * rng.standard_normal(t.size // 100))
        for name in ("omega_p", "omega_m")
    }
    out, designs = filter_signals(Run("run_01", t, signals, {}), cfg)
    assert out.n_samples == len(range(cfg.filter.trim_start_samples, 20000 - 1000, 10))
    assert out.fs == pytest.approx(100.0)
    assert (
        designs["omega_m"]["cutoff_hz"] == 4.0
        and designs["i_p"]["order"] == 2
        and designs["omega_m"]["hold_rate_hz"] == 10.0
    )
    for name, limit in [("p", 0.3), ("i_p", 0.1)]:
        assert np.std(out.signals[name]) < limit * np.std(
            signals[name]
        )  # white noise, cut to the pass band
    for name in ("omega_p", "omega_m"):
        # No 10 Hz steps left: the largest change per 10 ms output sample is a fraction of a step.
        steps = np.abs(np.diff(signals[name][::100]))
        assert np.max(np.abs(np.diff(out.signals[name]))) < 0.3 * np.max(steps)


def _held(levels, hold=100):
    return np.repeat(np.asarray(levels, dtype=float), hold)


def test_reflex_repair_fixes_a_drop_that_recovers():
    x = _held([1000, 1002, 500, 1001, 1003])
    rep = repair_missed_reflexes(x, drop_fraction=0.2, max_samples=400, min_level=50)
    np.testing.assert_array_equal(rep.values, _held([1000, 1002, 1002, 1001, 1003]))
    assert (rep.events, rep.samples) == (1, 100)


def test_reflex_repair_keeps_real_decelerations_and_stops():
    braking = _held([1000, 700, 500, 400, 300, 200, 100, 100])
    rep = repair_missed_reflexes(braking, drop_fraction=0.2, max_samples=400, min_level=50)
    np.testing.assert_array_equal(rep.values, braking)
    assert rep.events == 0
    slow = _held([40, 10, 40])
    assert (
        repair_missed_reflexes(slow, drop_fraction=0.2, max_samples=400, min_level=50).events == 0
    )
    long_dip = _held(
        [1000, 500, 500, 500, 500, 500, 1000]
    )  # 0.5 s low: longer than a missed reflex
    assert (
        repair_missed_reflexes(long_dip, drop_fraction=0.2, max_samples=400, min_level=50).events
        == 0
    )


def test_compiled_zero_phase_equals_scipy_sosfiltfilt():
    rng = np.random.default_rng(11)
    x = np.cumsum(rng.standard_normal((3000, 3)), axis=0)
    for order, cutoff in [(1, 2.5), (3, 50.0), (2, 10.0)]:
        sos = design_lowpass(order, cutoff, FS)
        expected = signal.sosfiltfilt(sos, x, axis=0, padlen=settling_samples(sos))
        np.testing.assert_allclose(
            zero_phase(x, sos), expected, rtol=0, atol=1e-12 * np.abs(x).max()
        )
        np.testing.assert_allclose(
            zero_phase(x[:, 1], sos), expected[:, 1], rtol=0, atol=1e-12 * np.abs(x).max()
        )
    short = np.array([1.0, 2.0, 4.0])
    np.testing.assert_allclose(
        zero_phase(short, design_lowpass(1, 5.0, FS)),
        signal.sosfiltfilt(design_lowpass(1, 5.0, FS), short, padlen=2),
    )
