"""Catalog stage: every run of a workdir, with the scores of every model on it, gathered from
the artifacts into one Parquet table (:func:`build_catalog`, :func:`write_catalog`).

The table is tidy at the grain (run, model, scoring artifact): one row per run and per model
that scores it (a fit's family on the run, a complete model validated or applied on it, a
discovery's final model on it), its run's metadata repeated on each; a run that no model
scores has one row, its model columns null. Where a row comes from:

- the run: ``ingest.h5`` (source file and its SHA-256, gear, sample rate, duration) and, for a
  fleet run, ``track.h5`` (the flow-balance estimates with σ, thesis eqs 3.8, 3.15);
- the model: ``fit.h5``/``fit-*.h5`` (:func:`~hstid.stages.fit.read_fit_report`, §6.3–6.4) and
  ``greybox.h5`` (:func:`~hstid.stages.greybox.read_complete_model`: the estimates with σ and
  the effects switched on, §6.5), both read whole with their content digest checked;
- the scores: the fit itself, ``validate.h5``/``validate-*.h5`` (its complete model is the
  ``greybox.h5`` it records as parent), ``apply-<id>.h5`` and ``discover.h5`` (the accepted
  effects, the final model's free-run fit on each run), read by their header.

A workdir laid out as ``hstid track`` lays one (``W/<machine>/<run>/``) gives each row its
``machine``, the folder between ``W`` and the run's folder (null for ``W/<run>/``); a run
named ``<YYYY-MM-DD>_<name>`` its ``date``. Every quantity is in SI but for the scores, whose
units are in their column names (fit %, RMSE in bar and rpm as ``validate`` gives them); each
column's unit is also in its Parquet field metadata (``unit``). docs/catalog.md lists the
columns.
"""

from __future__ import annotations

import json
import math
import os
import re
import tempfile
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from datetime import date
from pathlib import Path
from typing import Any

import pyarrow as pa
import pyarrow.parquet as pq

from .._version import __version__
from ..errors import HstidError, InputError
from ..io.artifacts import Artifact, file_sha256, read_artifact, read_header
from .fit import TARGETS, read_fit_report
from .greybox import read_complete_model

__all__ = [
    "CATALOG_SCHEMA",
    "CATALOG_NAME",
    "COLUMNS",
    "Catalog",
    "Skipped",
    "build_catalog",
    "write_catalog",
]

#: Schema of the catalog (the Parquet file's ``hstid`` metadata and the JSON summary).
CATALOG_SCHEMA = "hstid.catalog/1"

#: File name of the catalog in its workdir.
CATALOG_NAME = "catalog.parquet"

#: The stages whose artifacts the catalog reads; every other hstid artifact is passed over.
READ_STAGES = ("ingest", "track", "fit", "greybox", "validate", "apply", "discover")

_PROVENANCE = ("path", "schema", "hstid_version", "config_hash")

#: The columns every catalog has, in order: name, Arrow type, unit ("" for none). The estimates
#: follow them, named by parameter (``track_<name>``, ``est_<name>``, each with ``_std_error``).
COLUMNS: tuple[tuple[str, pa.DataType, str], ...] = (
    ("machine", pa.string(), ""),
    ("date", pa.date32(), ""),
    ("run", pa.string(), ""),
    ("source", pa.string(), ""),
    ("source_sha256", pa.string(), ""),
    ("source_format", pa.string(), ""),
    ("gear", pa.string(), ""),
    ("fs_hz", pa.float64(), "Hz"),
    ("n_samples", pa.int64(), ""),
    ("duration_s", pa.float64(), "s"),
    ("model_kind", pa.string(), ""),
    ("family", pa.string(), ""),
    ("model_id", pa.string(), ""),
    ("train", pa.string(), ""),
    ("is_train", pa.bool_(), ""),
    ("scored_by", pa.string(), ""),
    ("stable", pa.bool_(), ""),
    ("T_d_fit_percent", pa.float64(), "%"),
    ("T_d_rmse_N_m", pa.float64(), "N*m"),
    ("T_L_fit_percent", pa.float64(), "%"),
    ("T_L_rmse_N_m", pa.float64(), "N*m"),
    ("p_fit_percent", pa.float64(), "%"),
    ("n_p_fit_percent", pa.float64(), "%"),
    ("n_m_fit_percent", pa.float64(), "%"),
    ("p_rmse_bar", pa.float64(), "bar"),
    ("n_p_rmse_rpm", pa.float64(), "rpm"),
    ("n_m_rmse_rpm", pa.float64(), "rpm"),
    ("T_d_model_fit_percent", pa.float64(), "%"),
    ("effects", pa.string(), ""),
    ("effect_values_json", pa.string(), ""),
    *(
        (f"{role}_{what}", pa.string(), "")
        for role in ("ingest", "track", "model", "scores")
        for what in _PROVENANCE
    ),
)

