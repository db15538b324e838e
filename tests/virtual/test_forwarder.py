"""The closed-loop forwarder kernel: strided inputs, batches and the arrays it is given."""

from dataclasses import replace

import numpy as np
import pytest

from hstid.config import default_config
from hstid.virtual import default_settings, prepare_run, run_plant, run_plant_batch
from hstid.virtual.campaign import _kernel_args
from hstid.virtual.forwarder import N_OUT, forwarder_kernel
from hstid.virtual.settings import RunSpec


@pytest.fixture(scope="module")
def plant():
    run = RunSpec(name="r", gear="low", duration=3.0, pedal=["high", "mid"], step_times=[1.5])
    return prepare_run(
        default_config(), default_settings(), run, 0, seed=2, effects=["delay", "swashplate_lag"]
    )


def test_strided_inputs_give_the_bytes_of_contiguous_ones(plant):
    """The kernel's views of its arguments keep their strides (every other element here)."""
    args = list(_kernel_args(plant, plant.params.to_vector(), plant.eff))
    contiguous = np.empty((plant.dp_cmd.size, N_OUT))
    forwarder_kernel(*args, plant.dt, plant.substeps, contiguous)
    for i in (0, 6, 13):  # theta, dp_cmd, the rolling-resistance table
        doubled = np.repeat(args[i], 2)
        args[i] = doubled[::2]
        assert not args[i].flags.c_contiguous
    strided = np.empty_like(contiguous)
    forwarder_kernel(*args, plant.dt, plant.substeps, strided)
    assert np.array_equal(strided, contiguous)


def test_a_batch_gives_each_set_the_bytes_of_its_run_alone(plant):
    theta = plant.params.to_vector()
    thetas = np.stack([theta, theta * 1.01])
    thetas[1, 10:13] = theta[10:13]
    batch = run_plant_batch(plant, thetas)
    for i in range(2):
        alone = run_plant(_with_params(plant, thetas[i]))
        assert np.array_equal(batch[i], alone)


def test_the_kernel_leaves_its_arguments_unchanged_and_alive(plant):
    args = _kernel_args(plant, plant.params.to_vector(), plant.eff)
    before = [np.array(a, copy=True) if isinstance(a, np.ndarray) else a for a in args]
    out = np.empty((plant.dp_cmd.size, N_OUT))
    for _ in range(3):
        forwarder_kernel(*args, plant.dt, plant.substeps, out)
    for a, b in zip(args, before):
        assert np.array_equal(a, b)
    assert np.isfinite(out).all()


def _with_params(plant, theta):
    """``plant`` with its parameters replaced by the vector ``theta``."""
    return replace(plant, params=plant.params.from_vector(theta))
