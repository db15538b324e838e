"""Report stage: what a workdir holds, gathered from its artifacts' records, as one summary
(:func:`summarise_workdir`) and one self-contained document (:func:`report_blocks`, rendered by
:func:`to_markdown` and :func:`to_html`).

The summary reads only the artifacts' headers (no arrays): the runs ingested (source file,
gear, duration), every fit's free-run scores per family and run (thesis §6.3–6.4), every
complete model's estimates with their standard errors and identifiability notes (§6.5), the
validation, discovery and apply scores, the PNG plots found in the workdir and each artifact's
provenance (schema, hstid version, time, command, config hash, parents).
:func:`validation_traces` reads a ``validate.h5``'s simulated signals beside the measured ones
of the runs' torque artifacts, for a plot that no command left in the workdir.
"""

from __future__ import annotations

import html
import os
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .._json import jsonable
from .._version import __version__
from ..errors import HstidError, InputError
from ..io.artifacts import file_sha256, read_artifact, read_header

__all__ = [
    "REPORT_SCHEMA",
    "Block",
    "summarise_workdir",
    "validation_traces",
    "report_blocks",
    "to_markdown",
    "to_html",
    "relative_link",
]

#: Schema of the report's JSON summary.
REPORT_SCHEMA = "hstid.report/1"

#: Relative standard error above which an estimate is noted as weakly determined.
WEAK = 0.5

#: Correlation of two estimates above which the report notes their split as weakly determined.
CORRELATED = 0.9

#: The standard errors' caveat (:mod:`hstid.complete.estimation`).
SIGMA_NOTE = (
    "standard errors are σ²(JᵀJ)⁻¹ at the optimum with white residuals assumed; simulation "
    "errors of real data are coloured, so read them as a lower bound"
)

#: Signals of a complete model's scores: key, label, unit of the RMSE.
_SIGNALS = (("p", "p", "bar"), ("n_p", "n_p", "rpm"), ("n_m", "n_m", "rpm"))


@dataclass(frozen=True)
class Block:
    """One element of the report: ``kind`` "heading" (``level``, ``text``), "text", "list"
    (``items``), "table" (``headers``, ``rows``) or "image" (``path``, ``text`` its caption)."""

    kind: str
    text: str = ""
    level: int = 2
    items: tuple[str, ...] = ()
    headers: tuple[str, ...] = ()
    rows: tuple[tuple[str, ...], ...] = ()
    path: str = ""


# ---- the summary ------------------------------------------------------------------------


def summarise_workdir(workdir: str | Path) -> dict[str, Any]:
    """Everything the report shows, JSON-ready (module docstring).

    Parameters
    ----------
    workdir : path
        The folder of the artifacts (``W/<run>/…``, ``W/<train>/…``).

    Raises
    ------
    InputError
        ``workdir`` is not a folder, or holds no hstid artifact.
    """
    w = Path(workdir)
    if not w.is_dir():
        raise InputError(
            f"{w}: not a folder; report takes a workdir (the --workdir of the commands)"
        )
    heads = _headers(w)
    if not heads:
        raise InputError(f"{w}: no hstid artifact (W/<run>/ingest.h5 ...) in this folder")
    by_stage: dict[str, list] = {}
    for path, head in heads:
        by_stage.setdefault(head.stage, []).append((path, head))
    return jsonable(
        {
            "format": REPORT_SCHEMA,
            "workdir": str(w),
            "hstid_version": __version__,
            "runs": [_run(w, p, h) for p, h in by_stage.get("ingest", [])],
            "fits": [_fit(w, p, h) for p, h in by_stage.get("fit", [])],
            "greybox": [_greybox(w, p, h) for p, h in by_stage.get("greybox", [])],
            "validate": [_validate(w, p, h) for p, h in by_stage.get("validate", [])],
            "discover": [_discover(w, p, h) for p, h in by_stage.get("discover", [])],
            "apply": [_apply(w, p, h) for p, h in by_stage.get("apply", [])],
            "plots": [_rel(p, w) for p in sorted(w.rglob("*.png"))],
            "artifacts": [_provenance(w, p, h) for p, h in heads],
        }
    )


