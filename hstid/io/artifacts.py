"""Versioned HDF5 artifacts: one file per stage per run, atomic, self-describing.

Layout of an artifact (``WORKDIR/<run>/<stage>.h5``)::

    /                      root attributes:
                             schema          "hstid.<stage>/<version>"
                             hstid_version   version of the hstid that wrote it
                             created_utc     ISO 8601 UTC time
                             command         command line (or the calling function)
                             config_hash     SHA-256 of the canonical config ("" if none)
                             config_json     the whole config, canonical JSON ("" if none)
                             parents_json    [{"path", "sha256", "schema"}], paths relative
                                             to the artifact's folder
                             attrs_json      the stage's own attributes (JSON object)
    /<name>                one dataset per array, attribute ``units``; time is axis 0

Only arrays, strings and JSON live in the file: never a pickle (NeXus ``datarules``,
equinox serialisation: structure is rebuilt in code).

Writes are atomic: the file is written under a hidden temporary name in the target's
folder, flushed, fsync'ed and renamed over the target. A process killed mid-write leaves
at most a ``.<name>.tmp-*`` file that no reader opens.

This module is the only importer of h5py in hstid, together with the ``.mat`` v7.3
reader in :mod:`hstid.io.readers`.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import os
import sys
import tempfile
import threading
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from .._version import __version__
from ..errors import InputError, LineageError, SchemaError
from .._json import jsonable

__all__ = [
    "Artifact",
    "ParentRecord",
    "parent_record",
    "SCHEMA_VERSIONS",
    "write_artifact",
    "write_hashed_artifact",
    "read_artifact",
    "read_header",
    "file_sha256",
    "sha256_in_background",
    "lineage",
    "verify_parents",
    "describe",
]

#: Newest schema version of each stage that this hstid can write and read.
#: Raising a version: keep the reader able to read the old ones.
SCHEMA_VERSIONS: dict[str, int] = {
    "ingest": 1,
    "filter": 1,
    "truth": 1,
    "torque": 1,
    "fit": 1,
    "greybox": 1,
    "validate": 1,
    "discover": 1,
    "observe": 1,
}


@dataclass(frozen=True)
class ParentRecord:
    """One input of an artifact: where it was and its SHA-256 when the artifact was made."""

    path: str
    sha256: str
    schema: str = ""
    abspath: str = ""

    def resolve(self, artifact_path: Path) -> Path:
        """Where the parent is now: relative to the artifact's folder (the pair was moved
        together), else the absolute path recorded when the artifact was made."""
        rel = Path(os.path.normpath(artifact_path.parent / self.path))
        if rel.exists() or not self.abspath:
            return rel
        return Path(self.abspath)


@dataclass
class Artifact:
    """An artifact read back: arrays with units and the record of what made it.

    Attributes
    ----------
    path : Path
    schema : str
        e.g. ``"hstid.filter/1"``.
    stage : str
    version : int
    datasets : dict of str -> ndarray
    units : dict of str -> str
    attrs : dict
        The stage's own attributes.
    header : dict
        hstid_version, created_utc, command, config_hash.
    config_json : str
        The config the stage ran with ("" if none).
    parents : list of ParentRecord
    """

    path: Path
    schema: str
    stage: str
    version: int
    datasets: dict[str, np.ndarray] = field(default_factory=dict)
    units: dict[str, str] = field(default_factory=dict)
    attrs: dict[str, Any] = field(default_factory=dict)
    header: dict[str, str] = field(default_factory=dict)
    config_json: str = ""
    parents: list[ParentRecord] = field(default_factory=list)

    @property
    def config_hash(self) -> str:
        return self.header.get("config_hash", "")

    def __getitem__(self, name: str) -> np.ndarray:
        return self.datasets[name]


def file_sha256(path: str | Path, chunk: int = 1 << 20) -> str:
    """SHA-256 hex digest of a file's bytes."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while block := f.read(chunk):
            h.update(block)
    return h.hexdigest()


