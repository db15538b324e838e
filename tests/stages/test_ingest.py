"""Ingest: every format the thesis's workflow has, in SI, with missed reflexes repaired."""

from __future__ import annotations

from pathlib import Path

import h5py
import numpy as np
import pytest
import scipy.io

from conftest import COLUMNS, write_csv
from hstid.config import default_config
from hstid.errors import InputError
from hstid.io.checks import check_and_convert
from hstid.io.readers import read_runs
from hstid.stages import ingest_files, read_run
from hstid.units import PA_PER_BAR, RAD_S_PER_RPM


def _ingest_one(path: Path, **kw):
    cfg = kw.pop("config", default_config())
    (raw,) = read_runs(path, cfg.ingest.columns)
    return check_and_convert(raw, cfg, **kw)


def test_canonical_csv_becomes_si(csv_run, run_frame):
    run = _ingest_one(csv_run)
    assert run.name == "run_01"
    np.testing.assert_allclose(run.t, run_frame.t)
    np.testing.assert_allclose(run.signals["p"], run_frame.p * PA_PER_BAR)
    np.testing.assert_allclose(run.signals["omega_p"], run_frame.n_p * RAD_S_PER_RPM)
    np.testing.assert_allclose(run.signals["i_m"], run_frame.i_m)
    assert run.meta["fs_hz"] == 1000.0
    assert run.meta["gear"] == "low" and run.meta["n_m_shaft"] == "motor"


def test_gz_xlsx_mat5_and_mat73_read_the_same(tmp_path, run_frame):
    ref = _ingest_one(write_csv(run_frame, tmp_path / "run_02.csv"))
    gz = _ingest_one(write_csv(run_frame, tmp_path / "run_02.csv.gz"))
    xlsx_path = tmp_path / "run_02.xlsx"
    run_frame.head(1500).to_excel(xlsx_path, index=False)
    xlsx = _ingest_one(xlsx_path)
    mat5 = tmp_path / "umu_all_fix.mat"
    matrix = run_frame.to_numpy()
    scipy.io.savemat(mat5, {"umu_01": matrix, "umu_02": matrix[:2000], "note": np.ones((2, 2))})
    mat73 = tmp_path / "umu_73.mat"
    _write_mat73(mat73, {"umu_09": matrix})
    np.testing.assert_array_equal(gz.signals["p"], ref.signals["p"])
    np.testing.assert_allclose(xlsx.signals["p"], ref.signals["p"][:1500])
    runs5 = read_runs(mat5)
    assert [r.name for r in runs5] == ["umu_01", "umu_02"]
    assert runs5[1].n_rows == 2000 and runs5[0].file_format == "mat-v5"
    (r73,) = read_runs(mat73)
    assert r73.name == "umu_09" and r73.file_format == "mat-v7.3"
    np.testing.assert_array_equal(r73.columns["p"], run_frame.p.to_numpy())


def _write_mat73(path: Path, variables: dict[str, np.ndarray]) -> None:
    """A MATLAB v7.3 file as MATLAB writes it: 512-byte text header, column-major datasets."""
    with h5py.File(path, "w", userblock_size=512) as f:
        for name, m in variables.items():
            f.create_dataset(name, data=np.asarray(m).T)
            f[name].attrs["MATLAB_class"] = np.bytes_("double")
    with open(path, "r+b") as f:
        f.write(
            b"MATLAB 7.3 MAT-file, Platform: GLNXA64, Created on: Mon Dec 14 2026 HDF5 schema 1.00 .".ljust(
                116
            )
        )


def test_column_map_and_milliampere_units(tmp_path, run_frame):
    cfg = default_config()
    names = dict(
        t="Time [s]",
        p_return="P2 [bar]",
        p="P1 [bar]",
        i_p="I1 [mA]",
        i_m="I2 [mA]",
        n_p="n1 [rpm]",
        n_m="n2 [rpm]",
    )
    frame = run_frame.copy()
    frame["i_p"] *= 1000
    frame["i_m"] *= 1000
    frame.columns = [names[c] for c in COLUMNS]
    path = write_csv(frame, tmp_path / "ms5050.csv")
    cfg = cfg.replace(ingest={"columns": names, "column_units": {"i_p": "mA", "i_m": "mA"}})
    run = _ingest_one(path, config=cfg)
    np.testing.assert_allclose(run.signals["i_p"], run_frame.i_p)