def _headers(w: Path) -> list[tuple[Path, Any]]:
    """Every readable artifact under ``w`` (run folders and model folders), by path."""
    out = []
    for path in sorted(w.glob("*/*.h5")):
        try:
            out.append((path, read_header(path)))
        except HstidError:
            continue  # not an hstid artifact: not the report's business
    return out


def _rel(path: Path, w: Path) -> str:
    return path.relative_to(w).as_posix()


def _run(w: Path, path: Path, head) -> dict[str, Any]:
    a = head.attrs
    fs, n = float(a.get("fs_hz") or 0), int(a.get("n_samples") or 0)
    folder = path.parent
    stages = [
        s
        for s in ("ingest", "filter", "torque", "observe", "predict")
        if (folder / f"{s}.h5").exists()
    ]
    torque = folder / "torque.h5"
    kept = None
    if torque.exists():
        t = read_header(torque).attrs
        kept = int(t.get("n_samples", 0)) / float(t["fs_hz"]) if t.get("fs_hz") else None
    return {
        "run": a.get("run", folder.name),
        "file": a.get("source"),
        "format": a.get("source_format"),
        "gear": a.get("gear"),
        "fs_hz": fs,
        "n_samples": n,
        "duration_s": n / fs if fs else None,
        "torque_duration_s": kept,
        "reflex_repairs": a.get("reflex_repairs", {}),
        "stages": stages,
    }


def _model_id(path: Path) -> str:
    return file_sha256(path)[:12]


def _fit(w: Path, path: Path, head) -> dict[str, Any]:
    a = head.attrs
    failed = [
        f"{target}/{family}: a step in {c['input']} moves the output the wrong way"
        for target, fams in a.get("sanity", {}).items()
        for family, checks in fams.items()
        for c in checks
        if not c.get("passed", True)
    ]
    return {
        "path": _rel(path, w),
        "id": _model_id(path),
        "train": list(a.get("train", [])),
        "families": list(a.get("families", [])),
        "inputs": a.get("inputs", {}),
        "score_policy": a.get("score_policy"),
        "scores": a.get("scores", {}),
        "sanity_failed": failed,
    }


def _greybox(w: Path, path: Path, head) -> dict[str, Any]:
    a = head.attrs
    est = a["estimation"]
    reasons = est.get("info", {}).get("identifiable", {})
    estimates = {}
    for name in est["names"]:
        e = est["estimates"][name]
        v, se = e["value"], e["std_error"]
        rel = abs(se / v) if se is not None and v else None
        estimates[name] = {**e, "relative_std_error": rel, "note": _note(reasons.get(name), rel)}
    return {
        "path": _rel(path, w),
        "id": _model_id(path),
        "train": list(a.get("train", [])),
        "method": a.get("method", "simulation"),
        "td_model": a.get("td_model", {}).get("family"),
        "tl": a.get("T_L"),
        "free": list(a.get("free", [])),
        "estimates": estimates,
        "effects": [e.get("name") for e in a.get("effects", [])],
        "effect_values": {e.get("name"): e.get("values") for e in a.get("effects", [])},
        "success": est.get("success"),
        "iterations": est.get("n_iterations"),
        "fit_on_training": {k: v.get("fit_percent") for k, v in est.get("fit", {}).items()},
        "warnings": list(est.get("warnings", [])),
        "correlated": _correlated(est["names"], est.get("correlation")),
        "sigma_note": SIGMA_NOTE,
    }


def _correlated(names: Sequence[str], correlation) -> list[dict[str, Any]]:
    """The pairs of estimates whose correlation exceeds :data:`CORRELATED` in magnitude."""
    if correlation is None:
        return []
    r = np.asarray(correlation, dtype=float)
    if r.shape != (len(names), len(names)):
        return []
    return [
        {"pair": [names[i], names[j]], "r": float(r[i, j])}
        for i in range(len(names))
        for j in range(i + 1, len(names))
        if np.isfinite(r[i, j]) and abs(r[i, j]) > CORRELATED
    ]