def write_artifact(
    path: str | Path,
    *,
    stage: str,
    datasets: Mapping[str, tuple[np.ndarray, str]],
    attrs: Mapping[str, Any] | None = None,
    config: Any = None,
    parents: Sequence[str | Path | ParentRecord] = (),
    command: str | None = None,
    compress: bool = False,
    created_utc: str | None = None,
) -> Path:
    """Write an artifact atomically and return its path.

    Parameters
    ----------
    path : path
        Target file; its folder is created if needed.
    stage : str
        Stage name; must be in :data:`SCHEMA_VERSIONS`.
    datasets : mapping name -> (array, units)
        Every array needs a unit string (``"Pa"``, ``"rad/s"``, ``"1"`` for dimensionless).
        Names may contain ``/`` to make groups. Time is axis 0.
    attrs : mapping
        JSON-serialisable stage attributes (stored as one JSON object).
    config : hstid.config.Config, optional
        Recorded as hash and canonical JSON.
    parents : sequence of paths or ParentRecord
        Input files (artifacts or raw data); hashed now.
    command : str, optional
        What made it; defaults to this process's command line.
    compress : bool
        gzip-compress datasets (smaller, slower to write).
    created_utc : str, optional
        Time stamp to record instead of now (ISO 8601): a file regenerated from the same
        inputs is then byte-identical (the committed dataset's truth file).
    """
    return _write(path, stage, datasets, attrs, config, parents, command, compress, created_utc, with_sha256=False)[0]


def write_hashed_artifact(
    path: str | Path,
    *,
    stage: str,
    datasets: Mapping[str, tuple[np.ndarray, str]],
    attrs: Mapping[str, Any] | Callable[[], Mapping[str, Any]] | None = None,
    config: Any = None,
    parents: Sequence[str | Path | ParentRecord | Callable[[], ParentRecord]] = (),
    command: str | None = None,
    compress: bool = False,
    created_utc: str | None = None,
) -> tuple[Path, str]:
    """:func:`write_artifact`, also returning the SHA-256 of the bytes written.

    The hash is taken from the finished temporary file (still in the page cache) while it
    is fsync'ed, so the next stage can record this artifact as its parent without reading
    it again. Same parameters as :func:`write_artifact`, except that ``attrs`` and each
    parent may also be a callable returning them: these are called after the arrays are
    written (the root attributes then follow the arrays in the file), so a parent that
    another thread is still writing and hashing does not hold this write up.
    """
    return _write(path, stage, datasets, attrs, config, parents, command, compress, created_utc, with_sha256=True)


def _write(path, stage, datasets, attrs, config, parents, command, compress, created_utc, *, with_sha256: bool) -> tuple[Path, str | None]:
    if stage not in SCHEMA_VERSIONS:
        raise ValueError(f"unknown artifact stage {stage!r}")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    late = callable(attrs) or any(callable(p) for p in parents)
    parent_records = [] if late else [_parent_record(p, path) for p in parents]

    def root_attrs() -> dict[str, str]:
        records = [_parent_record(p() if callable(p) else p, path) for p in parents] if late else parent_records
        own = attrs() if callable(attrs) else attrs
        return {
            "schema": f"hstid.{stage}/{SCHEMA_VERSIONS[stage]}",
            "hstid_version": __version__,
            "created_utc": created_utc or datetime.now(timezone.utc).isoformat(timespec="seconds"),
            "command": command if command is not None else " ".join(sys.argv),
            "config_hash": config.hash() if config is not None else "",
            "config_json": config.to_json() if config is not None else "",
            "parents_json": json.dumps([r.__dict__ for r in records]),
            "attrs_json": json.dumps(jsonable(dict(own or {})), sort_keys=True),
        }

    fd, tmp_name = tempfile.mkstemp(prefix=f".{path.name}.tmp-", dir=path.parent)
    os.close(fd)
    tmp = Path(tmp_name)
    sha = None
    try:
        with h5py.File(tmp, "w") as f:
            if not late:  # the usual order: a file regenerated from the same inputs is byte-identical
                _set_attrs(f, root_attrs())
            for name, (array, units) in datasets.items():
                _write_dataset(f, name, array, units, compress)
            if late:
                _set_attrs(f, root_attrs())
        if with_sha256:
            # Hash the finished bytes beside the fsync (both release the GIL); the rename
            # below does not change them.
            job = sha256_in_background(tmp)
            _fsync(tmp)
            sha = job.result()
        else:
            _fsync(tmp)
        os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes 0600; an artifact is as readable as any file
        aside = _set_aside(path)
        try:
            os.replace(tmp, path)
        finally:
            if aside is not None:
                _discard(aside)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return path, sha


