"""Regenerate ``datasets/virtual-840/`` byte for byte: the default virtual campaign (no hidden effect).

    /work/venv/bin/python scripts/make_virtual_campaign.py [--out datasets/virtual-840] [--check]

Every file is reproducible to the byte: the twelve ``run_XX.csv.gz`` (fixed seed, fixed
decimals, gzip with mtime 0 and no file name) and ``truth.h5`` (no wall-clock time in it).
``--check`` regenerates in a temporary folder and compares every file's bytes with what is
on disk (and, where bytes differ, the truth arrays, to say what changed).
"""

from __future__ import annotations

import argparse
import hashlib
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from hstid.config import load_config  # noqa: E402
from hstid.io.artifacts import read_artifact  # noqa: E402
from hstid.virtual import load_settings, make_campaign  # noqa: E402

SEED = 840
CONFIG = ROOT / "configs" / "valmet-840.toml"
SETTINGS = ROOT / "configs" / "virtual-840.toml"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=ROOT / "datasets" / "virtual-840")
    ap.add_argument(
        "--check",
        action="store_true",
        help="regenerate in a temporary folder and compare with --out",
    )
    args = ap.parse_args(argv)
    if args.check:
        with tempfile.TemporaryDirectory() as tmp:
            generate(Path(tmp))
            return compare(Path(tmp), args.out)
    generate(args.out)
    for f in sorted(p for p in args.out.iterdir() if p.is_file()):
        print(f"{f.name:16s} {f.stat().st_size / 1e6:7.2f} MB  sha256 {_sha(f)[:16]}")
    total = sum(f.stat().st_size for f in args.out.iterdir() if f.is_file())
    print(f"total {total / 1e6:.2f} MB")
    return 0


def generate(out: Path) -> None:
    """Write the default campaign (seed 840, csv.gz, motor-shaft n_m, float32 truth) to ``out``."""
    make_campaign(
        load_config(CONFIG),
        load_settings(SETTINGS),
        out,
        seed=SEED,
        fmt="csv.gz",
        gzip_level=9,  # the committed runs: smallest files
        truth_float32=True,
    )


def compare(new: Path, old: Path) -> int:
    """0 if every file's bytes agree, else 1 (and say what differs)."""
    bad = 0
    for f in sorted(p for p in new.iterdir() if p.suffix in (".gz", ".h5")):
        if not (old / f.name).exists() or _sha(f) != _sha(old / f.name):
            print(f"differs: {f.name}")
            bad += 1
    if bad and (old / "truth.h5").exists():
        a, b = read_artifact(new / "truth.h5", "truth"), read_artifact(old / "truth.h5", "truth")
        for k, v in a.datasets.items():
            if k not in b.datasets or not np.array_equal(v, b.datasets[k]):
                print(f"differs: truth.h5:{k}")
    print("identical" if not bad else f"{bad} differences")
    return 1 if bad else 0


def _sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


if __name__ == "__main__":
    raise SystemExit(main())
