"""``[greybox.effects]``: effects of :mod:`hstid.physics.effects` switched on in the complete model
from the machine config, checked like every key, honoured by greybox/validate (estimated with
them, recorded in ``greybox.h5``, rebuilt bit for bit), by the observer, by discovery's nominal
model, and written back by ``discover --write-config`` (one run, few evaluations: fast)."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from conftest import synthetic_run, write_csv
from typer.testing import CliRunner

from hstid.cli import app
from hstid.complete.estimation import GreyBoxSpec, estimate_greybox
from hstid.complete.observer import delayed_command, observer_transition
from hstid.complete.runs import observer_inputs
from hstid.config import (
    config_from_dict,
    config_text_with_effects,
    default_config,
    default_config_path,
    load_config,
)
from hstid.configure import hst_params_from_config
from hstid.io.artifacts import parent_record, read_artifact
from hstid.physics.effects import Leakage, ReliefValve, effect_vector
from hstid.stages.common import read_run
from hstid.stages.discover import discovered_config_text
from hstid.stages.greybox import build_complete_model, greybox_skip_key, read_complete_model
from hstid.stages.observe import observer_model
from hstid.stages.pipeline import prepare_runs
from hstid.complete.discovery import configured_effects

DATA = Path(__file__).resolve().parents[2] / "datasets" / "virtual-840"
#: Cracks inside run 9's pressure range (its high side reaches about 190 bar).
RELIEF = {"relief_valve": {"p_crack_bar": 150.0, "gain": 1.4e-9}}
runner = CliRunner()


def _config_file(tmp_path: Path, table: str, name: str = "c.toml") -> Path:
    path = tmp_path / name
    path.write_text(default_config_path().read_text() + "\n[greybox.effects]\n" + table + "\n")
    return path


def _csv(tmp_path: Path) -> Path:
    return write_csv(synthetic_run(n=2000), tmp_path / "run_01.csv")


# --------------------------------------------------------------------------- the table in the config


def test_a_good_table_switches_its_effects_on_with_the_defaults_for_what_it_leaves_out(tmp_path):
    cfg = load_config(
        _config_file(
            tmp_path, "relief_valve = { p_crack_bar = 260.0, gain = 1.4e-9 }\nleakage = {}"
        )
    )
    assert cfg.greybox.effects == {
        "relief_valve": {"p_crack_bar": 260.0, "gain": 1.4e-9},
        "leakage": {},
    }
    assert cfg.greybox.effect_objects() == [ReliefValve(p_crack_bar=260.0, gain=1.4e-9), Leakage()]
    result = runner.invoke(
        app,
        [
            "ingest",
            str(_csv(tmp_path)),
            "-w",
            str(tmp_path / "w"),
            "--config",
            str(tmp_path / "c.toml"),
        ],
    )
    assert result.exit_code == 0, result.output


@pytest.mark.parametrize(
    ("table", "message"),
    [
        (
            "relif_valve = { p_crack_bar = 260.0 }",
            "unknown key 'greybox.effects.relif_valve': not an effect (known: swashplate_lag,",
        ),
        (
            "relief_valve = { p_crak_bar = 260.0 }",
            "unknown key 'greybox.effects.relief_valve.p_crak_bar': "
            "effect 'relief_valve' has the parameters p_crack_bar, gain",
        ),
        (
            "relief_valve = { p_crack_bar = 900.0 }",
            "key 'greybox.effects.relief_valve.p_crack_bar' = 900.0 is out of range [50, 600] bar",
        ),
        (
            'relief_valve = { gain = "high" }',
            "key 'greybox.effects.relief_valve.gain' must be a number, got the string 'high'",
        ),
        ("relief_valve = 260.0", "key 'greybox.effects.relief_valve' must be a table, got float"),
    ],
)
def test_a_bad_table_is_one_line_naming_the_file_and_the_key(tmp_path, table, message):
    cfg = _config_file(tmp_path, table)
    result = runner.invoke(
        app, ["ingest", str(_csv(tmp_path)), "-w", str(tmp_path / "w"), "--config", str(cfg)]
    )
    assert result.exit_code == 2
    line = result.stderr.strip()
    assert "\n" not in line and line.startswith(f"hstid: error: {cfg}: ") and message in line
    assert not (tmp_path / "w").exists()


def test_an_empty_table_is_an_absent_one(tmp_path):
    empty = load_config(_config_file(tmp_path, ""))
    assert empty.greybox.effects is None and empty.greybox.effect_objects() == []
    assert empty.hash() == default_config().hash()


def test_the_skip_key_follows_the_table(tmp_path):
    torque = tmp_path / "torque.h5"
    torque.write_bytes(b"stand-in for a torque artifact")
    parents = [
        parent_record(torque, tmp_path / "greybox.h5", sha256="0" * 64, schema="hstid.torque/1")
    ]
    base = default_config()
    key = greybox_skip_key(parents, base, train=["run_09"])
    assert greybox_skip_key(parents, base.replace(greybox={"effects": {}}), train=["run_09"]) == key
    with_relief = base.replace(greybox={"effects": RELIEF})
    assert greybox_skip_key(parents, with_relief, train=["run_09"]) != key
    moved = base.replace(
        greybox={"effects": {"relief_valve": {"p_crack_bar": 151.0, "gain": 1.4e-9}}}
    )
    assert greybox_skip_key(parents, moved, train=["run_09"]) not in (
        key,
        greybox_skip_key(parents, with_relief, train=["run_09"]),
    )


# --------------------------------------------------------------------------- the complete model


@pytest.fixture(scope="module")
def run_09(tmp_path_factory):
    """The torque-stage run 9, its artifact, and the complete model estimated with RELIEF on
    (three evaluations), written to ``greybox.h5``."""
    work = tmp_path_factory.mktemp("work")
    (chain,) = prepare_runs([DATA / "run_09.csv.gz"], work, load_config(), through="torque")
    runs = {"run_09": chain[2].data if chain[2].data is not None else read_run(chain[2].path)}
    cfg = load_config().replace(greybox={"max_evaluations": 3, "effects": RELIEF})
    model = build_complete_model(
        runs, cfg, train=["run_09"], out_path=work / "greybox.h5", parents=[chain[2].path]
    )
    return SimpleNamespace(
        runs=runs, torque=chain[2].path, cfg=cfg, model=model, path=work / "greybox.h5"
    )


def test_the_model_is_estimated_as_with_the_effect_passed_explicitly(run_09):
    m, cfg = run_09.model, run_09.cfg
    explicit = estimate_greybox(
        [m.inputs(run_09.runs["run_09"])],
        hst_params_from_config(cfg),
        GreyBoxSpec(tuple(cfg.greybox.free)),
        td_model=m.td_model,
        td_inputs=m.td_inputs,
        effects=["relief_valve:p_crack_bar=150,gain=1.4e-9"],
        max_nfev=3,
        substeps=cfg.greybox.substeps,
    )
    assert m.effects == ["relief_valve"]
    assert np.array_equal(
        m.result.effect_vector, effect_vector([ReliefValve(p_crack_bar=150.0, gain=1.4e-9)])
    )
    assert explicit.estimates == m.result.estimates


def test_the_effect_changes_the_simulation(run_09):
    m, run = run_09.model, run_09.runs["run_09"]
    without = dataclasses.replace(
        m, result=dataclasses.replace(m.result, effect_vector=effect_vector())
    )
    p_with, p_without = m.simulate(run).p, without.simulate(run).p
    assert np.max(p_with) < np.max(p_without) - 1e5  # the valve cuts the peaks by more than 1 bar


def test_greybox_h5_records_the_effects_and_rebuilds_bit_for_bit(run_09):
    m, run = run_09.model, run_09.runs["run_09"]
    attrs = read_artifact(run_09.path, "greybox").attrs
    assert [(e["name"], e["values"], e["units"]["gain"]) for e in attrs["effects"]] == [
        ("relief_valve", RELIEF["relief_valve"], "m3/(s*Pa)")
    ]
    again = build_complete_model(
        run_09.runs, run_09.cfg, train=["run_09"], out_path=run_09.path, parents=[run_09.torque]
    )
    for rebuilt in (again, read_complete_model(run_09.path)):
        assert rebuilt.skipped and rebuilt.effects == ["relief_valve"]
        assert np.array_equal(rebuilt.result.effect_vector, m.result.effect_vector)
        a, b = m.simulate(run), rebuilt.simulate(run)
        for signal in ("p", "omega_p", "omega_m"):
            assert np.array_equal(getattr(a, signal), getattr(b, signal))


def test_the_observer_acts_with_the_models_effects(run_09):
    run = run_09.runs["run_09"]
    with_effect = observer_model(run_09.cfg, 1.0 / run.fs, [run], run_09.model)
    assert np.array_equal(with_effect.effects_si(), run_09.model.result.effect_vector)
    nominal = observer_model(
        run_09.cfg, 1.0 / run.fs, [run]
    )  # no complete model: the config's effects
    assert np.array_equal(
        nominal.effects_si(), effect_vector([ReliefValve(p_crack_bar=150.0, gain=1.4e-9)])
    )
    off = dataclasses.replace(with_effect, effects=None)
    inputs = observer_inputs(run)
    x = np.array(
        [run.signals["omega_p"][0], run.signals["omega_m"][0], 250e5, 300.0, 300.0]
    )  # above the cracking pressure
    p_on = observer_transition(x, 0, with_effect.transition_args(inputs))[2]
    p_off = observer_transition(x, 0, off.transition_args(inputs))[2]
    assert p_on < p_off


def test_the_observer_reads_a_delayed_pump_command():
    d = np.arange(10.0)
    assert np.allclose(delayed_command(d, 0.02, 0.01), np.r_[0.0, 0.0, d[:-2]], rtol=0.0, atol=1e-9)
    assert np.allclose(
        delayed_command(d, 0.015, 0.01), np.r_[0.0, 0.0, d[:-2] + 0.5], rtol=0.0, atol=1e-9
    )
    assert delayed_command(d, 0.0, 0.01) is d


def test_observe_refuses_an_effect_it_cannot_act_with_before_work(tmp_path):
    cfg = _config_file(tmp_path, "swashplate_lag = { tau = 0.1 }")
    result = runner.invoke(
        app,
        [
            "observe",
            str(_csv(tmp_path)),
            "-w",
            str(tmp_path / "w"),
            "--config",
            str(cfg),
            "--train",
            "run_01",
        ],
    )
    assert result.exit_code == 2
    line = result.stderr.strip()
    assert (
        "\n" not in line
        and f"{cfg}: [greybox.effects] swashplate_lag: hstid observe cannot act with it" in line
    )
    assert not (tmp_path / "w").exists()


# --------------------------------------------------------------------------- discovery


def test_discovery_starts_from_the_configured_effects_with_every_parameter():

    cfg = default_config().replace(
        greybox={"effects": {"relief_valve": {"p_crack_bar": 260.0}, "leakage": {}}}
    )
    assert configured_effects(cfg, {}) == {
        "relief_valve": {"p_crack_bar": 260.0, "gain": 1.5e-9},
        "leakage": {"coeff": 1e-11},
    }
    # a parameter named in [greybox] free starts from the table and goes on at its estimate
    assert configured_effects(cfg, {"relief_valve.gain": 2e-9})["relief_valve"] == {
        "p_crack_bar": 260.0,
        "gain": 2e-9,
    }
    assert configured_effects(default_config(), {}) == {}


def test_the_written_config_keeps_the_comments_and_holds_the_effects_exactly(tmp_path):
    found = {"relief_valve": {"p_crack_bar": 260.00412345678, "gain": 1.4312345678e-9}}
    report = SimpleNamespace(
        accepted=["relief_valve"],
        train=["run_09", "run_12"],
        held_out=["run_05", "run_11"],
        effect_values=found,
    )
    text = discovered_config_text(report, default_config())
    original = default_config_path().read_text()
    assert text.startswith(
        original
    )  # every line and comment of the base config, the table after them
    out = tmp_path / "out.toml"
    out.write_text(text)
    cfg = load_config(out)
    assert cfg.greybox.effects == found
    rest = cfg.to_dict()
    del rest["greybox"]["effects"]
    assert config_from_dict(rest).hash() == default_config().hash()  # nothing else changed
    # written again over a config that has the table: replaced where it stands, not repeated
    again = config_text_with_effects(text, {"leakage": {"coeff": 3e-11}})
    assert (
        again.count("[greybox.effects]") == 2 and again.count("\n[greybox.effects]") == 1
    )  # the commented example and the table
    assert load_config_text(tmp_path, again).greybox.effects == {"leakage": {"coeff": 3e-11}}


def load_config_text(tmp_path: Path, text: str):
    path = tmp_path / "again.toml"
    path.write_text(text)
    return load_config(path)


def test_an_inline_effects_table_cannot_be_written_back():
    inline = (
        default_config_path()
        .read_text()
        .replace("substeps = 4\n", "substeps = 4\neffects = { leakage = { coeff = 1e-11 } }\n", 1)
    )
    with pytest.raises(ValueError, match="does not read back"):
        config_text_with_effects(inline, RELIEF)


@pytest.mark.parametrize("target", ["folder", "inline"])
def test_discover_refuses_a_config_it_cannot_write_before_work(tmp_path, target):
    cfg_args = []
    out = tmp_path / "out.toml"
    if target == "folder":
        out.mkdir()
        expected = f"{out}: is a folder; give a file name"
    else:
        inline = tmp_path / "inline.toml"
        inline.write_text(
            default_config_path()
            .read_text()
            .replace("substeps = 4\n", "substeps = 4\neffects = { leakage = {} }\n", 1)
        )
        cfg_args = ["--config", str(inline)]
        expected = f"--write-config: {inline}: the config with the effects does not read back"
    result = runner.invoke(
        app,
        [
            "discover",
            str(_csv(tmp_path)),
            "-w",
            str(tmp_path / "w"),
            "--write-config",
            str(out),
            *cfg_args,
        ],
    )
    assert result.exit_code == 2, result.output
    line = result.stderr.strip()
    assert "\n" not in line and expected in line
    assert not (tmp_path / "w").exists()


@pytest.mark.parametrize("command", ["greybox", "validate", "observe"])
@pytest.mark.parametrize(
    "effects, free, expected",
    [
        ("swashplate_lag = { tau = 0.1 }", None, "cannot act with it"),
        (
            "relief_valve = { p_crack_bar = 260.0 }",
            '["V_over_beta", "relief_valve.p_crack_bar"]',
            "holds the effects at their [greybox.effects] values",
        ),
    ],
)
def test_the_ml_estimate_refuses_effects_it_cannot_honour_before_work(
    tmp_path, command, effects, free, expected
):
    cfg = _config_file(tmp_path, effects)
    if free is not None:
        text = cfg.read_text()
        start = text.index("\nfree = [") + 1
        end = text.index("\n", start)
        cfg.write_text(text[:start] + f"free = {free}" + text[end:])
    result = runner.invoke(
        app,
        [
            command,
            str(_csv(tmp_path)),
            "-w",
            str(tmp_path / "w"),
            "--config",
            str(cfg),
            "--train",
            "run_01",
            "--method",
            "ml",
        ],
    )
    assert result.exit_code == 2, result.output
    line = result.stderr.strip()
    assert "\n" not in line and expected in line, line
    assert not (tmp_path / "w").exists()