#: A run's date in its name: ``<YYYY-MM-DD>_<name>`` (a fleet file, ``hstid simulate --campaign fleet``).
_DATED = re.compile(r"^(\d{4}-\d{2}-\d{2})_")

#: The complete model's signals: fit % key, RMSE key of ``validate``'s scores.
_SIGNALS = (("p", "p_bar"), ("n_p", "n_p_rpm"), ("n_m", "n_m_rpm"))

#: Sort rank of the scoring artifacts within a run's rows.
_SCORED_ORDER = {"fit": 0, "validate": 1, "apply": 2, "discover": 3, None: 4}


@dataclass(frozen=True)
class Skipped:
    """A ``.h5`` file under the workdir the catalog could not use, and why (one line)."""

    path: Path
    reason: str


@dataclass
class Catalog:
    """The catalog of a workdir: the table, and the files passed over as unreadable."""

    workdir: Path
    table: pa.Table
    skipped: list[Skipped] = field(default_factory=list)

    def summary(self, path: str | Path | None = None) -> dict[str, Any]:
        """What a CI job compares: ``rows``, ``columns`` (names in order), ``machines``,
        ``runs`` (distinct machine and run), ``models`` (distinct ``<model_kind>/<family>``),
        ``skipped`` (path, reason) and ``path`` (where it was written)."""
        rows = self._keys()
        return {
            "format": CATALOG_SCHEMA,
            "path": None if path is None else str(path),
            "rows": self.table.num_rows,
            "columns": list(self.table.column_names),
            "machines": sorted({r["machine"] for r in rows if r["machine"] is not None}),
            "runs": len({(r["machine"], r["run"]) for r in rows}),
            "models": sorted(
                {f"{r['model_kind']}/{r['family']}" for r in rows if r["model_kind"] is not None}
            ),
            "skipped": [{"path": str(s.path), "reason": s.reason} for s in self.skipped],
        }

    def by_machine(self) -> list[dict[str, Any]]:
        """Per machine (None for runs outside a fleet layout): ``runs``, ``rows``, ``first`` and
        ``last`` date (None without dates) and ``models`` (``<model_kind>/<family>``)."""
        groups: dict[Any, list[dict]] = {}
        for r in self._keys():
            groups.setdefault(r["machine"], []).append(r)
        out = []
        for machine in sorted(groups, key=lambda m: (m is not None, m or "")):
            rows = groups[machine]
            days = sorted(r["date"] for r in rows if r["date"] is not None)
            kinds = {f"{r['model_kind']}/{r['family']}" for r in rows if r["model_kind"]}
            out.append(
                {
                    "machine": machine,
                    "runs": len({r["run"] for r in rows}),
                    "rows": len(rows),
                    "first": days[0] if days else None,
                    "last": days[-1] if days else None,
                    "models": sorted(kinds),
                }
            )
        return out

    def _keys(self) -> list[dict[str, Any]]:
        """The rows' machine, date, run, model kind and family (what the summaries count)."""
        return self.table.select(["machine", "date", "run", "model_kind", "family"]).to_pylist()


