"""The virtual forwarder's campaign: plan, plausibility, sensors, formats, reproducibility, truth, CLI."""

import gzip
import hashlib
import json

import numpy as np
import pytest
import typer
from scipy.io import loadmat
from typer.testing import CliRunner

from hstid.config import default_config
from hstid.errors import ConfigError, InputError
from hstid.io.artifacts import read_artifact
from hstid.virtual import default_settings, load_settings, make_campaign, simulate_run, true_params
from hstid.virtual.writers import SIMULATED_SECTIONS

SCALE = 0.06  # ~5 s runs: quick, yet every run type


@pytest.fixture(scope="module")
def cfg():
    return default_config()


@pytest.fixture(scope="module")
def settings():
    return default_settings()


@pytest.fixture(scope="module")
def campaign(tmp_path_factory, cfg, settings):
    out = tmp_path_factory.mktemp("campaign")
    return out, make_campaign(cfg, settings, out, seed=7, fmt="csv.gz", duration_scale=SCALE)


def _run(cfg, settings, name, **kw):
    index = [r.name for r in settings.campaign.runs].index(name)
    return simulate_run(cfg, settings, settings.campaign.runs[index], index, **kw)


def test_campaign_is_the_thesis_test_plan(settings):
    runs = settings.campaign.runs
    assert [r.name for r in runs] == [f"run_{i:02d}" for i in range(1, 13)]
    assert all(60.0 <= r.duration <= 120.0 for r in runs)
    assert [r.gear for r in runs] == ["low"] * 9 + ["high"] * 3
    assert [r.pedal[0] for r in runs[:7]] == ["low", "low", "mid", "mid", "mid", "high", "high"]
    levels = {"low": 0, "mid": 1, "high": 2}
    up = np.diff([levels[x] for x in runs[7].pedal])
    down = np.diff([levels[x] for x in runs[8].pedal])
    assert np.sum(up > 0) > np.sum(up < 0) and np.sum(down < 0) > np.sum(down > 0)
    assert {r.pedal[0] for r in runs[9:]} == {"low", "mid", "high"}


def test_files_have_the_canonical_format(campaign):
    out, result = campaign
    assert sorted(p.name for p in out.iterdir()) == sorted(
        [f"run_{i:02d}.csv.gz" for i in range(1, 13)] + ["truth.h5"]
    )
    with gzip.open(out / "run_03.csv.gz", "rt") as f:
        header = f.readline().strip()
        first = f.readline().strip().split(",")
    assert header == "t,p_return,p,i_p,i_m,n_p,n_m"
    assert (
        first[0] == "0.000"
        and len(first[2].split(".")[1]) == 2
        and len(first[3].split(".")[1]) == 4
    )
    data = np.loadtxt(out / "run_03.csv.gz", delimiter=",", skiprows=1)
    assert data.shape[1] == 7
    assert data[0, 0] == 0.0 and np.all(np.diff(data[:, 0]) > 0)
    np.testing.assert_allclose(np.diff(data[:, 0]), 0.001, atol=1e-9)


