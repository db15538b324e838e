"""Drawn plants: reproducible, inside their documented ranges, recorded in truth.h5, and sane
enough to drive (bounded pressures and speeds) on every drawn seed."""

import math
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from hstid.config import default_config
from hstid.io.artifacts import read_header
from hstid.virtual import PLANT_RANGES, default_settings, draw_plant, simulate_run, true_params
from hstid.virtual.variation import REFERENCE_LEVEL_FACTOR, TABLE_CELL_SHIFT, TABLE_SHIFT

SEEDS = (11, 12, 13, 14, 15)


@pytest.fixture(scope="module")
def nominal():
    return default_settings()


def _get(settings, key):
    obj = settings
    for part in key.split("."):
        obj = getattr(obj, part)
    return obj


def test_scale_zero_is_the_nominal_plant(nominal):
    draw = draw_plant(nominal, 0.0, 7)
    assert draw.settings == nominal and draw.values == {}


def test_same_seed_same_plant_other_seed_other_plant(nominal):
    a, b, c = draw_plant(nominal, 1.0, 3), draw_plant(nominal, 1.0, 3), draw_plant(nominal, 1.0, 4)
    assert a.settings == b.settings and a.values == b.values
    assert a.settings != c.settings
    assert all(a.values[k] != c.values[k] for k in PLANT_RANGES if k != "plant.motor_coulomb")


@pytest.mark.parametrize("scale", [1.0, 0.5])
def test_every_drawn_value_lies_in_its_range(nominal, scale):
    for seed in SEEDS:
        draw = draw_plant(nominal, scale, seed)
        for key, r in PLANT_RANGES.items():
            got, nom = _get(draw.settings, key), _get(nominal, key)
            assert draw.values[key] == pytest.approx(got)
            if r.kind == "factor":
                lo, hi = (
                    nom * math.exp(scale * math.log(r.lo)),
                    nom * math.exp(scale * math.log(r.hi)),
                )
            else:
                lo, hi = (
                    nom + scale * r.lo,
                    min(nom + scale * r.hi, 0.995 if "efficiency" in key else math.inf),
                )
            assert lo * (1 - 1e-12) <= got <= hi * (1 + 1e-12) + 1e-12, (key, seed, got, lo, hi)
        for table in ("volumetric_pump", "volumetric_motor"):
            v, v0 = (
                np.asarray(_get(draw.settings, f"plant.{table}.values")),
                np.asarray(_get(nominal, f"plant.{table}.values")),
            )
            assert np.all(np.abs(v - v0) <= scale * (TABLE_SHIFT + TABLE_CELL_SHIFT) + 1e-4)
            assert np.all((v >= 0.3) & (v <= 0.99))
        levels, levels0 = (
            np.asarray(draw.settings.control_box.engine_speed_rpm),
            np.asarray(nominal.control_box.engine_speed_rpm),
        )
        assert np.all(np.diff(levels) > 0)
        ratio = levels / levels0
        assert np.all(
            (ratio > REFERENCE_LEVEL_FACTOR[0] ** scale * 0.97)
            & (ratio < REFERENCE_LEVEL_FACTOR[1] ** scale * 1.03)
        )


def test_drawn_plants_differ_in_the_physical_parameters(nominal):
    config = default_config()
    base = true_params(config, nominal, "low")
    draws = [true_params(config, draw_plant(nominal, 1.0, s).settings, "low") for s in SEEDS]
    for name in ("J_pd", "J_mw", "mu_p", "mu_m"):
        values = np.array([getattr(p, name) for p in draws])
        assert np.std(values / getattr(base, name)) > 0.05, name
    cap = np.array([p.V / p.beta for p in draws]) / (base.V / base.beta)
    assert np.std(cap) > 0.05


def test_bad_scale_is_refused(nominal):
    for scale in (-0.1, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="plant variation scale"):
            draw_plant(nominal, scale, 1)


@pytest.mark.parametrize("seed", SEEDS)
def test_a_drawn_plant_drives_within_physical_bounds(nominal, seed):
    """Run 9 (pedal steps, stumps) for 12 s on a drawn plant: bounded pressure and speeds."""
    settings = draw_plant(nominal, 1.0, seed).settings
    spec = next(r for r in settings.campaign.runs if r.name == "run_09")
    run = simulate_run(
        default_config(), settings, spec, 8, seed=seed, duration_scale=12.0 / spec.duration
    )
    tr = {k: v for k, (v, _) in run.truth.items()}
    assert np.all(np.isfinite(tr["p"])) and 20e5 < np.median(tr["p"]) < 420e5
    rpm = tr["omega_p"] * 60 / (2 * np.pi)
    assert 600 < np.median(rpm) < 2500


def test_simulate_records_the_draw_in_truth(tmp_path, nominal):
    from hstid.cli import app

    out = tmp_path / "c"
    res = CliRunner().invoke(
        app,
        [
            "simulate",
            "--out",
            str(out),
            "--seed",
            "5",
            "--plant-variation",
            "1",
            "--run",
            "run_05",
            "--duration-scale",
            "0.05",
        ],
    )
    assert res.exit_code == 0, res.output
    attrs = read_header(out / "truth.h5", "truth").attrs
    draw = draw_plant(nominal, 1.0, 5)
    assert attrs["plant_variation"]["scale"] == 1.0 and attrs["plant_variation"]["seed"] == 5
    assert attrs["plant_variation"]["values"]["plant.bulk_modulus"] == pytest.approx(
        draw.values["plant.bulk_modulus"]
    )
    assert set(attrs["plant_variation"]["ranges"]) >= set(PLANT_RANGES)
    assert attrs["true_params"]["low"]["beta"]["value"] == pytest.approx(
        draw.settings.plant.bulk_modulus
    )
    assert attrs["settings"]["plant"]["bulk_modulus"] == pytest.approx(
        draw.settings.plant.bulk_modulus
    )


def test_simulate_refuses_a_negative_variation(tmp_path):
    from hstid.cli import app

    res = CliRunner().invoke(
        app, ["simulate", "--out", str(tmp_path / "c"), "--plant-variation", "-1"]
    )
    assert res.exit_code == 2
    assert not (tmp_path / "c").exists()


ROOT = Path(__file__).resolve().parents[2]


def _script(name: str):
    """A module of ``scripts/``, imported by path."""
    import importlib.util

    spec = importlib.util.spec_from_file_location(name, ROOT / "scripts" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_the_committed_ranges_page_is_the_generated_one():
    assert (ROOT / "docs" / "plant-variation.md").read_text(encoding="utf-8") == _script(
        "plant_ranges_table"
    ).page()


def test_the_committed_drawn_plant_results_page_is_rendered_from_its_data():
    import json

    data = json.loads((ROOT / "docs" / "data" / "bench_plants.json").read_text())
    assert (ROOT / "docs" / "complete-model-on-drawn-plants.md").read_text(
        encoding="utf-8"
    ) == _script("bench_plants").markdown(data)