def _set_aside(path: Path) -> Path | None:
    """A second, hidden name for the artifact at ``path`` that a write is about to replace
    (None if there is none, or the file system has no hard links): the rename then does not
    free the old file's blocks and pages, which costs 0.5-3 ms for an ingest artifact
    (measured), and :func:`_discard` frees them in the background. A crash in between
    leaves a hidden ``.<name>.old-*`` file that no reader opens, as a temporary may."""
    aside = path.with_name(f".{path.name}.old-{os.getpid()}-{next(_ASIDE_COUNT)}")
    try:
        os.link(path, aside)
    except OSError:
        return None
    return aside


_ASIDE_COUNT = itertools.count()


def _discard(aside: Path) -> None:
    _pool("discard", 1).submit(aside.unlink, missing_ok=True)


def sha256_in_background(source: str | Path | bytes) -> Future:
    """A future of the SHA-256 hex digest of a file, or of bytes already read, computed on a
    thread kept for the process: hashlib releases the GIL, so the hash runs beside a
    parser, a filter or an fsync, and no thread is started per file (0.1-0.3 ms each)."""
    if isinstance(source, (bytes, bytearray, memoryview)):
        return _pool("hash", 2).submit(_bytes_sha256, source)
    return _pool("hash", 2).submit(file_sha256, source)


def _bytes_sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


_POOLS: dict[str, ThreadPoolExecutor] = {}
_POOLS_LOCK = threading.Lock()


def _pool(name: str, workers: int) -> ThreadPoolExecutor:
    """The process's pool ``name`` (its threads are joined at interpreter exit; a forked
    child makes its own)."""
    with _POOLS_LOCK:
        pool = _POOLS.get(name)
        if pool is None:
            pool = _POOLS[name] = ThreadPoolExecutor(max_workers=workers, thread_name_prefix=f"hstid-{name}")
    return pool


if hasattr(os, "register_at_fork"):  # POSIX
    os.register_at_fork(after_in_child=_POOLS.clear)


def read_header(path: str | Path, stage: str | None = None) -> Artifact:
    """Read an artifact's record (schema, header, attrs, parents) without its arrays."""
    return _read(Path(path), stage, with_data=False)


def read_artifact(path: str | Path, stage: str | None = None) -> Artifact:
    """Read an artifact; with ``stage``, refuse any other kind.

    Raises
    ------
    InputError
        The file is missing or not HDF5.
    SchemaError
        Not an hstid artifact, another stage, or a schema version newer than this hstid knows.
    """
    return _read(Path(path), stage, with_data=True)


def lineage(path: str | Path) -> list[dict[str, Any]]:
    """The chain of parents of an artifact, each verified against its recorded hash.

    Returns a flat list of nodes ``{"path", "schema", "sha256", "status", "depth"}`` in
    depth-first order, the artifact itself first; ``status`` is ``"ok"``, ``"changed"``
    (the file's hash differs from the one recorded), ``"missing"``, or ``"root"``.
    """
    path = Path(path)
    nodes: list[dict[str, Any]] = []
    head = read_header(path)
    nodes.append({"path": str(path), "schema": head.schema, "sha256": file_sha256(path), "status": "root", "depth": 0})
    _walk_parents(head, 1, nodes, seen={path.resolve()})
    return nodes