def _note(reason: str | None, rel: float | None) -> str:
    """An estimate's identifiability note: the estimator's reason, else a weak one."""
    if reason:
        return f"not identifiable: {reason}"
    if rel is None:
        return "no standard error"
    if rel > WEAK:
        return f"weakly determined (σ above {WEAK:.0%} of the value)"
    return ""


def _validate(w: Path, path: Path, head) -> dict[str, Any]:
    a = head.attrs
    return {
        "path": _rel(path, w),
        "train": path.parent.name.split("+"),
        "initial_state": a.get("initial_state"),
        "scores": a.get("scores", {}),
        "prediction": a.get("prediction"),
        "horizon_labels": a.get("horizon_labels", []),
    }


def _discover(w: Path, path: Path, head) -> dict[str, Any]:
    a = head.attrs
    return {
        "path": _rel(path, w),
        "train": a.get("train", []),
        "held_out": a.get("held_out", []),
        "accepted": a.get("accepted", []),
        "effects": a.get("effects", []),
        "effect_values": a.get("effect_values", {}),
        "fit_before": a.get("fit_before", {}),
        "fit_after": a.get("fit_after", {}),
        "candidates": [
            {k: c.get(k) for k in ("name", "round", "accepted", "score", "reason", "params")}
            for c in a.get("candidates", [])
        ],
        "notes": a.get("notes", []),
    }


def _apply(w: Path, path: Path, head) -> dict[str, Any]:
    a = head.attrs
    return {
        "path": _rel(path, w),
        "run": a.get("run"),
        "model": a.get("model", {}),
        "scores": a.get("scores", {}),
    }


def _provenance(w: Path, path: Path, head) -> dict[str, Any]:
    h = head.header
    return {
        "path": _rel(path, w),
        "schema": head.schema,
        "hstid_version": h.get("hstid_version"),
        "created_utc": h.get("created_utc"),
        "command": h.get("command"),
        "config_hash": (h.get("config_hash") or "")[:12],
        "parents": [p.path for p in head.parents],
    }


def validation_traces(workdir: str | Path, validate_path: str) -> dict[str, dict[str, Any]]:
    """Per run of a ``validate.h5`` (``validate_path`` relative to ``workdir``): ``t`` [s] and
    the ``measured`` and ``simulated`` p [Pa], n_p, n_m [rad/s], the measured from the run's
    ``torque.h5`` (p = Δp + p_return, as the validation scored it); runs without a torque
    artifact of the same length are left out."""
    w = Path(workdir)
    art = read_artifact(w / validate_path, "validate")
    out = {}
    for run in art.attrs.get("scores", {}):
        torque = w / run / "torque.h5"
        if f"{run}/t" not in art.datasets or not torque.exists():
            continue
        tq = read_artifact(torque, "torque").datasets
        t = np.asarray(art[f"{run}/t"])
        if len(tq["t"]) != len(t):
            continue
        out[run] = {
            "t": t,
            "measured": {
                "p": tq["dp"] + tq["p_return"],
                "n_p": tq["omega_p"],
                "n_m": tq["omega_m"],
            },
            "simulated": {
                "p": art[f"{run}/p"],
                "n_p": art[f"{run}/omega_p"],
                "n_m": art[f"{run}/omega_m"],
            },
        }
    return out


# ---- the document ------------------------------------------------------------------------


def report_blocks(summary: Mapping[str, Any], images: Sequence[tuple[str, str]]) -> list[Block]:
    """The report's blocks: title, runs, fits, complete models, validation, discovery,
    applied models, plots (``images``: (path relative to the report, caption)), provenance."""
    blocks = [
        Block("heading", f"hstid report: {summary['workdir']}", level=1),
        Block("text", f"Made by hstid {summary['hstid_version']} from the artifacts' records."),
    ]
    blocks += _runs_blocks(summary["runs"])
    for fit in summary["fits"]:
        blocks += _fit_blocks(fit)
    for g in summary["greybox"]:
        blocks += _greybox_blocks(g)
    for v in summary["validate"]:
        blocks += _validate_blocks(v)
    for d in summary["discover"]:
        blocks += _discover_blocks(d)
    if summary["apply"]:
        blocks += _apply_blocks(summary["apply"])
    if images:
        blocks.append(Block("heading", "Plots"))
        blocks += [Block("image", caption, path=path) for path, caption in images]
    blocks += _provenance_blocks(summary["artifacts"])
    return blocks