def build_catalog(workdir: str | Path) -> Catalog:
    """The catalog of every run found under ``workdir`` (module docstring); a ``.h5`` that is
    no readable hstid artifact, or one whose record is malformed, is left out and named in
    :attr:`Catalog.skipped`.

    Raises
    ------
    InputError
        ``workdir`` is not a folder, or holds no run nor model artifact.
    """
    w = Path(workdir)
    if not w.is_dir():
        raise InputError(
            f"{w}: not a folder; catalog takes a workdir (the --workdir of the commands)"
        )
    found = _Found(w)
    for path in _h5_files(w):
        found.add(path)
    rows = list(found.rows())
    if not rows:
        raise InputError(
            f"{w}: no run nor model artifact (W/<run>/ingest.h5, W/<machine>/<run>/ingest.h5 ...) "
            "in this folder"
        )
    rows.sort(key=_row_order)
    return Catalog(w, _table(rows, w, found.units), found.skipped)


def write_catalog(catalog: Catalog, path: str | Path) -> Path:
    """Write the catalog's table to ``path`` (Parquet) atomically: into a hidden temporary file
    beside it, fsync'ed and renamed over it; on any error the temporary is removed and
    ``path`` is left as it was."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp_name = tempfile.mkstemp(prefix=f".{path.name}.tmp-{os.getpid()}-", dir=path.parent)
    tmp = Path(tmp_name)
    try:
        with os.fdopen(fd, "wb") as f:
            pq.write_table(catalog.table, f)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes 0600; as readable as any file made
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return path


# ---- finding and reading the artifacts --------------------------------------------------------


def _h5_files(w: Path) -> Iterator[Path]:
    """Every ``.h5`` under ``w`` but hidden ones (an atomic writer's temporaries), sorted."""
    for path in sorted(w.rglob("*.h5")):
        if not any(part.startswith(".") for part in path.relative_to(w).parts):
            yield path


@dataclass
class _Model:
    """A model artifact found in the workdir: its identity, provenance and estimates."""

    kind: str
    sha256: str
    provenance: dict[str, str]
    train: list[str]
    families: list[str] = field(default_factory=list)
    estimates: dict[str, tuple[float | None, float | None, str]] = field(default_factory=dict)
    effects: list[str] | None = None
    effect_values: dict[str, Any] | None = None


class _Found:
    """The artifacts of a workdir, gathered file by file, then joined into rows."""

    def __init__(self, w: Path) -> None:
        self.w = w
        self.runs: dict[tuple[Path, str], dict[str, Any]] = {}
        self.tracks: dict[tuple[Path, str], dict[str, Any]] = {}
        self.models: dict[str, _Model] = {}
        self.scores: list[dict[str, Any]] = []
        self.skipped: list[Skipped] = []
        #: The units of the estimates' columns (``track_*``, ``est_*``).
        self.units: dict[str, str] = {}

    def add(self, path: Path) -> None:
        """Read one file into the record, or note it skipped (and nothing of it kept)."""
        stage, n_scores, models = "artifact", len(self.scores), set(self.models)
        try:
            head = read_header(path)
            stage = head.stage
            if stage in READ_STAGES:
                getattr(self, f"_add_{stage}")(path, head)
            return
        except HstidError as exc:
            reason = _one_line(str(exc)).removeprefix(f"{path}: ")
        except (KeyError, TypeError, ValueError, AttributeError, IndexError) as exc:
            # A record of this hstid's schema lacking what its writer puts there: hand-made or
            # from a foreign tool, so passed over like an unreadable file.
            reason = f"malformed {stage} record ({_reason(exc)})"
        del self.scores[n_scores:]
        for sha in set(self.models) - models:
            del self.models[sha]
        self.skipped.append(Skipped(path, reason))

    def _add_ingest(self, path: Path, head: Artifact) -> None:
        a = head.attrs
        fs, n = float(a["fs_hz"]), int(a["n_samples"])
        raw = next((p for p in head.parents if not p.schema.startswith("hstid.")), None)
        self.runs[(_base(path), str(a.get("run", path.parent.name)))] = {
            "source": a.get("source"),
            "source_sha256": None if raw is None else raw.sha256,
            "source_format": a.get("source_format"),
            "gear": a.get("gear"),
            "fs_hz": fs,
            "n_samples": n,
            "duration_s": n / fs if fs > 0 else None,
            **self._provenance("ingest", path, head),
        }

    def _add_track(self, path: Path, head: Artifact) -> None:
        a = head.attrs
        row = self._provenance("track", path, head)
        for name in a["values"]:
            row[f"track_{name}"] = _real(a["values"][name])
            row[f"track_{name}_std_error"] = _real(a["std_errors"][name])
            self.units[f"track_{name}"] = self.units[f"track_{name}_std_error"] = a["units"][name]
        self.tracks[(_base(path), str(a["run"]))] = row

    def _add_fit(self, path: Path, head: Artifact) -> None:
        art = read_artifact(path, "fit")
        report = read_fit_report(art)
        model = self._model("fit", path, art, list(report.train))
        model.families = list(art.attrs["families"])
        by_run: dict[tuple[str, str], dict[str, Any]] = {}
        for s in report.scores:
            row = by_run.setdefault((s.run, s.family), {"stable": True})
            row[f"{s.target}_fit_percent"] = _real(s.fit_percent)
            row[f"{s.target}_rmse_N_m"] = _real(s.rmse)
            row["stable"] = row["stable"] and s.stable
        for (run, family), scores in by_run.items():
            self._score(path, head, "fit", run, model.sha256, family, scores)

    def _add_greybox(self, path: Path, head: Artifact) -> None:
        art = read_artifact(path, "greybox")
        complete = read_complete_model(art)
        r = complete.result
        model = self._model("greybox", path, art, list(complete.train))
        model.families = ["complete"]
        model.estimates = {
            n: (_real(r.estimates[n]), _real(r.std_errors[n]), u) for n, u in zip(r.names, r.units)
        }
        for n, u in zip(r.names, r.units):
            self.units[f"est_{n}"] = self.units[f"est_{n}_std_error"] = u
        model.effects = list(complete.effects)
        model.effect_values = {e["name"]: e.get("values") for e in art.attrs.get("effects", [])}

    def _add_validate(self, path: Path, head: Artifact) -> None:
        parent = next((p for p in head.parents if p.schema.startswith("hstid.greybox/")), None)
        if parent is None:
            raise ValueError("no greybox.h5 among its parents")
        for run, s in head.attrs["scores"].items():
            self._score(path, head, "validate", run, parent.sha256, "complete", _complete(s))

    def _add_apply(self, path: Path, head: Artifact) -> None:
        a = head.attrs
        m, scores = a["model"], a["scores"]
        if m["kind"] == "greybox":
            self._score(path, head, "apply", a["run"], m["sha256"], "complete", _complete(scores))
            return
        families = dict.fromkeys(f for fams in scores.values() for f in fams)
        for family in families:
            row: dict[str, Any] = {"stable": True}
            for target in TARGETS:
                s = scores.get(target, {}).get(family, {})
                row[f"{target}_fit_percent"] = _real(s.get("fit_percent"))
                row[f"{target}_rmse_N_m"] = _real(s.get("rmse"))
                row["stable"] = row["stable"] and bool(s.get("stable", False))
            self._score(path, head, "apply", a["run"], m["sha256"], family, row, fallback=m)

    def _add_discover(self, path: Path, head: Artifact) -> None:
        a = head.attrs
        sha = file_sha256(path)
        model = _Model("discover", sha, self._provenance("model", path, head), list(a["train"]))
        model.families = ["complete"]
        model.effects = list(a["accepted"])
        model.effect_values = dict(a.get("effect_values", {}))
        self.models[sha] = model
        for run, fits in a["fit_after_per_run"].items():
            scores = {f"{k}_fit_percent": _real(fits.get(k)) for k, _ in _SIGNALS}
            self._score(path, head, "discover", run, sha, "complete", scores)

    def _model(self, kind: str, path: Path, art: Artifact, train: list[str]) -> _Model:
        sha = file_sha256(path)
        model = _Model(kind, sha, self._provenance("model", path, art), train)
        self.models[sha] = model
        return model

    def _score(self, path, head, by, run, model_sha, family, scores, fallback=None) -> None:
        """Record the scores of the model ``model_sha`` (``family``) on ``run``, made by the
        artifact at ``path``; ``fallback``: the model as the scoring artifact records it."""
        self.scores.append(
            {
                "base": _base(path),
                "run": str(run),
                "scored_by": by,
                "model_sha": model_sha,
                "family": family,
                "fallback": fallback,
                **scores,
                **self._provenance("scores", path, head),
            }
        )

    def _provenance(self, role: str, path: Path, head: Artifact) -> dict[str, str]:
        return {
            f"{role}_path": _relative(path, self.w),
            f"{role}_schema": head.schema,
            f"{role}_hstid_version": head.header.get("hstid_version"),
            f"{role}_config_hash": head.header.get("config_hash"),
        }

    # ---- joining ----------------------------------------------------------------------------

    def rows(self) -> Iterator[dict[str, Any]]:
        """Every row: each score with its run and model, each model scoring nothing on its
        training runs, each run scored by nothing alone."""
        scored_models = {s["model_sha"] for s in self.scores}
        pending = list(self.scores)
        for model in self.models.values():
            if model.sha256 not in scored_models:
                base = self._model_base(model)
                pending += [
                    {"base": base, "run": run, "scored_by": None, "model_sha": model.sha256}
                    for run in model.train
                ]
        seen = set()
        for s in pending:
            key = (s["base"], s["run"])
            seen.add(key)
            yield {**self._run_columns(key), **self._model_columns(s), **_scores_of(s)}
        for key in sorted(set(self.runs) | set(self.tracks), key=lambda k: (str(k[0]), k[1])):
            if key not in seen:
                yield self._run_columns(key)

    def _model_base(self, model: _Model) -> Path:
        return _base(self.w / model.provenance["model_path"])

    def _run_columns(self, key: tuple[Path, str]) -> dict[str, Any]:
        base, run = key
        machine = _relative(base, self.w) if base != self.w else None
        return {
            "machine": machine,
            "date": _run_date(run),
            "run": run,
            **self.runs.get(key, {}),
            **self.tracks.get(key, {}),
        }

    def _model_columns(self, s: Mapping[str, Any]) -> dict[str, Any]:
        model = self.models.get(s["model_sha"])
        if model is None:  # scored by a model not (or no longer) in the workdir
            return _recorded_model(s)
        row = {
            "model_kind": model.kind,
            "family": s.get("family") or model.families[0],
            "model_id": model.sha256[:12],
            "train": "+".join(model.train),
            "is_train": s["run"] in model.train,
            **model.provenance,
        }
        if model.effects is not None:
            row["effects"] = ",".join(model.effects)
            row["effect_values_json"] = json.dumps(model.effect_values or {}, sort_keys=True)
        for name, (value, se, _) in model.estimates.items():
            row[f"est_{name}"], row[f"est_{name}_std_error"] = value, se
        return row


def _recorded_model(s: Mapping[str, Any]) -> dict[str, Any]:
    """The model columns of a score whose model artifact is not in the workdir: what the
    scoring artifact records of it (an apply's model record), else its SHA-256 alone."""
    m = s.get("fallback") or {}
    train = list(m.get("trained_on", []))
    return {
        "model_kind": m.get("kind", "greybox" if s["scored_by"] == "validate" else None),
        "family": s.get("family"),
        "model_id": s["model_sha"][:12],
        "train": "+".join(train) if train else None,
        "is_train": s["run"] in train if train else None,
        "model_path": m.get("path"),
        "model_schema": m.get("schema"),
    }


def _scores_of(s: Mapping[str, Any]) -> dict[str, Any]:
    """A pending score's own columns (its scores, scoring artifact and its provenance)."""
    internal = {"base", "run", "model_sha", "family", "fallback"}
    return {k: v for k, v in s.items() if k not in internal}


def _complete(s: Mapping[str, Any]) -> dict[str, Any]:
    """The columns of a complete model's free-run scores on one run (``validate``'s record)."""
    rmse = s.get("rmse") or {}
    row: dict[str, Any] = {"stable": bool(s.get("stable", False))}
    for key, rmse_key in _SIGNALS:
        row[f"{key}_fit_percent"] = _real(s.get(key))
        row[f"{key}_rmse_{rmse_key.rpartition('_')[2]}"] = _real(rmse.get(rmse_key))
    row["T_d_model_fit_percent"] = _real(s.get("T_d_model_fit_percent"))
    return row


# ---- the table ----------------------------------------------------------------------------


def _row_order(row: Mapping[str, Any]) -> tuple:
    return (
        row.get("machine") or "",
        row["run"],
        _SCORED_ORDER[row.get("scored_by")],
        row.get("model_kind") or "",
        row.get("family") or "",
        row.get("model_id") or "",
        row.get("scores_path") or "",
    )


def _table(rows: list[dict[str, Any]], w: Path, estimate_units: Mapping[str, str]) -> pa.Table:
    """The rows as an Arrow table: :data:`COLUMNS`, then the track estimates, then the
    complete models' estimates (each name sorted), every unit in its field's metadata."""
    core = [name for name, _, _ in COLUMNS]
    extra = sorted({k for r in rows for k in r} - set(core))
    track = [k for k in extra if k.startswith("track_")]
    est = [k for k in extra if k.startswith("est_")]
    units = {name: unit for name, _, unit in COLUMNS}
    units.update(estimate_units)
    fields = [pa.field(name, kind) for name, kind, _ in COLUMNS]
    fields += [pa.field(name, pa.float64()) for name in (*track, *est)]
    fields = [f.with_metadata({"unit": units[f.name]}) if units.get(f.name) else f for f in fields]
    schema = pa.schema(fields).with_metadata(
        {
            "hstid": json.dumps(
                {"schema": CATALOG_SCHEMA, "hstid_version": __version__, "workdir": str(w)}
            )
        }
    )
    return pa.Table.from_pylist([{n: r.get(n) for n in schema.names} for r in rows], schema=schema)


def _real(x: Any) -> float | None:
    """A stored number as a float; None for a missing or non-finite one (null in the table)."""
    if x is None:
        return None
    x = float(x)
    return x if math.isfinite(x) else None


def _base(path: Path) -> Path:
    """The folder holding the run folders of an artifact at ``<base>/<folder>/<file>``."""
    return path.parent.parent


def _relative(path: Path, w: Path) -> str:
    try:
        return path.relative_to(w).as_posix()
    except ValueError:
        return str(path)


def _one_line(text: str) -> str:
    return " ".join(text.split())


def _reason(exc: BaseException) -> str:
    return f"{type(exc).__name__}: {_one_line(str(exc))}"[:200]


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def _run_date(run: str) -> date | None:
    """The date a fleet run's name starts with (``<YYYY-MM-DD>_<run>``); None for a name without
    one or with a date that does not exist (``2024-13-01_x``)."""
    dated = _DATED.match(run)
    if not dated:
        return None
    try:
        return date.fromisoformat(dated.group(1))
    except ValueError:
        return None
