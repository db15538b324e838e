"""The ``delay`` effect reads the pump command between samples (linear interpolation), so a delay
that is not a whole number of samples acts and its gradient is not zero (a zero-order
hold made it a staircase, and the refit could not move it)."""

from __future__ import annotations

import numpy as np
import pytest

from hstid.config import default_config
from hstid.physics import simulate_hst
from hstid.physics.effects import delayed_sample
from hstid.virtual import default_settings, true_params

CM3 = 1e-6 / (2 * np.pi)  # m³/rad per cm³/rev


def test_delayed_sample_interpolates_linearly_and_holds_at_the_ends():
    u = np.array([0.0, 10.0, 30.0, 30.0])
    dt = 0.01
    assert delayed_sample(u, 0.015, 0.0, dt) == pytest.approx(
        20.0
    )  # halfway between samples 1 and 2
    assert delayed_sample(u, 0.03, 0.0125, dt) == pytest.approx(25.0)  # t - delay = 1.75 samples
    assert delayed_sample(u, 0.02, 0.02, dt) == 0.0  # exactly on sample 0
    assert delayed_sample(u, 0.01, 0.05, dt) == 0.0  # before the start: the first sample
    assert delayed_sample(u, 1.0, 0.0, dt) == 30.0  # after the end: the last sample


def test_delayed_sample_is_continuous_in_the_delay():
    rng = np.random.default_rng(4)
    u = rng.standard_normal(50)
    delays = np.linspace(0.05, 0.15, 2001)  # steps of 5e-5 s, 1/200 of a sample
    v = np.array([delayed_sample(u, 0.3, d, 0.01) for d in delays])
    slope = np.max(np.abs(np.diff(u)))  # per sample
    assert np.max(np.abs(np.diff(v))) <= slope * (delays[1] - delays[0]) / 0.01 * (1 + 1e-9)
    assert len(np.unique(v)) > 1900  # not a staircase


def _ramp_run(delay: float, substeps: int = 4):
    plant = true_params(default_config(), default_settings(), "low")
    n, dt = 400, 0.01
    cmd = (40.0 + 0.2 * np.arange(n)) * CM3  # a ramp: linear interpolation is exact on it
    u = np.column_stack([cmd, np.full(n, 100 * CM3), np.full(n, 27e5)])
    d = np.column_stack([np.full(n, 900.0), np.full(n, 300.0)])
    effects = [f"delay:time={delay}"] if delay > 0 else []
    return cmd, simulate_hst(
        plant, u, d, (150.0, 60.0, 150e5), dt=dt, effects=effects, substeps=substeps
    )


def test_the_plant_displacement_is_the_command_delayed_between_samples():
    delay, substeps, dt = 0.0437, 4, 0.01
    cmd, tr = _ramp_run(delay, substeps)
    k = np.arange(10, len(cmd) - 1)
    # x[k+1] holds the displacement of the last substep of interval k, at t = k dt + (substeps-1) h
    t = k * dt + (substeps - 1) * dt / substeps - delay
    expected = np.interp(t / dt, np.arange(len(cmd)), cmd)
    np.testing.assert_allclose(tr.x[k + 1, 3], expected, rtol=1e-12, atol=0)


def test_a_fraction_of_a_sample_changes_the_simulation():
    # 0.0803 s and 0.0807 s fall in the same hold interval at every substep (dt = 10 ms, h = 2.5 ms):
    # a zero-order hold simulates them identically, the interpolation does not, and equal steps
    # of the delay move the pressure by similar amounts (no staircase).
    _, a = _ramp_run(0.0803)
    _, b = _ramp_run(0.0807)
    _, c = _ramp_run(0.0811)
    assert not np.array_equal(a.x[:, 3], b.x[:, 3])
    da, db = b.p - a.p, c.p - b.p
    assert np.max(np.abs(da)) > 0
    assert 0.5 < np.linalg.norm(db) / np.linalg.norm(da) < 2.0
    assert float(da @ db) > 0