def _runs_blocks(runs: list[dict]) -> list[Block]:
    rows = [
        (
            r["run"],
            str(r["file"]),
            str(r["gear"]),
            _num(r["duration_s"], ".1f"),
            _num(r["torque_duration_s"], ".1f"),
            _num(r["fs_hz"], ".0f"),
            ", ".join(r["stages"]),
        )
        for r in runs
    ]
    headers = (
        "run",
        "file",
        "gear",
        "duration (s)",
        "after trim (s)",
        "logger rate (Hz)",
        "artifacts",
    )
    return [
        Block("heading", f"Runs ingested ({len(runs)})"),
        Block("table", headers=headers, rows=tuple(rows)),
    ]


def _fit_blocks(fit: dict) -> list[Block]:
    out = [
        Block("heading", f"Black-box fit {fit['path']} ({fit['id']})"),
        Block(
            "text",
            f"Trained on {', '.join(fit['train'])} (*); free-run fit % (RMSE N·m). "
            f"{fit['score_policy'] or ''}",
        ),
    ]
    for target, label in (("T_d", "Td"), ("T_L", "TL")):
        rows = []
        for run, by_target in fit["scores"].items():
            cells = [_fit_cell(by_target.get(target, {}).get(f)) for f in fit["families"]]
            rows.append((_marked(run, fit["train"]), *cells))
        inputs = ", ".join(fit["inputs"].get(target, []))
        out.append(Block("text", f"{label} from {inputs}:"))
        out.append(Block("table", headers=("run", *fit["families"]), rows=tuple(rows)))
    if fit["sanity_failed"]:
        out.append(Block("list", items=tuple(fit["sanity_failed"])))
    out.append(
        Block("text", f"Coefficients in SI: `hstid export {fit['path']} --format json|mat|csv`.")
    )
    return out


def _fit_cell(score: dict | None) -> str:
    if not score:
        return "—"
    if not score.get("stable", True) or score.get("fit_percent") is None:
        return "unstable"
    return f"{score['fit_percent']:.1f} ({score['rmse']:.0f})"


def _greybox_blocks(g: dict) -> list[Block]:
    rows = [
        (
            name,
            _num(e["value"], ".5g"),
            _num(e["std_error"], ".2g"),
            _num(None if e["relative_std_error"] is None else 100 * e["relative_std_error"], ".1f"),
            e["unit"],
            _num(e["initial"], ".5g"),
            e["note"],
        )
        for name, e in g["estimates"].items()
    ]
    status = "converged" if g["success"] else "stopped before convergence"
    out = [
        Block("heading", f"Complete model {g['path']} ({g['id']})"),
        Block(
            "text",
            f"Estimated by {g['method']} on {', '.join(g['train'])} ({g['iterations']} iterations, "
            f"{status}); Td model in the loop: {g['td_model']}; TL: {g['tl']}.",
        ),
        Block(
            "table",
            headers=("parameter", "estimate", "σ", "σ (%)", "unit", "start", "note"),
            rows=tuple(rows),
        ),
        Block("text", f"Note: {g['sigma_note']}."),
    ]
    if g["effects"]:
        effects = [f"{n}: {_values(v)}" for n, v in g["effect_values"].items()]
        out.append(Block("text", "Effects switched on ([greybox.effects]):"))
        out.append(Block("list", items=tuple(effects)))
    notes = [
        f"{a} and {b} correlated (r = {c['r']:.3f}): their split is weakly determined"
        for c in g["correlated"]
        for a, b in [c["pair"]]
    ]
    notes += [f"warning: {w}" for w in g["warnings"]]
    if notes:
        out.append(Block("text", "Identifiability:"))
        out.append(Block("list", items=tuple(notes)))
    out.append(Block("text", f"Parameters, tables and status in SI: `hstid export {g['path']}`."))
    return out


