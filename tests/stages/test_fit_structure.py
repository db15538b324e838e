"""``fit``'s structure selection per family: the keys a ``[fit.<family>]`` table lists in
``select`` are chosen on the training runs alone, recorded in the summary, the artifact and
the JSON; tables without ``select`` keep their orders."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from typer.testing import CliRunner

from hstid.cli import app
from hstid.config import default_config, load_config
from hstid.data import Run
from hstid.errors import ConfigError
from hstid.stages.fit import fit_torque_models, read_fit_report

runner = CliRunner()


def _arx_run(name: str, seed: int, n: int = 1500) -> Run:
    """Td and TL from ARX systems (na = nb = 2, nk = 1) of (D_p, dp) and (D_m, dp)."""
    rng = np.random.default_rng(seed)
    d_p, d_m, dp = rng.standard_normal((3, n))
    t_d, t_l = np.zeros(n), np.zeros(n)
    for k in range(2, n):
        t_d[k] = (
            1.2 * t_d[k - 1]
            - 0.5 * t_d[k - 2]
            + 0.8 * d_p[k - 1]
            + 0.4 * d_p[k - 2]
            + 0.3 * dp[k - 1]
        )
        t_l[k] = 0.7 * t_l[k - 1] + 0.5 * d_m[k - 1] + 0.2 * dp[k - 1] + 0.2 * dp[k - 2]
    signals = {"D_p": d_p, "D_m": d_m, "dp": dp}
    signals["T_d"] = t_d + 0.01 * rng.standard_normal(n)
    signals["T_L"] = t_l + 0.01 * rng.standard_normal(n)
    return Run(name, 0.01 * np.arange(n), signals)


def _config(**families):
    cfg = default_config()
    fit = replace(cfg.fit, models=list(families))
    for family, select in families.items():
        fit = replace(fit, **{family: replace(getattr(fit, family), select=select)})
    return replace(cfg, fit=fit)


@pytest.fixture(scope="module")
def chosen():
    """The selection with the scored run held out as measured, and with it replaced."""
    cfg = _config(arx=["na", "nb", "nk"], oe=["nb", "nf", "nk"])
    train = _arx_run("run_09", seed=1)
    held_out = [_arx_run("run_05", seed=2), _arx_run("run_05", seed=3)]
    rng = np.random.default_rng(4)
    for key in held_out[1].signals:
        held_out[1].signals[key] = 50 * rng.standard_normal(train.n_samples)
    return [
        fit_torque_models({"run_09": train, "run_05": other}, cfg, train=["run_09"])
        for other in held_out
    ]


def test_selection_recovers_the_arx_orders_and_delay(chosen):
    sel = chosen[0].summaries["T_d"]["arx"]["selection"]
    assert sel["chosen"] == {"na": 2, "nb": 2, "nk": 1}
    assert chosen[0].summaries["T_d"]["arx"]["orders"]["na"] == 2
    assert sel["holdout_fraction"] == 0.3 and len(sel["candidates"]) == 96
    assert chosen[0].summaries["T_d"]["oe"]["selection"]["nk_from"] == "arx search"
    assert chosen[0].summaries["T_d"]["oe"]["orders"]["nk"] == [1, 1]


def test_selection_never_reads_the_scored_runs(chosen):
    a, b = chosen
    for target in ("T_d", "T_L"):
        for family in ("arx", "oe"):
            assert (
                a.summaries[target][family]["selection"] == b.summaries[target][family]["selection"]
            )
    assert a.score("run_05", "T_d", "arx").rmse != b.score("run_05", "T_d", "arx").rmse


def test_a_table_without_select_keeps_its_orders():
    cfg = _config(arx=None)
    report = fit_torque_models({"run_09": _arx_run("run_09", seed=1)}, cfg)
    summary = report.summaries["T_d"]["arx"]
    assert "selection" not in summary
    assert (summary["orders"]["na"], summary["orders"]["nk"]) == (3, [0, 0])  # [fit.arx]


def test_the_choice_is_stored_in_the_artifact_and_printed(tmp_path):
    cfg = _config(narx=["degree", "output_degree"])
    out = tmp_path / "fit.h5"
    run = _arx_run("run_09", seed=1, n=800)
    report = fit_torque_models({"run_09": run}, cfg, out_path=out)
    sel = report.summaries["T_d"]["narx"]["selection"]
    assert {c["ny"] for c in sel["candidates"]} == {3}  # the table's, in the config's names
    assert {(c["degree"], c["output_degree"]) for c in sel["candidates"]} >= {(1, 1), (3, 3)}
    assert read_fit_report(out).summaries["T_d"]["narx"]["selection"] == sel


def test_select_and_output_degree_are_checked(tmp_path):
    base = 'base = "valmet-840"\n'
    path = tmp_path / "m.toml"
    path.write_text(base + '[fit.arx]\nselect = ["nc"]\n')
    with pytest.raises(ConfigError, match="select"):
        load_config(path)
    path.write_text(base + "[fit.narx]\noutput_degree = 3\n")
    with pytest.raises(ConfigError, match="output_degree"):
        load_config(path)
    path.write_text(base + '[fit.narx]\ndegree = 3\noutput_degree = 3\nselect = ["ny"]\n')
    narx = load_config(path).fit.narx
    assert (narx.output_degree, narx.select) == (3, ["ny"])
    assert default_config().fit.arx.select is None


def test_fit_help_names_select():
    result = runner.invoke(app, ["fit", "--help"], env={"COLUMNS": "80"})
    assert "select" in result.output
