"""Inputs that are not what they seem: devices, FIFOs, folders named like a CSV, gzip bombs,
oversized files, v7.3 ``.mat`` files that reach outside themselves, run names too long for
a folder, and a read-only install without a writable home for numba's cache.

Each refused input: exit code 2, one line on stderr naming the file and the cause, nothing
written in the workdir.
"""

from __future__ import annotations

import gzip
import os
import shutil
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest
from typer.testing import CliRunner

import hstid._numba_cache as numba_cache
import hstid.io.readers as readers
from conftest import synthetic_run, write_csv
from hstid.cli import app
from hstid.errors import InputError

runner = CliRunner()
ROOT = Path(__file__).resolve().parents[2]
BUNDLED = sorted((ROOT / "datasets" / "virtual-840").glob("run_*.csv.gz"))
HEADER = b"t,p_return,p,i_p,i_m,n_p,n_m\n"


def _nothing_written(work: Path) -> bool:
    """No file in the workdir but the workdir lock (which holds only its last holder's pid)."""
    return not work.exists() or not any(
        p.is_file() and p.name != ".hstid.lock" for p in work.rglob("*")
    )


def _refused(args: list[str], work: Path, *fragments: str) -> str:
    """Run the CLI in-process; assert exit 2, one line naming every fragment, nothing written."""
    result = runner.invoke(app, args)
    assert result.exit_code == 2, result.output
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, result.stderr
    assert lines[0].startswith("hstid: error: ")
    for fragment in fragments:
        assert fragment in lines[0], lines[0]
    assert "Traceback" not in result.output
    assert _nothing_written(work)
    return lines[0]


def _refused_in_subprocess(args: list[str], work: Path, *fragments: str) -> None:
    """As :func:`_refused`, in a fresh process that must end within 60 s (a read that
    blocks or never ends would hang it)."""
    done = subprocess.run(
        [sys.executable, "-m", "hstid.cli", *args],
        capture_output=True,
        text=True,
        timeout=60,
        cwd=work.parent,
    )
    assert done.returncode == 2, done.stderr
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1, done.stderr
    for fragment in fragments:
        assert fragment in lines[0], lines[0]
    assert _nothing_written(work)


# --------------------------------------------------------------------------- not a regular file


def test_a_link_to_dev_zero_is_refused_before_anything_reads_it(tmp_path):
    z = tmp_path / "z.csv"
    z.symlink_to("/dev/zero")
    _refused_in_subprocess(
        ["ingest", str(z), "-w", str(tmp_path / "w")],
        tmp_path / "w",
        str(z),
        "character device",
        "/dev/zero",
        "not a regular data file",
    )


def test_a_fifo_is_refused_without_waiting_for_a_writer(tmp_path):
    fifo = tmp_path / "f.csv"
    os.mkfifo(fifo)
    _refused_in_subprocess(
        ["ingest", str(fifo), "-w", str(tmp_path / "w")], tmp_path / "w", str(fifo), "FIFO"
    )


def test_a_folder_named_like_a_csv_is_refused(tmp_path):
    folder = tmp_path / "run_01.csv"
    folder.mkdir()
    _refused(
        ["ingest", str(folder), "-w", str(tmp_path / "w")],
        tmp_path / "w",
        str(folder),
        "is a folder, not a data file",
    )


def test_a_fifo_handed_to_the_reader_itself_is_refused_on_open(tmp_path):
    fifo = tmp_path / "f.csv.gz"
    os.mkfifo(fifo)
    with pytest.raises(InputError, match="FIFO"):
        readers.read_input_bytes(fifo)


# --------------------------------------------------------------------------- caps


def _zeros_gz(path: Path, n_bytes: int) -> Path:
    """A .gz of a header and ``n_bytes`` of '0': a few KiB on disk."""
    path.write_bytes(gzip.compress(HEADER + b"0" * n_bytes, compresslevel=1))
    return path


