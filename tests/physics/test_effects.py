"""Hidden effects: spec parsing, error messages, and each effect's visible, signed consequence."""

import numpy as np
import pytest

from hstid.config import default_config
from hstid.errors import InputError
from hstid.physics import EFFECTS, N_EFFECT_PARAMS, Effect, effect_vector, simulate_hst
from hstid.physics.effects import air_bulk_modulus, neutral_effect_vector
from hstid.virtual import default_settings, prepare_run, run_plant, true_params

NAMES = [
    "swashplate_lag",
    "pressure_override",
    "relief_valve",
    "coulomb_friction",
    "leakage",
    "air_in_oil",
    "delay",
    "displacement_sag",
]


def test_registry_has_the_vocabulary():
    assert list(EFFECTS) == NAMES
    assert N_EFFECT_PARAMS == sum(len(c.params) for c in EFFECTS.values())


@pytest.mark.parametrize("name", NAMES)
def test_each_effect_parses_with_defaults_and_round_trips(name):
    e = Effect.from_spec(name)
    assert type(e) is EFFECTS[name]
    assert Effect.from_spec(e.spec()) == e
    vec = effect_vector([e])
    assert not np.array_equal(vec, neutral_effect_vector())  # the default really switches it on
    assert e.to_dict()["name"] == name


def test_spec_values_are_converted_to_si():
    e = Effect.from_spec("pressure_override:p_set_bar=280, band_bar=20")
    assert e.values_si == {"p_set_bar": 280e5, "band_bar": 20e5}
    assert Effect.from_spec("displacement_sag:per_bar=1e-3").values_si["per_bar"] == pytest.approx(
        1e-8
    )


@pytest.mark.parametrize(
    "spec, message",
    [
        ("swashplate_lagg", "unknown effect 'swashplate_lagg' (known: swashplate_lag, "),
        ("leakage:coef=1e-11", "effect 'leakage' has no parameter 'coef' (known: coeff)"),
        ("delay:time", "effect 'delay': expected param=value, got 'time'"),
        ("delay:time=soon", "effect 'delay': time='soon' is not a number"),
        ("delay:time=5", "effect 'delay': time=5 is out of range [0, 1] s"),
    ],
)
def test_bad_specs_give_one_line_input_errors(spec, message):
    with pytest.raises(InputError) as exc:
        Effect.from_spec(spec)
    assert str(exc.value).startswith(message)
    assert "\n" not in str(exc.value)


def test_an_effect_given_twice_is_refused():
    with pytest.raises(InputError, match="more than once"):
        effect_vector(["leakage", "leakage:coeff=2e-11"])


def test_air_lowers_bulk_modulus_most_at_low_pressure():
    beta = 4.6e8
    assert air_bulk_modulus(100e5, beta, 0.0, 1.4) == beta
    low, high = air_bulk_modulus(30e5, beta, 0.05, 1.4), air_bulk_modulus(300e5, beta, 0.05, 1.4)
    assert low < 0.8 * beta and low < high < beta


# --------------------------------------------------------------------------- visible effects


def _run(name: str, effects=(), scale=0.25, gear_run=None):
    cfg, settings = default_config(), default_settings()
    index = [r.name for r in settings.campaign.runs].index(name)
    plant = prepare_run(
        cfg,
        settings,
        settings.campaign.runs[index],
        index,
        effects=list(effects),
        seed=5,
        duration_scale=scale,
    )
    rec = run_plant(plant)[plant.n_warmup :]
    return plant, rec


def _step_rows(plant):
    """Row (after warm-up) of the largest rise of the pump command."""
    return int(np.argmax(np.diff(plant.dp_cmd[plant.n_warmup :])))


def test_swashplate_lag_makes_displacement_trail_the_command():
    plant, base = _run("run_08")
    _, lag = _run("run_08", ["swashplate_lag:tau=0.2"])
    cmd = plant.dp_cmd[plant.n_warmup :]
    assert np.mean(np.abs(lag[:, 3] - cmd)) > 3 * np.mean(np.abs(base[:, 3] - cmd))
    k = _step_rows(plant)
    assert lag[k + 100, 3] < base[k + 100, 3]  # still behind 0.1 s after the pedal step


