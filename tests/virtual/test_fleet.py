"""The fleet campaign: layout, fleet.json, wear visible in each machine's truth at its stated rate,
reproducible bytes, machines independent of the fleet's size, and bad options refused."""

import json
from datetime import date

import numpy as np
import pytest
from typer.testing import CliRunner

from hstid.cli import app
from hstid.config import default_config
from hstid.errors import ConfigError, InputError
from hstid.io.artifacts import read_artifact
from hstid.physics.effects import RATE_NEVER
from hstid.virtual import WEAR_MODES, default_settings, load_settings, make_fleet
from hstid.virtual.fleet import plan_machine, worn_plant
from hstid.virtual.settings import default_settings_path

SEED = 4
TINY = dict(weeks=2, runs_per_week=1, seed=SEED, duration_scale=0.05)


@pytest.fixture(scope="module")
def settings():
    return default_settings()


@pytest.fixture(scope="module")
def fleet(tmp_path_factory, settings):
    out = tmp_path_factory.mktemp("fleet")
    return out, make_fleet(default_config(), settings, out, machines=3, jobs=2, **TINY)


def _files(folder):
    return {
        p.relative_to(folder).as_posix(): p.read_bytes() for p in folder.rglob("*") if p.is_file()
    }


def test_layout_is_machine_folders_of_dated_runs_and_a_truth(fleet):
    out, result = fleet
    assert sorted(p.name for p in out.iterdir()) == ["fleet.json", "m001", "m002", "m003"]
    for m in result.machines:
        names = sorted(p.name for p in (out / m.machine_id).iterdir())
        assert names[-1] == "truth.h5" and len(names) == 3  # 2 weeks × 1 run + truth
        for name in names[:-1]:
            day, run = name.removesuffix(".csv").split("_", 1)
            assert date.fromisoformat(day).weekday() < 5 and run.startswith("run_")
        weeks = [(d - date(2026, 1, 5)).days // 7 for d in m.days]
        assert weeks == [0, 1]


def test_fleet_json_holds_each_machines_wear_per_week(fleet, settings):
    out, result = fleet
    data = json.loads((out / "fleet.json").read_text())
    assert set(data["machines"]) == {"m001", "m002", "m003"}
    assert all(set(v) == {"wear"} for v in data["machines"].values())
    worn = {k: v["wear"] for k, v in data["machines"].items() if v["wear"]}
    assert worn and len(worn) < 3
    f = settings.fleet
    for wear in worn.values():
        ((param, rate),) = wear.items()
        key = WEAR_MODES[param][1]
        assert getattr(f, f"{key}_min") <= rate <= getattr(f, f"{key}_max")
    assert data["seed"] == SEED and data["weeks"] == 2 and data["start_date"] == f.start_date


def test_worn_parameters_move_by_the_stated_rate_in_the_truth(fleet):
    out, result = fleet
    wear = json.loads((out / "fleet.json").read_text())["machines"]
    for m in result.machines:
        attrs = read_artifact(out / m.machine_id / "truth.h5", "truth").attrs
        assert attrs["wear"] == wear[m.machine_id]["wear"] and attrs["machine"] == m.machine_id
        runs = sorted(attrs["runs"].values(), key=lambda r: r["date"])
        t = np.array([r["weeks_in_service"] for r in runs])
        if not attrs["wear"]:
            assert all(r["wear"] == {} and r["effects"] == [] for r in runs)
            continue
        ((param, rate),) = attrs["wear"].items()
        values = np.array([r["wear"][param] for r in runs])
        np.testing.assert_allclose(np.diff(values) / np.diff(t), rate, rtol=1e-9)
        if param == "eta_vp_scale":
            tables = [np.asarray(r["true_params"]["eta_vp"]["value"]) for r in runs]
            np.testing.assert_allclose(tables[1] / tables[0], values[1] / values[0], rtol=1e-12)
        else:
            name, key = param.split(".")
            got = [next(e for e in r["effects"] if e["name"] == name)["values"][key] for r in runs]
            np.testing.assert_allclose(got, values, rtol=1e-12)


def test_same_seed_same_bytes_through_the_cli(tmp_path, fleet):
    out, _ = fleet
    args = ["simulate", "--campaign", "fleet", "--machines", "3", "--weeks", "2"]
    args += ["--runs-per-week", "1", "--seed", str(SEED), "--duration-scale", "0.05"]
    res = CliRunner().invoke(app, [*args, "--out", str(tmp_path / "again"), "--jobs", "1"])
    assert res.exit_code == 0, res.output
    assert "x real time" in res.output and "m003" in res.output
    assert _files(tmp_path / "again") == _files(out)


def test_a_machine_does_not_depend_on_the_fleet_size(tmp_path, fleet, settings):
    out, _ = fleet
    make_fleet(default_config(), settings, tmp_path, machines=2, **TINY)
    small, large = _files(tmp_path), _files(out)
    for name, data in small.items():
        if name != "fleet.json":
            assert large[name] == data, name
    a, b = (json.loads((d / "fleet.json").read_text())["machines"] for d in (tmp_path, out))
    assert a == {k: b[k] for k in a}


def test_about_the_stated_fraction_of_machines_wears(settings):
    def wear(seed, k):
        return plan_machine(settings, seed, k, weeks=1, runs_per_week=1, plant_variation=0.0).wear

    fleet = [wear(0, k) for k in range(400)]
    share = np.mean([bool(w) for w in fleet])
    assert abs(share - settings.fleet.wearing_fraction) < 0.065  # 3 binomial σ
    assert {p for w in fleet for p in w} == set(WEAR_MODES)
    assert all(wear(seed, 0) or wear(seed, 1) for seed in range(12))


def test_wear_grows_from_the_given_effect_or_from_none(settings):
    _, effects, values = worn_plant(settings, [], {"swashplate_lag.tau": 0.02}, 3.0)
    ((lag,),) = [effects]
    assert lag.values == {"tau": pytest.approx(0.06), "rate": RATE_NEVER}
    assert values == {"swashplate_lag.tau": pytest.approx(0.06)}
    from hstid.physics.effects import parse_effects

    base = parse_effects(["leakage:coeff=1e-11", "delay:time=0.02"])
    _, effects, values = worn_plant(settings, base, {"leakage.coeff": 2e-12}, 2.5)
    assert [e.name for e in effects] == ["leakage", "delay"]
    assert effects[0].values["coeff"] == pytest.approx(1.5e-11)
    worn, _, values = worn_plant(settings, [], {"eta_vp_scale": -0.01}, 4.0)
    np.testing.assert_allclose(
        worn.plant.volumetric_pump.values,
        np.asarray(settings.plant.volumetric_pump.values) * 0.96,
    )
    with pytest.raises(InputError, match="fall below 0.5"):
        worn_plant(settings, [], {"eta_vp_scale": -0.01}, 60.0)


def test_the_fleet_section_leaves_the_settings_hash_alone(settings):
    assert "fleet" not in settings.to_dict() and settings.fleet is not None


@pytest.mark.parametrize(
    ("old", "new", "fragment"),
    [
        ('start_date = "2026-01-05"', 'start_date = "2026-01-06"', "must be a Monday"),
        ("wearing_fraction = 0.25", "wearing_fraction = 1.5", "fleet.wearing_fraction' = 1.5"),
        ("leakage_rate_max = 4.0e-12", "leakage_rate_max = 1.0e-12", "leakage_rate_max"),
    ],
)
def test_bad_fleet_settings_are_one_line(tmp_path, old, new, fragment):
    text = default_settings_path().read_text()
    assert old in text
    bad = tmp_path / "bad.toml"
    bad.write_text(text.replace(old, new))
    with pytest.raises(ConfigError, match=fragment):
        load_settings(bad)


@pytest.mark.parametrize(
    ("args", "fragment"),
    [
        (["--campaign", "fleet", "--machines", "0", "--weeks", "1"], "'--machines'"),
        (["--campaign", "fleet", "--machines", "2", "--weeks", "0"], "'--weeks'"),
        (["--machines", "2"], "--machines is an option of --campaign fleet only"),
        (["--campaign", "fleet", "--machines", "2"], "--campaign fleet needs --weeks"),
        (["--campaign", "fleet", "--machines", "1", "--weeks", "1", "--format", "mat"], "not mat"),
        (
            ["--campaign", "fleet", "--machines", "1", "--weeks", "1", "--runs-per-week", "6"],
            "runs per week must be 1 to 5",
        ),
        (["--campaign", "fleet", "--machines", "1", "--weeks", "1", "--run", "run_01"], "--run"),
    ],
)
def test_bad_fleet_options_are_refused_in_one_line(tmp_path, args, fragment):
    res = CliRunner().invoke(app, ["simulate", "--out", str(tmp_path / "f"), *args])
    assert res.exit_code == 2, res.output
    assert fragment in res.output and len(res.output.strip().splitlines()) == 1
    assert not (tmp_path / "f").exists()