def verify_parents(artifact: Artifact) -> None:
    """Raise :class:`LineageError` if any recorded parent is missing or changed."""
    for p in artifact.parents:
        where = p.resolve(artifact.path)
        if not where.exists():
            raise LineageError(f"{artifact.path}: parent {p.path} is missing")
        if file_sha256(where) != p.sha256:
            raise LineageError(f"{artifact.path}: parent {p.path} changed since this artifact was made")


# --------------------------------------------------------------------------- helpers


def _walk_parents(head: Artifact, depth: int, nodes: list, seen: set) -> None:
    for p in head.parents:
        where = p.resolve(head.path)
        node = {"path": str(where), "schema": p.schema, "sha256": p.sha256, "depth": depth}
        nodes.append(node)
        if not where.exists():
            node["status"] = "missing"
            continue
        node["status"] = "ok" if file_sha256(where) == p.sha256 else "changed"
        if p.schema.startswith("hstid.") and where.resolve() not in seen:
            seen.add(where.resolve())
            try:
                _walk_parents(read_header(where), depth + 1, nodes, seen)
            except (SchemaError, InputError):
                node["status"] = "unreadable"


def parent_record(parent: str | Path, artifact_path: str | Path, *, sha256: str | None = None, schema: str | None = None) -> ParentRecord:
    """Record ``parent`` as an input of the artifact to be written at ``artifact_path``.

    Pass ``sha256`` (and ``schema``) when the caller already knows them, to hash a large
    file only once.
    """
    p = Path(parent)
    if schema is None:
        schema = ""
        if p.suffix == ".h5" and h5py.is_hdf5(p):
            with h5py.File(p, "r") as f:
                schema = str(f.attrs.get("schema", ""))
    rel = os.path.relpath(p.resolve(), Path(artifact_path).parent.resolve())
    return ParentRecord(path=rel, sha256=sha256 or file_sha256(p), schema=schema, abspath=str(p.resolve()))


def _parent_record(p: str | Path | ParentRecord, artifact_path: Path) -> ParentRecord:
    return p if isinstance(p, ParentRecord) else parent_record(p, artifact_path)


# The writes below use h5py's low-level API: the files are byte for byte those of
# ``f.attrs[k] = v`` and ``f.create_dataset(name, data=arr).attrs["units"] = u`` (same
# property lists: no time stamps, default fill, contiguous), in about two thirds of the time
# (1.5-2 ms less per ingest+filter pair of artifacts, measured).
_STR = h5py.string_dtype()


def _set_str_attr(obj: h5py.h5o.ObjectID, key: str, value: str) -> None:
    attr = h5py.h5a.create(obj, key.encode(), h5py.h5t.py_create(_STR, logical=True), h5py.h5s.create_simple(()))
    try:
        attr.write(np.asarray(value, dtype=_STR), mtype=h5py.h5t.py_create(_STR))
    finally:
        attr.close()


def _set_attrs(f: h5py.File, values: Mapping[str, str]) -> None:
    for key, value in values.items():
        _set_str_attr(f.id, key, value)


def _write_dataset(f: h5py.File, name: str, array: Any, units: str, compress: bool) -> None:
    if not isinstance(units, str):
        raise TypeError(f"dataset {name!r}: units must be a string")
    arr = np.asarray(array)
    if arr.dtype == object or arr.dtype.kind in "OV":
        raise TypeError(f"dataset {name!r}: only numeric or string arrays can be stored")
    if arr.dtype.kind == "U":
        arr = arr.astype(h5py.string_dtype())
    if compress and arr.size > 1024:
        ds = f.create_dataset(name, data=arr, compression="gzip", compression_opts=4, shuffle=True)
        ds.attrs["units"] = units
        return
    parent, _, leaf = name.rpartition("/")
    group = f.require_group(parent) if parent else f
    arr = np.asarray(arr, order="C")  # (not ascontiguousarray: it makes a 0-d array 1-d)
    dcpl = h5py.h5p.create(h5py.h5p.DATASET_CREATE)
    dcpl.set_obj_track_times(False)
    dsid = h5py.h5d.create(group.id, leaf.encode(), h5py.h5t.py_create(arr.dtype, logical=True), h5py.h5s.create_simple(arr.shape), dcpl=dcpl)
    try:
        dsid.write(h5py.h5s.ALL, h5py.h5s.ALL, arr)
        _set_str_attr(dsid, "units", units)
    finally:
        dsid.close()