def test_pressure_override_caps_pressure_in_high_gear():
    _, base = _run("run_10", scale=0.5)
    _, ovr = _run("run_10", ["pressure_override:p_set_bar=300,band_bar=30"], scale=0.5)
    assert base[:, 2].max() > 360e5
    assert ovr[:, 2].max() < 330e5 + 5e5
    high = ovr[:, 2] > 305e5
    assert np.all(ovr[high, 3] < base[high, 3] + 1e-12)  # displacement cut where it acts


def test_lower_relief_valve_clips_the_peaks():
    _, base = _run("run_10", scale=0.5)
    _, rv = _run("run_10", ["relief_valve:p_crack_bar=340"], scale=0.5)
    assert base[:, 2].max() > 360e5
    assert 340e5 < rv[:, 2].max() < 352e5


def test_coulomb_friction_on_the_motor_raises_pressure():
    _, base = _run("run_04")
    _, cf = _run("run_04", ["coulomb_friction:motor=40"])
    # Δp must supply 40 N·m more at the motor: Dm ≈ 100 cm³/rev, ηtm 0.96 -> ≈ 26 bar
    assert 20e5 < np.mean(cf[:, 2] - base[:, 2]) < 32e5


def test_coulomb_friction_on_the_pump_shaft_raises_engine_torque():
    _, base = _run("run_04")
    _, cf = _run("run_04", ["coulomb_friction:motor=0,pump=30"])
    assert np.mean(cf[:, 4] - base[:, 4]) == pytest.approx(30.0, abs=3.0)


def test_leakage_slows_the_motor():
    _, base = _run("run_04")
    _, lk = _run("run_04", ["leakage:coeff=3e-11"])
    assert np.mean(lk[:, 1]) < 0.95 * np.mean(base[:, 1])


def test_air_in_oil_slows_the_pressure_response():
    """Open-loop step in pump displacement at 40 bar: the pressure rises slower with air."""
    plant = true_params(default_config(), default_settings(), "low")
    cm3 = 1e-6 / (2 * np.pi)
    n = 3000
    u = np.column_stack([np.full(n, 40 * cm3), np.full(n, 100 * cm3), np.full(n, 27e5)])
    u[1000:, 0] = 80 * cm3
    d = np.column_stack([np.full(n, 200.0), np.full(n, 30.0)])
    rises = []
    for effects in ([], ["air_in_oil:fraction=0.2"]):
        p = simulate_hst(plant, u[1000:], d[1000:], (145.0, 50.0, 40e5), dt=1e-3, effects=effects).p
        rises.append(p[10] - p[0])
    assert rises[1] < 0.8 * rises[0]  # β_eff ≈ 0.42 β at 40 bar, ≈ 0.6 β at 70 bar with 20 % air


def test_delay_shifts_the_displacement_by_the_delay():
    plant, base = _run("run_08")
    _, dl = _run("run_08", ["delay:time=0.08"])
    # The delay reads the command between samples (linear interpolation, continuous in the
    # delay): 80 samples later the displacement lies between the command at k and at k + 1.
    delayed, cmd = dl[80:, 3], plant.dp_cmd[plant.n_warmup :]
    lo, hi = (
        np.minimum(cmd[: delayed.size], cmd[1 : delayed.size + 1]),
        np.maximum(cmd[: delayed.size], cmd[1 : delayed.size + 1]),
    )
    assert np.all(delayed >= lo - 1e-12) and np.all(delayed <= hi + 1e-12)
    assert np.max(np.abs(delayed - cmd[: delayed.size])) > 0  # not the zero-order hold any more
    assert not np.allclose(base[80:, 3], dl[80:, 3])


def test_displacement_sag_reduces_displacement_with_pressure():
    plant, base = _run("run_04")
    _, sag = _run("run_04", ["displacement_sag:per_bar=1e-3"])
    cmd = plant.dp_cmd[plant.n_warmup :]
    ratio = sag[:, 3] / cmd
    dp_bar = (sag[:, 2] - sag[:, 6]) / 1e5
    np.testing.assert_allclose(ratio, 1 - 1e-3 * dp_bar, atol=5e-3)  # last step's pressure
    assert np.mean(sag[:, 1]) < 0.97 * np.mean(base[:, 1])
