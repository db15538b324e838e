"""docs/observer-diagnosis.md is generated from the committed estimates of scripts/diagnose_observer.py."""

import importlib.util
import json
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / "docs" / "data" / "diagnose_observer.json"


def _script():
    """scripts/diagnose_observer.py as a module (scripts/ is not a package)."""
    path = ROOT / "scripts" / "diagnose_observer.py"
    spec = importlib.util.spec_from_file_location("diagnose_observer", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_diagnosis_page_is_what_the_committed_estimates_give():
    page = _script().markdown(json.loads(DATA.read_text()))
    on_disk = (ROOT / "docs" / "observer-diagnosis.md").read_text(encoding="utf-8")
    assert on_disk == page, (
        "docs/observer-diagnosis.md is out of date: run python scripts/diagnose_observer.py "
        "--render docs/data/diagnose_observer.json --markdown docs/observer-diagnosis.md"
    )


def test_every_committed_case_is_one_the_script_defines():
    script = _script()
    cases = json.loads(DATA.read_text())["cases"]
    assert set(cases) <= set(script.CASES)
    assert all(set(c["ratios"]) >= {"V_over_beta", "J_mw", "mu_m"} for c in cases.values())


def test_flagged_names_bounds_and_only_free_physical_parameters():
    result = {
        "free": ["J_mw", "mu_m"],
        "warnings": [
            "not identifiable: J_mw: correlated with mu_m (rho = 0.97)",
            "not identifiable: T_L_mean[run_09]: its standard error 455 exceeds its value -231",
            "not identifiable: noise.flow_std: at its bound [3e-07, 0.003]",
        ],
    }
    assert _script().flagged(result) == ["J_mw", "noise.flow_std (bound)"]
