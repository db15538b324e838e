"""``hstid apply MODEL.h5 FILE... [--workdir W] [--horizon S[,S...]] [--json F] [--plots DIR]``.

A saved model scored on new runs without retraining: the files go through ingest, filter and
the probable torques (artifacts reused when up to date), then a fit (``fit.h5`` of ``hstid
fit``) gets the scores ``fit`` gives, a complete model (``greybox.h5``) the free-run and k-step
prediction scores ``validate`` gives, each run's written to ``W/<run>/apply-<model id>.h5``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer
from rich.markup import escape
from rich.table import Table

from ..errors import InputError
from ..estimators.families import experiment_of
from ..plots import complete_model_figure, measured_vs_simulated
from ..stages.apply import (
    EVERY_RUN,
    AppliedRun,
    SavedModel,
    apply_artifact_name,
    apply_model,
    check_model_horizons,
    model_config_notes,
    read_model,
)
from ..stages.pipeline import chain_runs
from ..stages.predict import DEFAULT_HORIZONS, check_horizons
from ._checks import check_run_folders, run_sources
from ._common import (
    check_outputs,
    command_line,
    load_user_config,
    print_table,
    progress,
    stderr,
    stdout,
    write_json,
)
from ._lock import NoWait, writing_into
from ._options import (
    WORKDIR,
    Config,
    Decimal,
    HeaderRow,
    ModelFile,
    Separator,
    UnitRows,
    Workdir,
)
from ._runs import prepare_torque_runs

__all__ = ["apply"]

_Files = Annotated[
    Optional[list[Path]],
    typer.Argument(
        help="Raw run files to score the model on, anywhere.",
        show_default=False,
        metavar="FILE",
    ),
]

_JsonFile = Annotated[
    Optional[Path],
    typer.Option(
        "--json",
        metavar="FILE",
        help='Write {"model": {...}, "runs": {run: scores}} to FILE ("-": stdout).',
    ),
]

_Plots = Annotated[
    Optional[Path],
    typer.Option(
        "--plots",
        metavar="DIR",
        help="Folder for one PNG per run of measured against simulated (a fit: one per torque).",
    ),
]

_Horizon = Annotated[
    str,
    typer.Option(
        "--horizon",
        metavar="S[,S...]",
        help="Prediction horizons in seconds, comma-separated, of a complete model: the observer "
        "with its parameters and every sensor predicts p over each, scored as hstid validate does.",
    ),
]

_Force = Annotated[
    bool,
    typer.Option(
        "--force", help="Recompute the ingest, filter and torque artifacts even where up to date."
    ),
]

_LABEL = {"T_d": "Td", "T_L": "TL"}


def apply(
    model: ModelFile,
    files: _Files = None,
    workdir: Workdir = WORKDIR,
    config: Config = None,
    horizon: _Horizon = DEFAULT_HORIZONS,
    json_file: _JsonFile = None,
    plots: _Plots = None,
    force: _Force = False,
    no_wait: NoWait = False,
    separator: Separator = None,
    decimal: Decimal = None,
    header_row: HeaderRow = None,
    unit_rows: UnitRows = None,
) -> None:
    """Score a saved fit or grey-box model on new runs without retraining.

    A fit (fit.h5) gets on each run the scores hstid fit gives its runs, a complete model
    (greybox.h5) the free-run and k-step prediction scores of hstid validate (a greybox.h5
    written without its training runs' prediction basis: free-run only). Each run's scores and
    simulated signals go to W/<run>/apply-<id>.h5, <id> the first 12 hex digits of the model
    file's SHA-256: never over the model's own artifacts nor another model's results. The config must give the
    signals the model was made with: one whose [ingest] or [filter] settings differ is
    refused; differing torque sections are warned about.
    """
    if not files:
        raise InputError(
            f"no FILE given: hstid apply {model} FILE... scores the model on run files"
        )
    check_outputs(folders=[workdir, plots], files=[json_file])
    horizons = check_horizons(horizon)
    cfg = load_user_config(
        config, separator=separator, decimal=decimal, header_row=header_row, unit_rows=unit_rows
    )
    saved = read_model(model)
    check_model_horizons(saved, horizons)
    for note in model_config_notes(saved, cfg):
        stderr().print(f"[yellow]warning: {escape(note)}[/yellow]")
    sources = run_sources(files)
    check_run_folders(workdir, None if sources is None else list(sources))
    with writing_into(workdir, no_wait):
        chains, runs = prepare_torque_runs(files, workdir, cfg, force)
        torque_paths = {c[2].run: c[2].path for c in chains}
        complete = saved.complete is not None
        with progress(len(runs), f"apply {saved.id}") as advance:
            applied = apply_model(
                saved,
                runs,
                cfg,
                workdir,
                parents=torque_paths,
                command=command_line(),
                on_run=lambda _r: advance(),
                horizons=horizons if complete else None,
                ingested=_ingested(chains) if complete else None,
            )
    _print_scores(saved, applied)
    _print_skips(applied)
    shown = [p for a in applied for p in _plots(saved, a, runs[a.run], plots)] if plots else []
    if json_file is not None:
        data = {
            "model": saved.record(),
            **({"horizons_s": [h for _, h in horizons]} if complete else {}),
            "runs": {a.run: a.scores for a in applied},
            "artifacts": {a.run: str(a.path) for a in applied},
            "plots": [str(p) for p in shown],
        }
        write_json(json_file, data)
    err = stderr()
    err.print(f"artifacts: {workdir}/<run>/{apply_artifact_name(saved)} ({len(applied)} run(s))")
    if shown:
        err.print(f"plots: {plots} ({len(shown)} PNG)")


def _ingested(chains) -> dict:
    """Each run's ingest-stage run and artifact (the observer's speed readings), by name."""
    held = chain_runs(chains, "ingest")
    return {c[-1].run: (held[c[-1].run], c[0].path) for c in chains}


def _print_scores(model: SavedModel, applied: list[AppliedRun]) -> None:
    """The scores per run, tables that fit 80 columns."""
    out = stdout()
    out.print(f"{model.path.name} ({model.id}), trained on {', '.join(model.trained_on)} (*)")
    if model.fit is not None:
        for target, fams in model.fit.fitted.items():
            table = Table(title=f"{_LABEL[target]}: free-run fit % (RMSE N·m)")
            table.add_column("run")
            for family in fams:
                table.add_column(family, justify="right")
            for a in applied:
                cells = [_fit_cell(a.compared[target][f][0]) for f in fams]
                table.add_row(_run_label(a.run, model), *cells)
            print_table(table, out)
        out.print("initial state from the measurement (as hstid fit)")
        return
    table = Table(title="complete model: free-run fit % (RMSE)")
    for col in ("run", "p (bar)", "n_p (rpm)", "n_m (rpm)", f"Td {model.complete.td_family}"):
        table.add_column(col, justify="right")
    for a in applied:
        v = a.validation
        cells = [
            f"{v.fit_percent[k]:.1f} ({v.rmse[k]:.1f})" if v.stable else "unstable"
            for k in ("p", "n_p", "n_m")
        ]
        td = "—" if v.td_fit_percent is None else f"{v.td_fit_percent:.1f}"
        table.add_row(_run_label(a.run, model), *cells, td)
    print_table(table, out)
    out.print("initial state from the measurement at the first sample (as hstid validate)")
    _print_predictions(model, applied)


def _print_predictions(model: SavedModel, applied: list[AppliedRun]) -> None:
    """The k-step prediction scores per run and horizon (model / persistence / black box),
    where any run was predicted."""
    predicted = [a for a in applied if a.scores.get("prediction")]
    if not predicted:
        return
    labels = [label for label, _ in predicted[0].predictions.horizons]
    table = Table(title="k-step prediction, every sensor: p fit % (model / persistence / ARX)")
    table.add_column("run")
    for label in labels:
        table.add_column(f"{label} s", justify="right")

    def num(v) -> str:
        return "—" if v is None else f"{v:.1f}"

    for a in predicted:
        scores = a.scores["prediction"]
        cells = [
            " / ".join(num(scores[h][k]) for k in ("p", "persistence", "blackbox")) for h in labels
        ]
        table.add_row(_run_label(a.run, model), *cells)
    print_table(table, stdout())


def _print_skips(applied: list[AppliedRun]) -> None:
    """One line on stderr for each prediction skipped (once for what concerns every run)."""
    skipped: dict[str, str] = {}
    for a in applied:
        if a.predictions is not None:
            skipped.update(a.predictions.skipped)
    err = stderr()
    for what, why in skipped.items():
        where = "" if what == EVERY_RUN else f" {what}"
        err.print(f"prediction:{where} skipped: {why}", markup=False)


def _fit_cell(score) -> str:
    return f"{score.fit_percent:.1f} ({score.rmse:.0f})" if score.stable else "unstable"


def _run_label(run: str, model: SavedModel) -> str:
    """The run's name, ``*`` if the model was trained on it."""
    return run + (" *" if run in model.trained_on else "")


