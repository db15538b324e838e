"""``hstid report [W] [--out DIR] [--json FILE]``.

A workdir summarised in one Markdown file and one HTML page (:mod:`hstid.stages.report`):
runs, scores, models, discovered effects, provenance, with the PNG plots the commands wrote
linked, and the complete model's plots of a validation that left none drawn beside.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from ..plots import complete_model_figure
from ..stages.report import (
    relative_link,
    report_blocks,
    summarise_workdir,
    to_html,
    to_markdown,
    validation_traces,
)
from ._common import check_outputs, detail, stderr, write_json, write_text
from ._options import WORKDIR, JsonOut

__all__ = ["report"]

_Workdir = Annotated[
    Path,
    typer.Argument(
        help="The workdir to summarise (the --workdir of the other commands); default: work.",
        show_default=False,
        metavar="W",
    ),
]

_Out = Annotated[
    Optional[Path],
    typer.Option(
        "--out",
        "-o",
        metavar="DIR",
        help="Folder of report.md, report.html and the plots drawn for them; default: W/report.",
        show_default=False,
    ),
]


def report(workdir: _Workdir = WORKDIR, out: _Out = None, json_file: JsonOut = None) -> None:
    """Summarise a workdir in one Markdown and HTML report: runs, scores, models, effects, provenance.

    The runs ingested (file, gear, duration), every fit's free-run scores per family and run,
    each complete model's estimates with σ and identifiability notes, the validate, discover
    and apply results, the PNG plots found in W (and a validation's plots drawn where none
    were), and every artifact's schema, version, time, command and config hash. --json writes
    the same summary as JSON.
    """
    folder = out or workdir / "report"
    check_outputs(folders=[folder], files=[json_file])
    summary = summarise_workdir(workdir)
    # The report's own plots (a report made before in W/report) are drawn again, not linked.
    summary["plots"] = [p for p in summary["plots"] if not _inside(workdir / p, folder)]
    drawn = _missing_validation_plots(workdir, summary, folder / "plots")
    images = [(relative_link(workdir / p, folder), p) for p in summary["plots"]]
    images += [(relative_link(p, folder), f"{p.name} (drawn for this report)") for p in drawn]
    blocks = report_blocks(summary, images)
    md, page = folder / "report.md", folder / "report.html"
    write_text(md, to_markdown(blocks))
    write_text(page, to_html(blocks, f"hstid report: {workdir}"))
    if json_file is not None:
        write_json(
            json_file,
            {
                **summary,
                "report": {
                    "markdown": str(md),
                    "html": str(page),
                    "drawn": [str(p) for p in drawn],
                },
            },
        )
    detail(f"report: {len(summary['artifacts'])} artifact(s) read, {len(drawn)} plot(s) drawn")
    stderr().print(f"report: {md}, {page} ({len(images)} plot(s))")


def _inside(path: Path, folder: Path) -> bool:
    """True if ``path`` lies in ``folder`` (a report's own plots are not found twice)."""
    return folder.resolve() in path.resolve().parents


def _missing_validation_plots(workdir: Path, summary: dict, folder: Path) -> list[Path]:
    """The complete model's plot (as hstid validate draws it) of every validated run whose
    ``complete_<run>.png`` is nowhere in the workdir, drawn into ``folder``."""
    have = {Path(p).name for p in summary["plots"]}
    drawn = []
    for v in summary["validate"]:
        missing = [r for r in v["scores"] if f"complete_{r}.png" not in have]
        if not missing:
            continue
        traces = validation_traces(workdir, v["path"])
        for run in missing:
            if run not in traces:
                continue
            s = v["scores"][run]
            scores = {
                k: (f"{s[k]:.1f} %" if s.get("stable") and s.get(k) is not None else "unstable")
                for k in ("p", "n_p", "n_m")
            }
            tr = traces[run]
            path = complete_model_figure(
                folder / f"complete_{run}.png",
                tr["t"],
                tr["measured"],
                tr["simulated"],
                scores=scores,
                title=f"complete model on {run}, estimated on {', '.join(v['train'])}",
            )
            drawn.append(path)
    return drawn
