"""Regenerate the committed score baselines that CI compares against (``.ci/run``).

    python scripts/make_baselines.py

Runs ``hstid fit`` and ``hstid validate`` on the bundled campaign (estimated on run 9) and
writes only their scores to ``datasets/virtual-840/baselines/{fit,validate}.json``. Run it
when a change *deliberately* moves the scores, and say why in the commit.
"""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / "datasets" / "virtual-840"
OUT = DATA / "baselines"


def main() -> int:
    files = sorted(str(p) for p in DATA.glob("run_*.csv.gz"))
    hstid = [sys.executable, "-m", "hstid.cli"]
    OUT.mkdir(exist_ok=True)
    with tempfile.TemporaryDirectory() as work:
        fit_json, val_json = Path(work) / "fit.json", Path(work) / "validate.json"
        subprocess.run(
            [*hstid, "fit", *files, "--workdir", work, "--json", str(fit_json)],
            check=True,
            stdout=subprocess.DEVNULL,
        )
        subprocess.run(
            [
                *hstid,
                "validate",
                *files,
                "--train",
                "run_09",
                "--workdir",
                work,
                "--json",
                str(val_json),
            ],
            check=True,
            stdout=subprocess.DEVNULL,
        )
        fit = json.loads(fit_json.read_text())
        (OUT / "fit.json").write_text(
            json.dumps(
                {
                    "train": fit["train"],
                    "score_policy": fit["score_policy"],
                    "scores": fit["scores"],
                },
                indent=1,
                sort_keys=True,
            )
            + "\n"
        )
        # Scores only, by run: whether the grey-box artifact was reused says nothing about the
        # model, and the horizons are those of each run's prediction scores.
        report = json.loads(val_json.read_text())
        val = {
            run: {k: v for k, v in s.items() if k != "greybox_skipped"}
            for run, s in report.items()
            if run != "horizons_s"
        }
        (OUT / "validate.json").write_text(json.dumps(val, indent=1, sort_keys=True) + "\n")
    print(f"wrote {OUT / 'fit.json'} and {OUT / 'validate.json'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