def _validate_blocks(v: dict) -> list[Block]:
    rows = []
    for run, s in v["scores"].items():
        label = _marked(run, v["train"])
        if not s.get("stable", True):
            rows.append((label, "unstable", "unstable", "unstable", "—"))
            continue
        cells = [
            f"{_num(s.get(k), '.1f')} ({_num(s.get('rmse', {}).get(f'{k}_{u}'), '.1f')} {u})"
            for k, _, u in _SIGNALS
        ]
        rows.append((label, *cells, _num(s.get("T_d_model_fit_percent"), ".1f")))
    out = [
        Block("heading", f"Validation {v['path']}"),
        Block(
            "text",
            f"Free-run fit % (RMSE) of the complete model, trained on {', '.join(v['train'])} "
            f"(*); {v['initial_state']}.",
        ),
        Block("table", headers=("run", "p", "n_p", "n_m", "Td model"), rows=tuple(rows)),
    ]
    if v["prediction"]:
        labels = v["horizon_labels"] or sorted(next(iter(v["prediction"].values()), {}))
        rows = [
            (_marked(run, v["train"]), *(_prediction_cell(by.get(h, {})) for h in labels))
            for run, by in v["prediction"].items()
        ]
        out.append(
            Block("text", "k-step prediction from the observer: p fit % (model / persistence):")
        )
        out.append(Block("table", headers=("run", *(f"{h} s" for h in labels)), rows=tuple(rows)))
    return out


def _discover_blocks(d: dict) -> list[Block]:
    before, after = d["fit_before"], d["fit_after"]
    gap = [f"{k}: {_num(before.get(k), '.1f')} % → {_num(after.get(k), '.1f')} %" for k in before]
    rows = [
        (
            str(c["name"]),
            str(c["round"]),
            "yes" if c["accepted"] else "no",
            _num(c["score"], ".3g"),
            str(c["reason"] or ""),
        )
        for c in d["candidates"]
    ]
    accepted = ", ".join(d["accepted"]) or "none"
    out = [
        Block("heading", f"Discovery {d['path']}"),
        Block(
            "text",
            f"Trained on {', '.join(d['train'])}, held out {', '.join(d['held_out'])}; accepted: {accepted}. "
            "Median held-out free-run fit, nominal → final model:",
        ),
        Block("list", items=tuple(gap)),
        Block(
            "table", headers=("candidate", "round", "accepted", "score", "reason"), rows=tuple(rows)
        ),
    ]
    if d["effect_values"]:
        out.append(
            Block("list", items=tuple(f"{n}: {_values(v)}" for n, v in d["effect_values"].items()))
        )
    return out


def _apply_blocks(applied: list[dict]) -> list[Block]:
    rows = []
    for a in applied:
        m = a["model"]
        rows.append(
            (
                a["run"],
                f"{m.get('id')} ({m.get('kind')})",
                ", ".join(m.get("trained_on", [])),
                _applied_scores(a["scores"]),
            )
        )
    return [
        Block("heading", "Saved models applied to runs"),
        Block("table", headers=("run", "model", "trained on", "free-run fit %"), rows=tuple(rows)),
    ]


def _applied_scores(scores: dict) -> str:
    if "p" in scores:
        return ", ".join(f"{k} {_num(scores.get(k), '.1f')}" for k, _, _ in _SIGNALS)
    return "; ".join(
        f"{target} {family} {_num(s.get('fit_percent'), '.1f')}"
        for target, fams in scores.items()
        for family, s in fams.items()
    )


def _provenance_blocks(artifacts: list[dict]) -> list[Block]:
    rows = [
        (
            a["path"],
            a["schema"],
            str(a["hstid_version"]),
            str(a["created_utc"]),
            a["config_hash"],
            ", ".join(a["parents"]),
            str(a["command"]),
        )
        for a in artifacts
    ]
    headers = ("artifact", "schema", "hstid", "created (UTC)", "config", "parents", "command")
    return [Block("heading", "Provenance"), Block("table", headers=headers, rows=tuple(rows))]


