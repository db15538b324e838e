"""docs/results.md is generated from the committed baselines and benchmark outputs."""

import importlib.util
import json
import statistics
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _script():
    """scripts/make_results_doc.py as a module (scripts/ is not a package)."""
    path = ROOT / "scripts" / "make_results_doc.py"
    spec = importlib.util.spec_from_file_location("make_results_doc", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_results_page_is_what_the_committed_data_give():
    page = _script().page(ROOT)
    on_disk = (ROOT / "docs" / "results.md").read_text(encoding="utf-8")
    assert on_disk == page, "docs/results.md is out of date: run python scripts/make_results_doc.py"


def test_results_page_shows_the_held_out_median_pressure_fit():
    validate = json.loads((ROOT / "datasets/virtual-840/baselines/validate.json").read_text())
    train = json.loads((ROOT / "datasets/virtual-840/baselines/fit.json").read_text())["train"]
    median = statistics.median(v["p"] for run, v in validate.items() if run not in train)
    assert f"| median of the 11 held-out runs | {median:.1f} (" in _script().page(ROOT)


def test_median_ranks_an_unstable_run_lowest():
    script = _script()
    assert script.median_score([1.0, None, 3.0]) == "1.0"
    assert script.median_score([None, None, 3.0]) == "unstable"
    assert script.median_score([1.0, 2.0, 3.0, 4.0]) == "2.5"
