"""io-fit's structure selection: it recovers a simulated system's structure, reads only the
estimation part, and yields to explicit orders."""

import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from hstid.cli import app
from hstid.estimators._base import Experiment
from hstid.stages.iofit import IoOrders, io_fit

runner = CliRunner()


def _arx_223(n: int, seed: int) -> Experiment:
    """ARX with na=2, nb=2, nk=3 and white equation noise."""
    rng = np.random.default_rng(seed)
    u = rng.standard_normal(n)
    e = 0.05 * rng.standard_normal(n)
    y = np.zeros(n)
    for k in range(4, n):
        y[k] = 1.2 * y[k - 1] - 0.5 * y[k - 2] + 0.8 * u[k - 3] + 0.4 * u[k - 4] + e[k]
    return Experiment(u[:, None], y)


def _duffing_like(n: int, seed: int) -> Experiment:
    """NARX with a cubic output term: y(k) = 0.9 y(k-1) - 0.3 y(k-1)^3 + 0.5 u(k-1) + noise."""
    rng = np.random.default_rng(seed)
    u = rng.uniform(-1.5, 1.5, n)
    y = np.zeros(n)
    for k in range(1, n):
        y[k] = 0.9 * y[k - 1] - 0.3 * y[k - 1] ** 3 + 0.5 * u[k - 1]
    y += 0.01 * rng.standard_normal(n)
    return Experiment(u[:, None], y)


def test_selection_recovers_the_orders_and_delay_of_an_arx_system():
    data = _arx_223(1600, seed=1)
    est, test = Experiment(data.u[:1000], data.y[:1000]), Experiment(data.u[1000:], data.y[1000:])
    report = io_fit(est, test, ["arx"])
    assert report.selections["arx"].chosen == {"na": 2, "nb": 2, "nk": 3}
    assert report.scores["arx"]["orders"]["na"] == 2
    assert report.to_dict()["arx"]["selection"]["chosen"] == {"na": 2, "nb": 2, "nk": 3}


def test_selection_finds_the_cubic_output_term_of_a_narx_system():
    data = _duffing_like(1400, seed=2)
    est, test = Experiment(data.u[:900], data.y[:900]), Experiment(data.u[900:], data.y[900:])
    report = io_fit(est, test, ["narx"], IoOrders(max_terms=10))
    chosen = report.selections["narx"].chosen
    assert (chosen["na"], chosen["nb"], chosen["nk"], chosen["degree"]) == (1, 1, 1, 3)
    assert chosen["output_degree"] == 3
    assert "y(k-1)^3" in report.selections["narx"].result.param_names
    assert report.scores["narx"]["fit_percent"] > 95


def test_the_chosen_structure_does_not_depend_on_the_test_part():
    data = _arx_223(1000, seed=3)
    est = Experiment(data.u[:700], data.y[:700])
    rng = np.random.default_rng(4)
    tests = [
        Experiment(data.u[700:], data.y[700:]),
        Experiment(rng.standard_normal((500, 1)), 10 * rng.standard_normal(500)),
    ]
    orders = IoOrders(degree=2, max_terms=5)
    reports = [io_fit(est, t, ["arx", "oe", "narx"], orders) for t in tests]
    for family in ("arx", "oe", "narx"):
        a, b = (r.to_dict()[family]["selection"] for r in reports)
        assert a == b
    assert reports[0].scores["arx"]["sim_rms"] != reports[1].scores["arx"]["sim_rms"]


def test_explicit_orders_override_the_selection(tmp_path):
    data = _arx_223(800, seed=5)
    path = tmp_path / "d.csv"
    path.write_text("u,y\n" + "\n".join(f"{a},{b}" for a, b in zip(data.u[:, 0], data.y)))
    out = tmp_path / "s.json"
    args = ["io-fit", str(path), "--input", "u", "--output", "y", "--split", "500"]
    fixed = ["--na", "3", "--nb", "1", "--nk", "1", "--models", "arx", "--json", str(out)]
    result = runner.invoke(app, [*args, *fixed])
    assert result.exit_code == 0, result.output
    scores = json.loads(out.read_text())
    assert "selection" not in scores["arx"]
    assert scores["arx"]["orders"]["na"] == 3 and scores["arx"]["orders"]["nb"] == [1]
    result = runner.invoke(app, [*args, "--na", "2", "--models", "arx", "--json", str(out)])
    assert result.exit_code == 0, result.output
    selection = json.loads(out.read_text())["arx"]["selection"]
    assert {c["na"] for c in selection["candidates"]} == {2}
    assert selection["chosen"] == {"na": 2, "nb": 2, "nk": 3}
    assert "held-out free-run RMS" in result.output and "chosen" in result.output


@pytest.mark.slow  # 10-30 s: 405 NARX candidates
def test_the_narx_chosen_on_the_cascaded_tanks_estimation_record_meets_the_benchmark(tmp_path):
    tanks = (
        Path(__file__).resolve().parents[2] / "datasets" / "cascaded_tanks" / "dataBenchmark.mat"
    )
    out = tmp_path / "tanks.json"
    args = ["io-fit", str(tanks), "--input", "uEst", "--output", "yEst"]
    args += ["--test-input", "uVal", "--test-output", "yVal", "--models", "narx"]
    result = runner.invoke(app, [*args, "--json", str(out)])
    assert result.exit_code == 0, result.output
    narx = json.loads(out.read_text())["narx"]
    assert narx["sim_rms"] <= 0.45
    assert narx["selection"]["chosen"]["degree"] == 3


def test_io_fit_reports_each_family_as_it_is_done():
    done = []
    io_fit(
        _arx_223(600, 3),
        _arx_223(300, 4),
        ["arx", "oe"],
        IoOrders(na=2, nb=2, nk=3, nf=2),
        on_family=done.append,
    )
    assert done == ["arx", "oe"]