@pytest.mark.parametrize("command", ["ingest", "fit"])
def test_a_gzip_bomb_is_refused_by_the_ratio_cap(tmp_path, monkeypatch, command):
    monkeypatch.setattr(readers, "RATIO_FREE_BYTES", 1 << 20)
    bomb = _zeros_gz(tmp_path / "z.csv.gz", 12 << 20)
    assert bomb.stat().st_size < 100_000
    train = ["--train", "z"] if command == "fit" else []
    _refused(
        [command, str(bomb), "-w", str(tmp_path / "w"), *train],
        tmp_path / "w",
        str(bomb),
        f"inflates more than {readers.MAX_INFLATE_RATIO} times",
        "unpack it yourself",
    )


@pytest.mark.parametrize("compiled", [False, True])
def test_a_gz_inflating_past_the_size_cap_is_refused(tmp_path, monkeypatch, compiled):
    """A gz of ordinary compressibility (a real run, ratio about 4) over a 1 MiB cap."""
    monkeypatch.setattr(readers, "MAX_INFLATED_BYTES", 1 << 20)
    path = tmp_path / "run_01.csv.gz"
    path.write_bytes(gzip.compress(synthetic_run(30_000).to_csv(index=False).encode()))
    with pytest.raises(InputError) as caught:
        readers.read_runs(path, compiled=compiled)
    assert (
        str(caught.value)
        == f"{path}: inflates beyond 1.0 MiB (the cap for a .gz input); unpack it yourself if it is really that large"
    )
    _refused(
        ["ingest", str(path), "-w", str(tmp_path / "w")],
        tmp_path / "w",
        str(path),
        "inflates beyond 1.0 MiB",
    )


def test_a_plain_file_over_the_size_cap_is_refused_from_its_size(tmp_path, monkeypatch):
    monkeypatch.setattr(readers, "MAX_FILE_BYTES", 50_000)
    path = write_csv(synthetic_run(2000), tmp_path / "run_01.csv")
    size = path.stat().st_size
    assert size > 50_000
    _refused(
        ["ingest", str(path), "-w", str(tmp_path / "w")],
        tmp_path / "w",
        f"{path}: {size} bytes is larger than 50000 bytes (the cap for an input file)",
    )


def test_io_fit_columns_are_read_within_the_caps(tmp_path, monkeypatch):
    from hstid.io.tables import read_columns

    monkeypatch.setattr(readers, "RATIO_FREE_BYTES", 1 << 20)
    bomb = _zeros_gz(tmp_path / "z.csv.gz", 12 << 20)
    with pytest.raises(InputError, match="inflates more than"):
        read_columns(bomb, ["t"])
    folder = tmp_path / "d.csv"
    folder.mkdir()
    with pytest.raises(InputError, match="is a folder"):
        read_columns(folder, ["t"])


def test_the_bundled_runs_inflate_within_the_caps():
    assert len(BUNDLED) == 12
    for path in BUNDLED:
        inflated = readers.read_input_bytes(path)
        assert inflated.startswith(HEADER)
        assert len(inflated) == len(gzip.decompress(path.read_bytes()))
        assert (
            len(inflated) < readers.MAX_INFLATE_RATIO * path.stat().st_size / 10
        )  # far from the ratio cap


