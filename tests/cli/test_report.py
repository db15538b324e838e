"""``hstid report``: a workdir summarised in Markdown, HTML and JSON (fast: two bundled runs
cut to 20 s, an ARX fit, a grey-box estimate of 4 evaluations validated at one horizon, the
fit applied to a run)."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest
from typer.testing import CliRunner

from conftest import short_bundled_runs, short_greybox_config
from hstid.cli import app

runner = CliRunner()


def _ok(args: list[str]):
    result = runner.invoke(app, args)
    assert result.exit_code == 0, result.output
    return result


@pytest.fixture(scope="module")
def work(tmp_path_factory):
    """The workdir, and the JSON of the fit and of the validation made in it."""
    root = tmp_path_factory.mktemp("report")
    files = short_bundled_runs(root / "raw")
    w = root / "w"
    _ok(["fit", *files, "-w", str(w), "--models", "arx", "--json", str(root / "fit.json"), "-q"])
    config = short_greybox_config(root)
    # Plots outside the workdir: the report draws the validation's itself.
    args = ["validate", *files, "-w", str(w), "-c", config, "--horizon", "0.1"]
    _ok([*args, "--plots", str(root / "elsewhere"), "--json", str(root / "validate.json"), "-q"])
    _ok(["apply", str(w / "run_09" / "fit-arx.h5"), files[0], "-w", str(w), "-q"])
    return {
        "w": w,
        "fit": json.loads((root / "fit.json").read_text()),
        "validate": json.loads((root / "validate.json").read_text()),
    }


def test_the_summary_holds_runs_scores_models_and_provenance(work):
    summary = json.loads(_ok(["report", str(work["w"]), "--json", "-"]).stdout)
    runs = {r["run"]: r for r in summary["runs"]}
    assert set(runs) == {"run_05", "run_09"}
    assert runs["run_05"]["duration_s"] == pytest.approx(20.0, abs=0.01)
    assert runs["run_05"]["gear"] == "low" and runs["run_05"]["file"].endswith("run_05.csv.gz")
    (fit,) = summary["fits"]
    assert fit["families"] == ["arx"] and fit["train"] == ["run_09"]
    assert fit["scores"]["run_05"]["T_d"]["arx"] == work["fit"]["scores"]["run_05"]["T_d"]["arx"]
    (g,) = summary["greybox"]
    assert g["estimates"]["J_mw"]["std_error"] > 0 and "note" in g["estimates"]["J_mw"]
    assert "lower bound" in g["sigma_note"]
    assert all(abs(c["r"]) > 0.9 and len(c["pair"]) == 2 for c in g["correlated"])
    (v,) = summary["validate"]
    assert v["scores"]["run_05"]["p"] == work["validate"]["run_05"]["p"]
    (a,) = summary["apply"]
    assert a["run"] == "run_05" and a["model"]["kind"] == "fit"
    stages = {x["path"]: x["schema"] for x in summary["artifacts"]}
    assert stages["run_09/greybox.h5"] == "hstid.greybox/1" and all(
        x["created_utc"] and x["command"].startswith("hstid ") for x in summary["artifacts"]
    )
    assert summary["report"]["markdown"].endswith("report.md")


def test_the_report_links_every_plot_and_draws_the_missing_ones(work, tmp_path):
    out = tmp_path / "rep"
    _ok(["report", str(work["w"]), "--out", str(out)])
    md = (out / "report.md").read_text()
    for heading in (
        "Runs ingested (2)",
        "Black-box fit",
        "Complete model",
        "Validation",
        "Provenance",
    ):
        assert f"## {heading}" in md
    assert "| run_05 | raw" in md.replace(str(work["w"].parent) + "/", "")
    links = re.findall(r"!\[[^]]*\]\(([^)]+)\)", md)
    assert any("T_d_run_05.png" in x for x in links)  # written by hstid fit, in W
    # Drawn by the report (here or in an earlier one's W/report): validate's went elsewhere.
    assert {"complete_run_05.png", "complete_run_09.png"} <= {Path(x).name for x in links}
    assert all((out / x).exists() for x in links)
    page = (out / "report.html").read_text()
    assert page.startswith("<!DOCTYPE html>") and page.count("<img") == len(links)


def test_a_report_made_again_in_the_workdir_links_its_plots_once(work):
    for _ in range(2):
        _ok(["report", str(work["w"]), "-q"])
    md = (work["w"] / "report" / "report.md").read_text()
    links = re.findall(r"!\[[^]]*\]\(([^)]+)\)", md)
    assert len(links) == len(set(links)) and "plots/complete_run_05.png" in links


def test_a_folder_without_artifacts_is_refused_in_one_line(tmp_path):
    result = runner.invoke(app, ["report", str(tmp_path)])
    assert result.exit_code == 2 and "no hstid artifact" in result.output
    result = runner.invoke(app, ["report", str(tmp_path / "missing")])
    assert result.exit_code == 2 and "not a folder" in result.output


def test_the_summary_names_the_workdir_given(work):
    summary = json.loads(_ok(["report", str(work["w"]), "--json", "-", "-q"]).stdout)
    assert Path(summary["workdir"]) == work["w"]
