"""Kill probe: SIGKILL ``hstid fit --force`` at random instants, and check what each kill leaves.

    python scripts/probe_kills.py [--kills 100] [--seed 1] [--writers 2] [--out DIR] [--json F]

A small workdir (two short virtual-forwarder runs, an ARX fit) is made once. Then, ``--kills``
times: a ``fit --force`` is started and killed after a uniform random delay within its usual
duration; after each kill the script records whether every artifact still passes
``hstid inspect --strict`` (as left by the kill), then runs ``fit`` once without ``--force`` and
records whether that left every artifact ``--strict``-clean with no hidden temporary. Finally
``--writers`` processes run ``fit --force`` at once on one workdir, and the same check follows.

Prints the counts; exit status 1 if any workdir was not clean after its rerun, or a hidden
temporary file survived a rerun.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

HSTID = str(Path(sys.executable).with_name("hstid"))


def run(*args: str, timeout: float = 600) -> subprocess.CompletedProcess:
    """An ``hstid`` command in a child process."""
    return subprocess.run([HSTID, *args], capture_output=True, text=True, timeout=timeout)


def fit_args(files: list[Path], work: Path, *extra: str) -> list[str]:
    return [
        "fit",
        *map(str, files),
        "-w",
        str(work),
        "--models",
        "arx",
        "--train",
        "run_09",
        "--plots",
        str(work.parent / "plots"),
        *extra,
    ]


def strict_clean(work: Path) -> tuple[bool, int]:
    """Whether every artifact passes ``inspect --strict``, and how many hidden temporaries remain."""
    ok = all(run("inspect", str(p), "--strict").returncode == 0 for p in sorted(work.rglob("*.h5")))
    hidden = sum(1 for p in work.rglob(".*") if ".tmp-" in p.name)
    return ok, hidden


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--kills", type=int, default=100)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--writers", type=int, default=2)
    ap.add_argument("--out", type=Path, default=None)
    ap.add_argument("--json", type=Path, default=None)
    a = ap.parse_args()
    root = a.out or Path(tempfile.mkdtemp(prefix="probe_kills_"))
    data = root / "data"
    made = run(
        "simulate",
        "--out",
        str(data),
        "--seed",
        str(a.seed),
        "--run",
        "run_05",
        "--run",
        "run_09",
        "--duration-scale",
        "0.05",
    )
    if made.returncode != 0:
        sys.exit(f"simulate failed: {made.stderr}")
    files = sorted(data.glob("run_*.csv"))
    work = root / "work"
    t0 = time.perf_counter()
    first = run(*fit_args(files, work))
    duration = time.perf_counter() - t0
    if first.returncode != 0:
        sys.exit(f"fit failed: {first.stderr}")
    rng = np.random.default_rng(a.seed)
    clean_after_kill = clean_after_rerun = hidden_after_rerun = 0
    for i in range(a.kills):
        proc = subprocess.Popen(
            [HSTID, *fit_args(files, work, "--force")],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        time.sleep(float(rng.uniform(0.05, duration)))
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=60)
        ok, _ = strict_clean(work)
        clean_after_kill += ok
        rerun = run(*fit_args(files, work))
        ok, hidden = strict_clean(work)
        clean_after_rerun += ok and rerun.returncode == 0
        hidden_after_rerun += hidden
        print(
            f"kill {i + 1}/{a.kills}: strict-clean as the kill left it {clean_after_kill}, "
            f"after the rerun {clean_after_rerun}",
            flush=True,
        )
    procs = [
        subprocess.Popen(
            [HSTID, *fit_args(files, work, "--force")],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            text=True,
        )
        for _ in range(a.writers)
    ]
    codes = [p.wait(timeout=600) for p in procs]
    writers_ok, writers_hidden = strict_clean(work)
    result = {
        "kills": a.kills,
        "seed": a.seed,
        "fit_seconds": duration,
        "strict_clean_as_killed": clean_after_kill,
        "strict_clean_after_rerun": clean_after_rerun,
        "hidden_temporaries_after_rerun": hidden_after_rerun,
        "writers": a.writers,
        "writer_exit_codes": codes,
        "writers_strict_clean": writers_ok,
        "writers_hidden_temporaries": writers_hidden,
    }
    print(json.dumps(result, indent=2))
    if a.json:
        a.json.write_text(json.dumps(result, indent=2))
    bad = (
        clean_after_rerun < a.kills
        or hidden_after_rerun
        or not writers_ok
        or writers_hidden
        or any(codes)
    )
    sys.exit(1 if bad else 0)


if __name__ == "__main__":
    main()