def test_a_damaged_gz_still_reads_as_truncated_with_the_compiled_parser(tmp_path):
    path = tmp_path / "run_01.csv.gz"
    blob = gzip.compress(synthetic_run(3000).to_csv(index=False).encode())
    path.write_bytes(blob[: len(blob) // 2])
    for compiled in (False, True):
        with pytest.raises(InputError, match="compressed file is truncated or corrupt"):
            readers.read_runs(path, compiled=compiled)


def test_an_xlsx_whose_parts_inflate_past_the_cap_is_refused(tmp_path, monkeypatch):
    import zipfile

    monkeypatch.setattr(readers, "MAX_INFLATED_BYTES", 1 << 20)
    book = tmp_path / "run_01.xlsx"
    with zipfile.ZipFile(book, "w", compression=zipfile.ZIP_DEFLATED) as z:
        z.writestr("xl/worksheets/sheet1.xml", b"<" * (3 << 20))
    _refused(
        ["ingest", str(book), "-w", str(tmp_path / "w")],
        tmp_path / "w",
        f"{book}: inflates beyond 1.0 MiB (the cap for an .xlsx input)",
    )


def test_a_v73_mat_variable_larger_than_the_cap_is_refused_before_it_is_read(tmp_path, monkeypatch):
    monkeypatch.setattr(readers, "MAX_INFLATED_BYTES", 10_000)
    with h5py.File(tmp_path / "umu.mat", "w") as f:
        f.create_dataset("umu_01", data=_matrix(200), compression="gzip")
    with pytest.raises(InputError, match="variable 'umu_01' holds 11200 bytes, beyond 10000 bytes"):
        readers.read_runs(tmp_path / "umu.mat")


# --------------------------------------------------------------------------- .mat v7.3 reaching outside


def _matrix(n: int = 200) -> np.ndarray:
    """An N×7 run as MATLAB stores it in HDF5 (transposed: 7×N)."""
    return synthetic_run(n).to_numpy().T.copy()


def _outside_file(d: Path) -> Path:
    other = d / "other.h5"
    with h5py.File(other, "w") as f:
        f["data"] = _matrix()
    return other


def _external_link(d: Path) -> Path:
    _outside_file(d)
    with h5py.File(d / "umu.mat", "w") as f:
        f["umu_01"] = h5py.ExternalLink("other.h5", "/data")
    return d / "umu.mat"


def _soft_link_through_external(d: Path) -> Path:
    _outside_file(d)
    with h5py.File(d / "umu.mat", "w") as f:
        f["#ext"] = h5py.ExternalLink("other.h5", "/")
        f["umu_01"] = h5py.SoftLink("/#ext/data")
    return d / "umu.mat"


def _dangling_soft_link(d: Path) -> Path:
    with h5py.File(d / "umu.mat", "w") as f:
        f["umu_01"] = h5py.SoftLink("/nothing/here")
    return d / "umu.mat"


def _external_storage(d: Path) -> Path:
    data = _matrix()
    (d / "raw.bin").write_bytes(data.astype("<f8").tobytes())
    with h5py.File(d / "umu.mat", "w") as f:
        f.create_dataset(
            "umu_01", shape=data.shape, dtype="<f8", external=[("raw.bin", 0, data.nbytes)]
        )
    return d / "umu.mat"


def _virtual_dataset(d: Path) -> Path:
    _outside_file(d)
    shape = _matrix().shape
    layout = h5py.VirtualLayout(shape=shape, dtype="f8")
    layout[:] = h5py.VirtualSource("other.h5", "data", shape=shape)
    with h5py.File(d / "umu.mat", "w") as f:
        f.create_virtual_dataset("umu_01", layout)
    return d / "umu.mat"


@pytest.mark.parametrize(
    ("make", "fragment"),
    [
        (
            _external_link,
            "variable 'umu_01' is reached through an HDF5 external link to other.h5:/data",
        ),
        (
            _soft_link_through_external,
            "variable 'umu_01' is reached through an HDF5 external link to other.h5:/",
        ),
        (
            _dangling_soft_link,
            "variable 'umu_01' is a link to /nothing/here, which is not in the file",
        ),
        (
            _external_storage,
            "variable 'umu_01' keeps its data in other files (HDF5 external storage: raw.bin)",
        ),
        (_virtual_dataset, "variable 'umu_01' is an HDF5 virtual dataset"),
    ],
    ids=[
        "external-link",
        "soft-link-through-external",
        "dangling-soft-link",
        "external-storage",
        "virtual-dataset",
    ],
)
def test_a_v73_mat_reaching_outside_itself_is_refused(tmp_path, make, fragment):
    data = tmp_path / "data"
    data.mkdir()
    mat = make(data)
    _refused(["ingest", str(mat), "-w", str(tmp_path / "w")], tmp_path / "w", str(mat), fragment)


def test_a_v73_mat_with_data_inside_and_an_internal_soft_link_reads(tmp_path):
    with h5py.File(tmp_path / "umu.mat", "w") as f:
        f["umu_01"] = _matrix()
        f["umu_02"] = h5py.SoftLink("/umu_01")
    runs = readers.read_runs(tmp_path / "umu.mat")
    assert [r.name for r in runs] == ["umu_01", "umu_02"]
    assert np.array_equal(runs[0].columns["p"], runs[1].columns["p"])


# --------------------------------------------------------------------------- run names


def _mat_variable(d: Path, name: str) -> Path:
    with h5py.File(d / "umu.mat", "w") as f:
        f[name] = _matrix()
    return d / "umu.mat"


@pytest.mark.parametrize(
    ("make", "fragment"),
    [
        (
            lambda d: _mat_variable(d, "v" * 300),
            "is 300 bytes long; a run name names a folder of the workdir and may be at most 100",
        ),
        (lambda d: _mat_variable(d, "umu\x07"), "holds the control character U+0007"),
        (lambda d: write_csv(synthetic_run(2000), d / ("r" * 150 + ".csv")), "is 150 bytes long"),
    ],
    ids=["long-mat-variable", "control-character", "long-csv-stem"],
)
def test_a_run_name_that_cannot_name_a_folder_is_refused_before_anything_is_written(
    tmp_path, make, fragment
):
    data = tmp_path / "data"
    data.mkdir()
    path = make(data)
    _refused(["ingest", str(path), "-w", str(tmp_path / "w")], tmp_path / "w", str(path), fragment)


def test_a_run_name_of_100_bytes_is_accepted():
    assert readers.check_run_name("r" * 100, "x.csv") == "r" * 100


# --------------------------------------------------------------------------- numba's cache


def _read_only_install(tmp_path: Path) -> dict[str, str]:
    """A copy of the package no one can cache in (a file named ``__pycache__`` in each of its
    folders, which even root cannot turn into a folder), a home whose ``.cache`` is a file,
    and the environment to run it: NUMBA_CACHE_DIR and XDG_CACHE_HOME unset."""
    site = tmp_path / "site"
    shutil.copytree(ROOT / "hstid", site / "hstid", ignore=shutil.ignore_patterns("__pycache__"))
    for folder in [p for p in (site / "hstid").rglob("*") if p.is_dir()] + [site / "hstid"]:
        if any(folder.glob("*.py")):
            (folder / "__pycache__").write_text("")
    home = tmp_path / "home"
    home.mkdir()
    (home / ".cache").write_text("")
    home.chmod(0o555)
    temp = tmp_path / "temp"
    temp.mkdir()
    env = {k: v for k, v in os.environ.items() if not k.startswith(("NUMBA_", "XDG_"))}
    env.update(HOME=str(home), TMPDIR=str(temp), PYTHONPATH=str(site))
    return env


#: Runs a compiled kernel (the CSV parser) from the package copy.
_RUN_KERNEL = (
    "import hstid, sys; assert hstid.__file__.startswith(sys.argv[1]), hstid.__file__\n"
    "from hstid.io._fast_csv import parse_numeric_csv\n"
    "assert parse_numeric_csv(b'a,b\\n1,2\\n', ['a', 'b'])['b'][0] == 2.0\n"
)


def _run(env: dict[str, str], code: str, site: Path) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-c", code, str(site)],
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
        cwd=site,
    )


def test_a_read_only_install_without_a_writable_home_caches_in_a_private_temp_folder(tmp_path):
    env = _read_only_install(tmp_path)
    site = tmp_path / "site"
    try:
        # The setting reproduces the failure: without the hook, numba finds no cache folder.
        unhooked = _run(
            env,
            "import sys, hstid._numba_cache as c\n"
            "sys.meta_path[:] = [f for f in sys.meta_path if not isinstance(f, c._BeforeNumba)]\n"
            + _RUN_KERNEL,
            site,
        )
        assert unhooked.returncode != 0 and "no locator available" in unhooked.stderr
        done = _run(env, _RUN_KERNEL, site)
        assert done.returncode == 0, done.stderr
        folder = tmp_path / "temp" / f"hstid-{os.getuid()}" / "numba"
        assert done.stderr.splitlines() == [
            f"hstid: note: compiled kernels are cached in {folder} "
            "(the package's __pycache__ folders and numba's user cache "
            f"{tmp_path / 'home' / '.cache' / 'numba'} cannot be written; NUMBA_CACHE_DIR chooses another)"
        ]
        assert list(folder.rglob("_fast_csv._parse_rows-*.nbi"))
        assert (folder.parent.stat().st_mode & 0o777) == 0o700
    finally:
        (tmp_path / "home").chmod(0o755)


def test_with_no_writable_folder_at_all_the_kernels_run_uncached(tmp_path):
    env = _read_only_install(tmp_path)
    site = tmp_path / "site"
    try:
        done = _run(
            env,
            "import hstid._numba_cache as c\nc._fallback_folders = lambda environ: []\n"
            + _RUN_KERNEL,
            site,
        )
        assert done.returncode == 0, done.stderr
        lines = done.stderr.splitlines()
        assert len(lines) == 1 and lines[0].startswith(
            "hstid: note: compiled kernels are not cached, so each run compiles them anew ("
        ), lines
        assert "set NUMBA_CACHE_DIR to a writable folder" in lines[0]
        assert not (tmp_path / "temp").exists() or not any((tmp_path / "temp").iterdir())
    finally:
        (tmp_path / "home").chmod(0o755)


def _fake_folders(monkeypatch, writable: set[str], xdg: str | None = None):
    monkeypatch.setattr(
        numba_cache, "_in_tree_folders", lambda: ["/pkg/__pycache__", "/pkg/io/__pycache__"]
    )
    monkeypatch.setattr(numba_cache, "_writable", lambda folder: folder in writable)
    monkeypatch.setattr(numba_cache, "_private_parent", lambda folder: folder in writable)
    monkeypatch.setattr(numba_cache, "_numba_user_cache", lambda environ: "/home/u/.cache/numba")
    monkeypatch.setattr(
        numba_cache,
        "_fallback_folders",
        lambda environ: (
            ([(f"{xdg}/hstid/numba", False)] if xdg else []) + [("/tmp/hstid-7/numba", True)]
        ),
    )


@pytest.mark.parametrize(
    ("environ", "writable", "xdg", "mode", "folder"),
    [
        ({}, {"/pkg/__pycache__", "/pkg/io/__pycache__"}, None, "numba", ""),
        ({}, {"/pkg/__pycache__", "/home/u/.cache/numba"}, None, "numba", ""),
        ({"NUMBA_CACHE_DIR": "/mine"}, set(), None, "numba", ""),
        (
            {},
            {"/pkg/__pycache__", "/x/hstid/numba", "/tmp/hstid-7/numba"},
            "/x",
            "folder",
            "/x/hstid/numba",
        ),
        ({}, {"/tmp/hstid-7/numba"}, "/x", "folder", "/tmp/hstid-7/numba"),
        ({}, set(), "/x", "off", ""),
    ],
    ids=["in-tree", "user-wide", "user-chose", "xdg", "temp", "nothing-writable"],
)
def test_the_cache_folder_is_chosen_in_order(monkeypatch, environ, writable, xdg, mode, folder):
    _fake_folders(monkeypatch, writable, xdg)
    choice = numba_cache.choose(environ)
    assert (choice.mode, choice.folder) == (mode, folder)
    assert bool(choice.note) == (mode != "numba")


def test_a_temp_folder_another_user_can_write_is_not_used(tmp_path):
    shared = tmp_path / f"hstid-{os.getuid()}"
    shared.mkdir()
    shared.chmod(0o777)
    assert not numba_cache._private_parent(str(shared / "numba"))
    shared.chmod(0o700)
    assert numba_cache._private_parent(str(shared / "numba"))