def test_speeds_are_held_at_10_hz_and_quantised(campaign):
    _, result = campaign
    table = result.results[4].table
    for col in (5, 6):
        blocks = table[: (len(table) // 100) * 100, col].reshape(-1, 100)
        assert np.all(blocks == blocks[:, :1])  # each value held for 100 rows
        assert np.all(table[:, col] == np.round(table[:, col]))  # 1 rpm quantum


def test_missed_reflexes_read_low_and_recover(cfg, settings):
    run = _run(cfg, settings, "run_05", seed=2, duration_scale=0.5)
    rows = run.attrs["missed_reflex_rows_n_m"]
    assert 1 <= len(rows) <= 15  # occasional: a few per run
    nm = run.table[:, 6]
    for r in rows:
        if 100 <= r < len(nm) - 100 and r - 100 not in rows and r + 100 not in rows:
            assert nm[r] < 0.75 * nm[r - 100]  # ingest repairs drops > 20 %
            assert nm[r + 100] > 0.9 * nm[r - 100]  # recovers at the next reading


def test_low_gear_magnitudes_are_plausible(cfg, settings):
    """Brief / thesis Figure 5.4-5.5 ranges for a constant-speed low-gear run."""
    run = _run(cfg, settings, "run_03", seed=1, duration_scale=0.4)
    t = run.table
    assert 50 < np.median(t[:, 2]) < 150
    assert 24 < np.median(t[:, 1]) < 30
    assert 0.55 < np.mean(t[:, 3]) < 0.75 and 0.40 < np.mean(t[:, 4]) < 0.48
    assert 1300 < np.median(t[:, 5]) < 1450
    assert 600 < np.median(t[:, 6]) < 1300
    # PWM: the raw currents need filtering (Figure 5.4)
    assert np.std(t[:, 3]) > 0.1


def test_high_gear_reaches_300_bar_but_never_the_limits(cfg, settings):
    run = _run(cfg, settings, "run_12", seed=1, duration_scale=0.5)
    p, p_ret = run.truth["p"][0], run.truth["p_return"][0]
    assert p.max() > 300e5
    assert np.all(p <= 415e5 + 10e5) and np.all(p >= p_ret - 2e5)
    assert np.all(np.isfinite(run.table))


def test_a_pedal_step_up_raises_pressure_and_motor_speed(cfg, settings):
    run = _run(cfg, settings, "run_08", seed=4, duration_scale=0.5)
    t_step = run.attrs["step_times"][0]
    tr = {k: v for k, (v, _) in run.truth.items()}
    before = slice(int((t_step - 3) * 1000), int(t_step * 1000))
    after = slice(int((t_step + 1) * 1000), int((t_step + 4) * 1000))
    assert np.mean(tr["i_p"][after]) > np.mean(tr["i_p"][before]) + 0.03
    assert np.mean(tr["omega_m"][after]) > 1.2 * np.mean(tr["omega_m"][before])
    k = int(t_step * 1000)
    assert (
        np.max(tr["p"][k : k + 1500]) > np.mean(tr["p"][before]) + 5e5
    )  # pressure rises with the step


def test_same_seed_same_bytes_other_seed_other_bytes(tmp_path, cfg, settings):
    def digest(folder, suffix):
        return [
            hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(folder.glob(f"*{suffix}"))
        ]

    kw = dict(duration_scale=0.02, truth=False, runs=["run_01", "run_09"])
    for fmt, suffix in (("csv.gz", ".csv.gz"), ("mat", ".mat"), ("xlsx", ".xlsx")):
        a = make_campaign(cfg, settings, tmp_path / f"a{suffix}", seed=11, fmt=fmt, **kw)
        make_campaign(cfg, settings, tmp_path / f"b{suffix}", seed=11, fmt=fmt, **kw)
        assert a.files and digest(tmp_path / f"a{suffix}", suffix) == digest(
            tmp_path / f"b{suffix}", suffix
        )
    c = make_campaign(cfg, settings, tmp_path / "c", seed=12, fmt="csv.gz", **kw)
    assert digest(tmp_path / "c", ".csv.gz") != digest(tmp_path / "a.csv.gz", ".csv.gz")
    assert c.files


def test_threads_change_no_byte_of_the_files_or_the_truth(tmp_path, cfg, settings):
    kw = dict(duration_scale=0.02, runs=["run_01", "run_09", "run_11"], seed=5)
    seen = []
    one = make_campaign(cfg, settings, tmp_path / "one", jobs=1, **kw)
    two = make_campaign(cfg, settings, tmp_path / "two", jobs=3, on_progress=seen.append, **kw)
    assert (
        [f.name for f in one.files]
        == [f.name for f in two.files]
        == [
            "run_01.csv",
            "run_09.csv",
            "run_11.csv",
        ]
    )
    for a, b in zip(one.files + [one.truth], two.files + [two.truth]):
        assert a.read_bytes() == b.read_bytes(), a.name
    assert sorted(seen) == ["file"] * 3 + ["run"] * 3 + ["truth"]


def test_mat_is_written_without_zlib_unless_asked(tmp_path, cfg, settings):
    kw = dict(duration_scale=0.02, runs=["run_01"], seed=1, fmt="mat", truth=False)
    plain = make_campaign(cfg, settings, tmp_path / "plain", **kw).files[0]
    packed = make_campaign(cfg, settings, tmp_path / "packed", compress_mat=True, **kw).files[0]
    assert packed.stat().st_size < 0.8 * plain.stat().st_size
    np.testing.assert_array_equal(loadmat(plain)["run_01"], loadmat(packed)["run_01"])


def test_mat_holds_n_by_7_runs_and_xlsx_has_a_header(tmp_path, cfg, settings):
    make_campaign(cfg, settings, tmp_path, seed=1, fmt="mat", duration_scale=0.02, truth=False)
    mat = loadmat(tmp_path / "campaign.mat")
    names = sorted(k for k in mat if not k.startswith("__"))
    assert names == [f"run_{i:02d}" for i in range(1, 13)]
    assert all(mat[n].ndim == 2 and mat[n].shape[1] == 7 and mat[n].shape[0] > 1000 for n in names)
    from openpyxl import load_workbook

    make_campaign(
        cfg,
        settings,
        tmp_path / "x",
        seed=1,
        fmt="xlsx",
        duration_scale=0.02,
        truth=False,
        runs=["run_12"],
    )
    ws = load_workbook(tmp_path / "x" / "run_12.xlsx", read_only=True).worksheets[0]
    rows = list(ws.iter_rows(values_only=True))
    assert rows[0] == ("t", "p_return", "p", "i_p", "i_m", "n_p", "n_m")
    np.testing.assert_allclose(rows[1:], mat["run_12"][: len(rows) - 1], atol=0)  # same numbers


def test_drive_shaft_option_divides_by_the_gear_ratio(cfg, settings):
    motor = _run(cfg, settings, "run_11", seed=3, duration_scale=0.1)
    shaft = _run(cfg, settings, "run_11", seed=3, duration_scale=0.1, n_m_shaft="drive_shaft")
    ok = ~np.isin(
        np.arange(len(motor.table)) // 100 * 100,
        motor.attrs["missed_reflex_rows_n_m"] + shaft.attrs["missed_reflex_rows_n_m"],
    )
    ratio = motor.table[ok, 6] / shaft.table[ok, 6]
    assert np.median(ratio) == pytest.approx(1.67, rel=0.01)


def test_truth_file_records_series_parameters_effects_and_seed(tmp_path, cfg, settings):
    out = make_campaign(
        cfg,
        settings,
        tmp_path,
        seed=9,
        duration_scale=0.02,
        effects=["leakage:coeff=2e-11"],
        runs=["run_02", "run_11"],
    )
    art = read_artifact(out.truth, "truth")
    for run in ("run_02", "run_11"):
        for name in ("t", "Td", "TL", "D_p", "omega_p", "omega_m", "p", "p_return", "D_m"):
            assert f"{run}/{name}" in art.datasets
        assert art.datasets[f"{run}/Td"].shape == art.datasets[f"{run}/t"].shape
    assert art.units["run_02/TL"] == "N*m" and art.units["run_02/p"] == "Pa"
    a = art.attrs
    assert a["seed"] == 9 and a["effects"][0]["name"] == "leakage"
    assert a["effects"][0]["values_si"]["coeff"] == 2e-11
    assert a["settings_hash"] == settings.hash()
    assert a["runs"]["run_11"]["gear"] == "high"
    assert a["runs"]["run_11"]["J_mw"] > 5 * a["runs"]["run_02"]["J_mw"]
    assert a["true_params"]["low"]["mu_p"]["value"] == settings.plant.pump_viscous
    # Only the config sections the simulator reads: named, hashed, and their JSON.
    assert a["config_sections"] == list(SIMULATED_SECTIONS) == ["gearbox", "motor"]
    assert art.config_hash == cfg.section_hash("gearbox", "motor") != cfg.hash()
    assert hashlib.sha256(art.config_json.encode()).hexdigest() == art.config_hash
    assert json.loads(art.config_json) == {s: cfg.to_dict()[s] for s in ("gearbox", "motor")}


class _OnlySections:
    """A config that refuses to give any section but the named ones."""

    def __init__(self, cfg, names):
        self._cfg, self._names = cfg, names

    def __getattr__(self, name):
        if name not in self._names:
            raise AssertionError(
                f"the simulator read config.{name}, which truth.h5 does not record"
            )
        return getattr(self._cfg, name)


def test_the_simulator_reads_only_the_config_sections_truth_records(cfg, settings):
    only = _OnlySections(cfg, SIMULATED_SECTIONS)
    for name in ("run_02", "run_11"):  # low and high gear
        full = _run(cfg, settings, name, seed=4, duration_scale=0.02)
        part = _run(only, settings, name, seed=4, duration_scale=0.02)
        np.testing.assert_array_equal(part.table, full.table)
        np.testing.assert_array_equal(part.truth["TL"][0], full.truth["TL"][0])
        assert true_params(only, settings, full.gear) == true_params(cfg, settings, full.gear)


def test_editing_config_sections_the_simulator_ignores_leaves_truth_bytes_alone(
    tmp_path, cfg, settings
):
    def truth_bytes(config, name):
        out = make_campaign(
            config,
            settings,
            tmp_path / name,
            seed=5,
            fmt="csv.gz",
            duration_scale=0.02,
            runs=["run_11"],
            truth_float32=True,
        )
        return out.truth.read_bytes(), (tmp_path / name / "run_11.csv.gz").read_bytes()

    base = truth_bytes(cfg, "base")
    assert cfg.greybox.max_evaluations != 7 and cfg.filter.decimation != 5
    edited = cfg.replace(
        greybox={"max_evaluations": 7},
        filter={"decimation": 5},
        torque={"derivative_window": cfg.torque.derivative_window * 2},
        fit={"models": ["arx"], "arx": {"na": 1}},
        pump={"map": "code" if cfg.pump.map == "text" else "text"},
    )
    assert edited.hash() != cfg.hash()
    assert truth_bytes(edited, "edited") == base
    # A section it reads does change the truth (and what the truth records of it).
    geared = cfg.replace(gearbox={"ratio_high": cfg.gearbox.ratio_high * 1.1})
    changed = truth_bytes(geared, "geared")
    assert changed[0] != base[0] and changed[1] != base[1]
    assert read_artifact(
        tmp_path / "geared" / "truth.h5", "truth"
    ).config_hash == geared.section_hash("gearbox", "motor")


def test_settings_errors_are_one_line(tmp_path):
    from hstid.virtual.settings import default_settings_path

    text = default_settings_path().read_text()
    bad = tmp_path / "bad.toml"
    bad.write_text(text.replace("kp = 10.0", "kpp = 10.0"))
    with pytest.raises(ConfigError, match=r"unknown key 'governor.kpp'"):
        load_settings(bad)
    bad.write_text(text.replace("droop = 0.04", "droop = 4.0"))
    with pytest.raises(ConfigError, match=r"governor.droop' = 4.0 is out of range"):
        load_settings(bad)


def test_cli_writes_a_campaign_and_raises_input_errors(tmp_path):
    from hstid.cli.simulate import simulate

    app = typer.Typer()
    app.command("simulate")(simulate)

    @app.callback()
    def _root():
        pass

    runner = CliRunner()
    res = runner.invoke(
        app,
        [
            "simulate",
            "--out",
            str(tmp_path),
            "--duration-scale",
            "0.01",
            "--run",
            "run_01",
            "--effect",
            "delay:time=0.02",
            "--seed",
            "3",
        ],
    )
    assert res.exit_code == 0, res.output
    assert (tmp_path / "run_01.csv").exists() and (tmp_path / "truth.h5").exists()
    res = runner.invoke(
        app,
        ["simulate", "--out", str(tmp_path), "--duration-scale", "0.01", "--effect", "warp_drive"],
    )
    assert isinstance(res.exception, InputError) and "unknown effect 'warp_drive'" in str(
        res.exception
    )
    res = runner.invoke(app, ["simulate", "--out", str(tmp_path), "--format", "parquet"])
    assert res.exit_code == 2  # typer rejects a format outside the Enum