def _plots(model: SavedModel, a: AppliedRun, run, folder: Path) -> list[Path]:
    """Measured against simulated on one run: per torque for a fit (as hstid fit's plots),
    p, ωp, ωm for a complete model (as hstid validate's)."""
    stem = f"apply-{model.id}"
    trained = ", ".join(model.trained_on)
    if model.complete is not None:
        v = a.validation
        scores = {
            k: (f"{v.fit_percent[k]:.1f} %" if v.stable else "unstable")
            for k in ("p", "n_p", "n_m")
        }
        path = folder / f"{stem}_{a.run}.png"
        title = f"complete model {model.id} on {a.run}, estimated on {trained}"
        return [
            complete_model_figure(path, v.t, v.measured, v.simulated, scores=scores, title=title)
        ]
    paths = []
    for target, fams in a.compared.items():
        e = experiment_of(run, model.fit.inputs[target], target)
        sims = {
            f"{family} ({score.fit_percent:.1f} %)": c.y_hat
            for family, (score, c) in fams.items()
            if score.stable  # an unstable free run has nothing to show
        }
        paths.append(
            measured_vs_simulated(
                folder / f"{stem}_{target}_{a.run}.png",
                a.t,
                e.y,
                sims,
                title=f"{_LABEL[target]} on {a.run}, models {model.id} trained on {trained}",
                ylabel=_LABEL[target],
                si_unit="N*m",
                measured_label="probable (eq 6.3)" if target == "T_d" else "probable (eq 6.5)",
            )
        )
    return paths
