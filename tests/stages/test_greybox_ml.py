"""The grey-box stage with ``--method ml``: greybox.h5 records the method and rebuilds bit for bit,
the skip key separates the methods, the JSON keeps the parameter names with their standard
errors, a wrong method is a one-line error (one run, two iterations: fast)."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from hstid.cli import app
from hstid.complete.model import validate_runs
from hstid.config import default_config_path, load_config
from hstid.io.artifacts import parent_record, read_artifact
from hstid.stages.common import read_run
from hstid.stages.greybox import (
    build_complete_model,
    greybox_skip_key,
    params_record,
    read_complete_model,
)
from hstid.stages.observe import observer_model
from hstid.stages.pipeline import prepare_runs

DATA = Path(__file__).resolve().parents[2] / "datasets" / "virtual-840"
runner = CliRunner()


@pytest.fixture(scope="module")
def run_09(tmp_path_factory):
    """Torque-stage and ingest-stage run 9, and the torque artifact's path."""
    work = tmp_path_factory.mktemp("work")
    (chain,) = prepare_runs([DATA / "run_09.csv.gz"], work, load_config(), through="torque")

    def data(c):
        return c.data if c.data is not None else read_run(c.path)

    return {"run_09": data(chain[2])}, {"run_09": data(chain[0])}, chain[2].path


@pytest.fixture(scope="module")
def ml_model(run_09, tmp_path_factory):
    runs, ingested, torque = run_09
    cfg = load_config().replace(greybox={"max_evaluations": 2})
    out = tmp_path_factory.mktemp("gb") / "greybox.h5"
    model = build_complete_model(
        runs, cfg, train=["run_09"], out_path=out, parents=[torque], method="ml", ingested=ingested
    )
    return model, cfg, out


def test_the_ml_model_records_its_method_and_rebuilds_bit_for_bit(run_09, ml_model):
    runs, ingested, torque = run_09
    fresh, cfg, out = ml_model
    assert fresh.method == "ml" and not fresh.skipped
    assert read_artifact(out, "greybox").attrs["method"] == "ml"
    again = build_complete_model(
        runs, cfg, train=["run_09"], out_path=out, parents=[torque], method="ml", ingested=ingested
    )
    assert again.skipped
    for rebuilt in (again, read_complete_model(out)):
        assert rebuilt.method == "ml"
        assert (
            rebuilt.result.params == fresh.result.params
            and rebuilt.result.pump == fresh.result.pump
        )
        a, b = fresh.simulate(runs["run_09"]), rebuilt.simulate(runs["run_09"])
        for signal in ("p", "omega_p", "omega_m"):
            assert np.array_equal(getattr(a, signal), getattr(b, signal))
        (va,), (vb,) = validate_runs(fresh, runs), validate_runs(rebuilt, runs)
        assert va.to_dict() == vb.to_dict()
        # The observer reads the same parameters and the estimate's own noises from either.
        a_obs, b_obs = (
            observer_model(cfg, 0.01, [runs["run_09"]], rebuilt),
            observer_model(cfg, 0.01, [runs["run_09"]], fresh),
        )
        assert np.array_equal(a_obs.effects, b_obs.effects)
        assert dataclasses.replace(a_obs, effects=None) == dataclasses.replace(b_obs, effects=None)


def test_the_skip_key_separates_the_methods_and_follows_the_observer_section_for_ml(
    run_09, tmp_path
):
    _, _, torque = run_09
    cfg = load_config()
    parents = [parent_record(torque, tmp_path / "greybox.h5")]
    sim, ml = (
        greybox_skip_key(parents, cfg, train=["run_09"]),
        greybox_skip_key(parents, cfg, train=["run_09"], method="ml"),
    )
    assert sim != ml
    noisier = cfg.replace(observer={"tl_std": 150.0})
    assert greybox_skip_key(parents, noisier, train=["run_09"]) == sim
    assert greybox_skip_key(parents, noisier, train=["run_09"], method="ml") != ml


def test_a_simulation_estimate_does_not_reuse_an_ml_artifact(run_09, ml_model, tmp_path):
    runs, _, torque = run_09
    _, cfg, out = ml_model
    copy = tmp_path / "greybox.h5"
    copy.write_bytes(out.read_bytes())
    other = build_complete_model(runs, cfg, train=["run_09"], out_path=copy, parents=[torque])
    assert not other.skipped and other.method == "simulation"
    assert read_artifact(copy, "greybox").attrs["method"] == "simulation"


def test_json_params_keep_their_names_with_standard_errors(ml_model):
    model, _, _ = ml_model
    params = params_record(model.result)
    r = model.result
    assert params["V"]["value"] == pytest.approx(
        r.estimates["V_over_beta"] * params["beta"]["value"]
    )
    for name in ("V", "J_mw", "mu_m", "mu_p"):
        assert set(params[name]) >= {"value", "units", "std_error", "identifiable"}
        source = "V_over_beta" if name == "V" else name
        assert params[name]["identifiable"] == (r.info["identifiable"][source] is None)
    assert "std_error" not in params["beta"]  # fixed: V/β is estimated with β at its config value


def test_an_unknown_method_is_a_one_line_error_before_any_work(tmp_path):
    work = tmp_path / "w"
    result = runner.invoke(
        app, ["greybox", str(DATA / "run_09.csv.gz"), "-w", str(work), "--method", "bayes"]
    )
    assert result.exit_code == 2
    assert (
        result.stderr.strip()
        == "hstid: error: --method: unknown method 'bayes' (choose from simulation, ml)"
    )
    assert not work.exists()


def test_greybox_json_says_the_method(tmp_path):
    out = tmp_path / "g.json"
    cfg = tmp_path / "c.toml"

    cfg.write_text(
        default_config_path().read_text().replace("max_evaluations = 60", "max_evaluations = 1")
    )
    result = runner.invoke(
        app,
        [
            "greybox",
            str(DATA / "run_09.csv.gz"),
            "-w",
            str(tmp_path / "w"),
            "--method",
            "ml",
            "--json",
            str(out),
            "--config",
            str(cfg),
        ],
    )
    assert result.exit_code == 0, result.output
    record = json.loads(out.read_text())
    assert record["method"] == "ml" and record["skipped"] is False
    assert {"V", "beta", "J_mw", "mu_m", "mu_p"} <= set(record["params"])