def _read(path: Path, stage: str | None, with_data: bool) -> Artifact:
    if not path.exists():
        raise InputError(f"{path}: artifact not found")
    if not h5py.is_hdf5(path):
        raise InputError(f"{path}: not an HDF5 file")
    with h5py.File(path, "r") as f:
        schema = _attr_str(f, "schema")
        stage_name, version = _parse_schema(path, schema)
        if stage is not None and stage_name != stage:
            raise SchemaError(f"{path}: is a '{stage_name}' artifact, expected '{stage}'")
        art = Artifact(
            path=path,
            schema=schema,
            stage=stage_name,
            version=version,
            attrs=json.loads(_attr_str(f, "attrs_json") or "{}"),
            header={k: _attr_str(f, k) for k in ("hstid_version", "created_utc", "command", "config_hash")},
            config_json=_attr_str(f, "config_json"),
            parents=[ParentRecord(**d) for d in json.loads(_attr_str(f, "parents_json") or "[]")],
        )

        def visit(name: str, obj: Any) -> None:
            if isinstance(obj, h5py.Dataset):
                art.units[name] = str(obj.attrs.get("units", ""))
                if with_data:
                    data = obj[()]
                    if obj.dtype.kind == "O":
                        data = obj.asstr()[()]
                    art.datasets[name] = data
                else:
                    art.datasets[name] = np.empty(obj.shape, dtype=obj.dtype if obj.dtype.kind != "O" else "U1")

        f.visititems(visit)
    return art


def _attr_str(f: h5py.File, key: str) -> str:
    v = f.attrs.get(key, "")
    return v.decode() if isinstance(v, bytes) else str(v)


def _parse_schema(path: Path, schema: str) -> tuple[str, int]:
    if not schema.startswith("hstid.") or "/" not in schema:
        raise SchemaError(f"{path}: not an hstid artifact (no schema attribute)")
    name, _, ver = schema[len("hstid."):].partition("/")
    if name not in SCHEMA_VERSIONS:
        raise SchemaError(f"{path}: unknown artifact schema '{schema}'")
    try:
        version = int(ver)
    except ValueError:
        raise SchemaError(f"{path}: malformed schema version in '{schema}'") from None
    if version > SCHEMA_VERSIONS[name]:
        raise SchemaError(
            f"{path}: schema '{schema}' is newer than this hstid ({__version__}) reads "
            f"(up to hstid.{name}/{SCHEMA_VERSIONS[name]}); upgrade hstid"
        )
    if version < 1:
        raise SchemaError(f"{path}: invalid schema version in '{schema}'")
    return name, version



def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def _fsync(path: Path) -> None:
    """Flush a file's bytes to disk before it is renamed into place: after a crash the
    target is either the old file or the complete new one, never a torn mix."""
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def describe(path: str | Path) -> dict[str, Any]:
    """Everything ``hstid inspect`` shows, as plain data: schema, header, lineage, datasets, attrs."""
    head = read_header(path)
    return {
        "path": str(path),
        "schema": head.schema,
        "header": head.header,
        "lineage": lineage(path),
        "datasets": [
            {"name": k, "shape": list(v.shape), "dtype": str(v.dtype), "units": head.units[k]} for k, v in sorted(head.datasets.items())
        ],
        "attrs": head.attrs,
    }
