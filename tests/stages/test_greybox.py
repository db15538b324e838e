"""The grey-box stage's reuse of ``greybox.h5``: skip key, and a model rebuilt from the arrays
that simulates bit for bit like the estimated one (one run, few evaluations: fast)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from hstid.complete.model import validate_runs
from hstid.config import load_config
from hstid.io.artifacts import ParentRecord, parent_record
from hstid.stages.common import read_run
from hstid.stages.greybox import build_complete_model, greybox_skip_key, read_complete_model
from hstid.stages.pipeline import prepare_runs

DATA = Path(__file__).resolve().parents[2] / "datasets" / "virtual-840"


@pytest.fixture(scope="module")
def run_09(tmp_path_factory):
    """The torque-stage run 9 and its artifact's path."""
    work = tmp_path_factory.mktemp("work")
    (chain,) = prepare_runs([DATA / "run_09.csv.gz"], work, load_config(), through="torque")
    return {
        "run_09": chain[2].data if chain[2].data is not None else read_run(chain[2].path)
    }, chain[2].path


def _build(runs, torque, cfg, out, **kw):
    return build_complete_model(runs, cfg, train=["run_09"], out_path=out, parents=[torque], **kw)


@pytest.mark.parametrize("tl_source", ["consistent", "model"])
def test_a_rebuilt_model_simulates_bit_for_bit_like_the_estimated_one(run_09, tmp_path, tl_source):
    runs, torque = run_09
    cfg = load_config().replace(greybox={"max_evaluations": 4, "tl_source": tl_source})
    fresh = _build(runs, torque, cfg, tmp_path / "greybox.h5")
    assert not fresh.skipped and (fresh.tl_model is not None) == (tl_source == "model")
    again = _build(runs, torque, cfg, tmp_path / "greybox.h5")
    assert again.skipped and again.path == tmp_path / "greybox.h5"
    for rebuilt in (again, read_complete_model(tmp_path / "greybox.h5")):
        assert (
            rebuilt.result.params == fresh.result.params
            and rebuilt.result.pump == fresh.result.pump
        )
        assert (
            rebuilt.consistent_T_L,
            rebuilt.derivative_window,
            rebuilt.derivative_polyorder,
            rebuilt.tl_family,
            rebuilt.tl_inputs,
        ) == (
            fresh.consistent_T_L,
            fresh.derivative_window,
            fresh.derivative_polyorder,
            fresh.tl_family,
            fresh.tl_inputs,
        )
        a, b = fresh.simulate(runs["run_09"]), rebuilt.simulate(runs["run_09"])
        for signal in ("p", "omega_p", "omega_m"):
            assert np.array_equal(getattr(a, signal), getattr(b, signal))
        (va,), (vb,) = validate_runs(fresh, runs), validate_runs(rebuilt, runs)
        assert va.to_dict() == vb.to_dict()
        assert rebuilt.result.to_dict() == fresh.result.to_dict()


def test_the_skip_key_follows_only_what_the_model_reads(run_09, tmp_path):
    _, torque = run_09
    cfg = load_config()
    parents = [parent_record(torque, tmp_path / "greybox.h5")]
    key = greybox_skip_key(parents, cfg, train=["run_09"])
    # Orders of families not in the loop (the Td model is NARX, TL consistent), a filter or
    # motor-map setting (they reach the model only through the torque artifacts' SHA-256).
    for edit in (
        {"fit": {"arx": {"na": 2}, "armax": {"na": 2}, "tl_inputs": ["D_m", "omega_m"]}},
        {"filter": {"decimation": 5}},
        {
            "motor": {
                "map": {
                    "displacement_cm3_per_rev": [
                        161.0,
                        *load_config().motor.map.displacement_cm3_per_rev[1:],
                    ]
                }
            }
        },
    ):
        assert greybox_skip_key(parents, cfg.replace(**edit), train=["run_09"]) == key, edit
    # What the model reads: the Td family's orders, [greybox], a friction, the derivative of
    # the consistent TL, the hose; with a TL model in the loop, its orders and inputs.
    edits = [
        {"fit": {"narx": {"max_terms": 9}}},
        {"fit": {"td_inputs": ["D_p", "omega_p"]}},
        {"greybox": {"max_evaluations": 5}},
        {"friction": {"pump_viscous": 9.0}},
        {"torque": {"derivative_window": 0.2}},
        {"hose": {"bore": 0.026}},
    ]
    for edit in edits:
        assert greybox_skip_key(parents, cfg.replace(**edit), train=["run_09"]) != key, edit
    model_tl = cfg.replace(greybox={"tl_source": "model"})
    assert greybox_skip_key(
        parents, model_tl.replace(fit={"armax": {"na": 2}}), train=["run_09"]
    ) != greybox_skip_key(parents, model_tl, train=["run_09"])
    other = [ParentRecord(path=parents[0].path, sha256="0" * 64, schema=parents[0].schema)]
    assert greybox_skip_key(other, cfg, train=["run_09"]) != key  # another torque artifact
    assert greybox_skip_key(parents, cfg, train=["run_05"]) != key


def test_without_parents_the_model_is_always_estimated(run_09, tmp_path):
    runs, torque = run_09
    cfg = load_config().replace(greybox={"max_evaluations": 2})
    out = tmp_path / "greybox.h5"
    assert not _build(runs, torque, cfg, out).skipped
    assert not build_complete_model(
        runs, cfg, train=["run_09"], out_path=out
    ).skipped  # nothing identifies the inputs
