"""Shared fixtures: small canonical runs written in every ingest format.

The synthetic run is not a simulation (the virtual forwarder is): it is a deterministic,
seeded signal with the logger's structure — 1 kHz pressures and currents with noise,
speeds held at 10 Hz — so readers, checks and the filter can be tested in isolation.
"""

from __future__ import annotations

import gzip
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from hstid.config import default_config_path

COLUMNS = ["t", "p_return", "p", "i_p", "i_m", "n_p", "n_m"]

#: A config of the two tables a user with differently named logger columns writes first
#: (incomplete without a base).
TWO_SECTIONS = """\
[ingest.columns]
t = "time"
p_return = "P_return"
p = "P_high"
i_p = "I_pump"
i_m = "I_motor"
n_p = "n_pump"
n_m = "n_motor"

[ingest.column_units]
t = "s"
p_return = "bar"
p = "bar"
i_p = "mA"
i_m = "mA"
n_p = "rpm"
n_m = "rpm"
"""


def synthetic_run(n: int = 5000, fs: float = 1000.0, seed: int = 0) -> pd.DataFrame:
    """A canonical run in file units (s, bar, A, A, rpm, rpm)."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) / fs
    held = (np.arange(n) // int(fs / 10)) * int(fs / 10)  # 10 Hz sample-and-hold
    n_p = np.round(1400 + 20 * np.sin(2 * np.pi * 0.2 * t[held]))
    n_m = np.round(1000 + 100 * np.sin(2 * np.pi * 0.1 * t[held]))
    return pd.DataFrame(
        {
            "t": t,
            "p_return": 26 + 0.2 * rng.standard_normal(n),
            "p": 100 + 30 * np.sin(2 * np.pi * 0.5 * t) + rng.standard_normal(n),
            "i_p": 0.63 + 0.02 * np.sign(np.sin(2 * np.pi * 200 * t)),
            "i_m": 0.43 + 0.01 * np.sign(np.sin(2 * np.pi * 200 * t)),
            "n_p": n_p,
            "n_m": n_m,
        },
        columns=COLUMNS,
    )


def write_csv(frame: pd.DataFrame, path: Path) -> Path:
    if path.name.endswith(".gz"):
        with gzip.open(path, "wt", newline="") as f:
            frame.to_csv(f, index=False)
    else:
        frame.to_csv(path, index=False)
    return path


#: The bundled campaign, and how much of its runs :func:`short_bundled_runs` keeps [s].
BUNDLED = Path(__file__).resolve().parents[1] / "datasets" / "virtual-840"
SHORT_SECONDS = 20.0


def short_bundled_runs(folder: Path, runs: tuple[str, ...] = ("run_05", "run_09")) -> list[str]:
    """The first :data:`SHORT_SECONDS` of bundled runs, as raw files in ``folder`` (created)."""
    folder.mkdir()
    out = []
    for r in runs:
        frame = pd.read_csv(BUNDLED / f"{r}.csv.gz")
        out.append(str(write_csv(frame[frame["t"] < SHORT_SECONDS], folder / f"{r}.csv.gz")))
    return out


def short_greybox_config(folder: Path) -> str:
    """The bundled config with a grey-box estimate of 4 evaluations, written in ``folder``."""
    text = default_config_path().read_text()
    assert "max_evaluations = 60" in text
    path = folder / "short.toml"
    path.write_text(text.replace("max_evaluations = 60", "max_evaluations = 4"))
    return str(path)


@pytest.fixture
def run_frame() -> pd.DataFrame:
    return synthetic_run()


@pytest.fixture
def csv_run(tmp_path: Path, run_frame: pd.DataFrame) -> Path:
    return write_csv(run_frame, tmp_path / "run_01.csv")