def test_missed_reflexes_are_repaired_and_counted(tmp_path, run_frame):
    frame = run_frame.copy()
    frame.loc[1200:1299, "n_m"] *= 0.5  # one missed reflex: a held value at half speed
    frame.loc[3000:3199, "n_p"] *= 0.6  # two held values low, then recovery
    run = _ingest_one(write_csv(frame, tmp_path / "run_03.csv"))
    assert run.meta["reflex_repairs"] == {
        "n_p": {"events": 1, "samples": 200},
        "n_m": {"events": 1, "samples": 100},
    }
    np.testing.assert_allclose(
        run.signals["omega_m"][1200:1300], run_frame.n_m[1199] * RAD_S_PER_RPM
    )


def test_drive_shaft_speed_becomes_motor_speed_with_the_gear_ratio(csv_run, run_frame):
    low = _ingest_one(csv_run, n_m_shaft="drive_shaft")
    high = _ingest_one(csv_run, n_m_shaft="drive_shaft", gear="high")
    np.testing.assert_allclose(low.signals["omega_m"], run_frame.n_m * RAD_S_PER_RPM * 5.17)
    np.testing.assert_allclose(high.signals["omega_m"], run_frame.n_m * RAD_S_PER_RPM * 1.67)


def test_time_rounded_by_a_text_file_is_accepted(tmp_path, run_frame):
    frame = run_frame.copy()
    frame["t"] = np.round(
        frame["t"] + 1e-4 * np.random.default_rng(1).uniform(-1, 1, len(frame)), 3
    )
    _ingest_one(write_csv(frame, tmp_path / "run_04.csv"))


def test_stage_gears_from_the_campaign_and_skips_unchanged(tmp_path, run_frame):
    files = [write_csv(run_frame, tmp_path / f"run_{k}.csv") for k in ("09", "10")]
    work = tmp_path / "w"
    first = ingest_files(files, work)
    assert [r.skipped for r in first] == [False, False]
    assert read_run(first[1].path).meta["gear"] == "high"
    second = ingest_files(files, work)
    assert [r.skipped for r in second] == [True, True]
    assert (
        ingest_files(files, work, gear="low")[1].skipped is False
    )  # the option changes the output
    assert ingest_files(files, work, force=True)[0].skipped is False


def test_changed_source_is_reingested(tmp_path, run_frame):
    path = write_csv(run_frame, tmp_path / "run_01.csv")
    work = tmp_path / "w"
    ingest_files([path], work)
    write_csv(run_frame.assign(p=run_frame.p + 1), path)
    (r,) = ingest_files([path], work)
    assert not r.skipped
    np.testing.assert_allclose(read_run(r.path).signals["p"], (run_frame.p + 1) * PA_PER_BAR)


def test_a_bad_file_among_good_ones_writes_nothing(tmp_path, run_frame):
    good = write_csv(run_frame, tmp_path / "run_01.csv")
    bad = write_csv(
        run_frame.assign(p=np.where(np.arange(len(run_frame)) == 7, np.nan, run_frame.p)),
        tmp_path / "run_02.csv",
    )
    with pytest.raises(InputError, match="row 9"):
        ingest_files([good, bad], tmp_path / "w")
    assert not (tmp_path / "w").exists()


def test_duplicate_run_names_are_refused(tmp_path, run_frame):
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    files = [write_csv(run_frame, tmp_path / d / "run_01.csv") for d in "ab"]
    with pytest.raises(InputError, match="run name 'run_01' is also given by"):
        ingest_files(files, tmp_path / "w")


def test_to_pandas_names_units(csv_run):
    df = _ingest_one(csv_run).to_pandas()
    assert list(df.columns) == [
        "p_return [Pa]",
        "p [Pa]",
        "i_p [A]",
        "i_m [A]",
        "omega_p [rad/s]",
        "omega_m [rad/s]",
    ]
    assert df.index.name == "t [s]"


def test_same_bytes_under_another_path_are_reingested_so_lineage_stays_true(tmp_path, run_frame):
    from hstid.io.artifacts import lineage

    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    first = write_csv(run_frame, tmp_path / "a" / "run_01.csv")
    work = tmp_path / "w"
    ingest_files([first], work)
    moved = first.rename(tmp_path / "b" / "run_01.csv")
    (r,) = ingest_files([moved], work)
    assert not r.skipped
    assert [n["status"] for n in lineage(r.path)] == ["root", "ok"]
    assert read_run(r.path).meta["source"] == str(moved)