def _prediction_cell(scores: Mapping[str, Any]) -> str:
    """``model / persistence`` p fit % at one horizon."""
    return f"{_num(scores.get('p'), '.1f')} / {_num(scores.get('persistence'), '.1f')}"


def _marked(run: str, train: Sequence[str]) -> str:
    """The run's name, `` *`` if a model was trained on it."""
    return run + (" *" if run in train else "")


def _values(values: Mapping[str, Any] | None) -> str:
    return ", ".join(f"{k} = {_num(v, '.6g')}" for k, v in (values or {}).items())


def _num(x: Any, spec: str) -> str:
    """``x`` formatted by ``spec``; "—" for a missing or non-finite number."""
    if x is None or not isinstance(x, (int, float)) or not np.isfinite(x):
        return "—"
    return format(x, spec)


# ---- rendering ---------------------------------------------------------------------------


def to_markdown(blocks: Iterable[Block]) -> str:
    """The blocks as GitHub-flavoured Markdown (pipe tables, images by relative path)."""
    parts = []
    for b in blocks:
        if b.kind == "heading":
            parts.append(f"{'#' * b.level} {b.text}")
        elif b.kind == "text":
            parts.append(b.text)
        elif b.kind == "list":
            parts.append("\n".join(f"- {item}" for item in b.items))
        elif b.kind == "table":
            parts.append(_markdown_table(b.headers, b.rows))
        elif b.kind == "image":
            parts.append(f"![{b.text}]({b.path})\n\n*{b.text}*")
    return "\n\n".join(parts) + "\n"


def _markdown_table(headers: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    def line(cells):
        return (
            "| " + " | ".join(str(c).replace("|", "\\|").replace("\n", " ") for c in cells) + " |"
        )

    return "\n".join(
        [line(headers), "|" + "|".join("---" for _ in headers) + "|", *map(line, rows)]
    )


_STYLE = (
    "body{font-family:sans-serif;max-width:72em;margin:2em auto;padding:0 1em}"
    "table{border-collapse:collapse;margin:1em 0}td,th{border:1px solid #ccc;padding:.2em .5em;"
    "text-align:right}td:first-child,th:first-child{text-align:left}img{max-width:100%}"
    "code{background:#f4f4f4}"
)


def to_html(blocks: Iterable[Block], title: str) -> str:
    """The blocks as one HTML page (inline style, images by relative path)."""
    body = []
    for b in blocks:
        if b.kind == "heading":
            body.append(f"<h{b.level}>{html.escape(b.text)}</h{b.level}>")
        elif b.kind == "text":
            body.append(f"<p>{_inline(b.text)}</p>")
        elif b.kind == "list":
            body.append("<ul>" + "".join(f"<li>{_inline(i)}</li>" for i in b.items) + "</ul>")
        elif b.kind == "table":
            head = "".join(f"<th>{html.escape(h)}</th>" for h in b.headers)
            rows = "".join(
                "<tr>" + "".join(f"<td>{html.escape(str(c))}</td>" for c in r) + "</tr>"
                for r in b.rows
            )
            body.append(f"<table><thead><tr>{head}</tr></thead><tbody>{rows}</tbody></table>")
        elif b.kind == "image":
            src, cap = html.escape(b.path, quote=True), html.escape(b.text)
            body.append(
                f'<figure><img src="{src}" alt="{cap}"><figcaption>{cap}</figcaption></figure>'
            )
    return (
        f'<!DOCTYPE html>\n<html><head><meta charset="utf-8"><title>{html.escape(title)}</title>'
        f"<style>{_STYLE}</style></head><body>\n" + "\n".join(body) + "\n</body></html>\n"
    )


def _inline(text: str) -> str:
    """Text with its Markdown code spans (`` `...` ``) as ``<code>``, the rest escaped."""
    parts = text.split("`")
    return "".join(
        html.escape(p) if i % 2 == 0 else f"<code>{html.escape(p)}</code>"
        for i, p in enumerate(parts)
    )


def relative_link(target: Path, report_dir: Path) -> str:
    """The path of ``target`` as seen from ``report_dir`` (a link in the report)."""
    return Path(os.path.relpath(target, report_dir)).as_posix()
