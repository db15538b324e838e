"""``hstid validate``: the complete model of §6.5, estimated and scored on every run.

``hstid validate FILE... --train run_09 [--workdir W] [--scheduler S] [--horizon S[,S...]]
[--json FILE] [--plots DIR] [--matrix]`` estimates on the training run(s) (as ``hstid greybox``, reusing an
up-to-date ``W/<train>/greybox.h5``; ``--force`` estimates), free-run simulates every run and
prints a runs × signals table of fit % (p, ωp, ωm) with RMSE in bar and rpm beside each; then
the k-step prediction scores of the observer with the model's parameters (as ``hstid predict``
with every sensor), p fit % of the model beside persistence at each horizon.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import numpy as np
import typer
from rich.table import Table

from ..complete.model import INITIAL_STATE_POLICY, estimate_complete_model, validate_runs
from ..plots import complete_model_figure
from ..stages.common import run_artifact_path
from ..stages.observe import observer_effects_problem
from ..stages.pipeline import chain_runs
from ..stages.predict import DEFAULT_HORIZONS, check_horizons, horizon_samples
from ..stages.scheduler import parse_scheduler
from ..stages.validate import validate_complete_model
from ._common import (
    check_outputs,
    command_line,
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
    GreyboxForce,
    GreyboxMethod,
    HeaderRow,
    RawFiles,
    SchedulerOption,
    Separator,
    Train,
    UnitRows,
    Workdir,
)
from ._runs import prepare_torque_runs
from .greybox import (
    REUSE,
    check_greybox_options,
    estimate_into,
    print_estimates,
)

__all__ = ["validate"]


def validate(
    files: RawFiles,
    train: Train = None,
    workdir: Workdir = WORKDIR,
    config: Config = None,
    horizon: Annotated[
        str,
        typer.Option(
            "--horizon",
            metavar="S[,S...]",
            help="Prediction horizons in seconds, comma-separated: the observer with the model's parameters "
            "and every sensor predicts p over each, scored as hstid predict does (not with --matrix).",
        ),
    ] = DEFAULT_HORIZONS,
    json_file: Annotated[
        Optional[Path],
        typer.Option(
            "--json",
            metavar="FILE",
            help="Write {horizons_s, RUN: {p, n_p, n_m, rmse, ..., prediction: {<h>: {p, persistence, "
            "blackbox, peak_rmse_bar, ...}}, greybox_skipped}} to FILE (greybox_skipped: true when "
            "the model was read from an up-to-date greybox.h5); '-': stdout.",
        ),
    ] = None,
    plots: Annotated[
        Optional[Path],
        typer.Option(
            "--plots",
            metavar="DIR",
            help="Folder for the PNG plots (Figure 6.19 per run); default: W/<train>/plots.",
        ),
    ] = None,
    matrix: Annotated[
        bool,
        typer.Option(
            "--matrix",
            help="Also train on every run and score on every run (free-run p fit %, no prediction); "
            "these models are estimated again on every call and not stored.",
        ),
    ] = False,
    force: GreyboxForce = False,
    method: GreyboxMethod = "simulation",
    no_wait: NoWait = False,
    separator: Separator = None,
    decimal: Decimal = None,
    header_row: HeaderRow = None,
    unit_rows: UnitRows = None,
    scheduler: SchedulerOption = "serial",
) -> None:
    """Estimate the complete model on the training run(s), free-run simulate and k-step predict every run.

    {reuse} The runs are simulated, observed and predicted on every call.

    With --scheduler processes[:N] or a Dask scheduler's address, each file's ingest, filter
    and torques are a task of their own; the model is estimated and scored here.
    """
    check_outputs(folders=[workdir, plots], files=[json_file])
    where = parse_scheduler(scheduler)
    horizons = check_horizons(horizon)
    layout = dict(separator=separator, decimal=decimal, header_row=header_row, unit_rows=unit_rows)
    cfg, train_names = check_greybox_options(files, workdir, config, train, method, layout)
    with writing_into(workdir, no_wait):
        chains, runs = prepare_torque_runs(files, workdir, cfg, force, where)
        torque_paths = {c[2].run: c[2].path for c in chains}
        ingested = chain_runs(chains, "ingest")
        trained = train_names or list(cfg.greybox.train)
        horizon_samples(horizons, 1.0 / runs[trained[0]].fs)  # refused before the estimation
        model, folder = estimate_into(
            runs, cfg, train_names, torque_paths, workdir, force, method, ingested
        )
        skipped = observer_effects_problem(cfg)
        ingest_paths = [] if skipped else [run_artifact_path(workdir, r, "ingest") for r in runs]
        with progress(len(runs), "observer and k-step predictions") as advance:
            results, predictions, validated = validate_complete_model(
                model,
                runs,
                cfg,
                folder / "validate.h5",
                parents=[folder / "greybox.h5", *torque_paths.values(), *ingest_paths],
                command=command_line(),
                ingested=ingested,
                horizons=horizons,
                on_prediction=lambda _r: advance(),
            )
        _print_scores(model, results)
        if predictions is not None:
            _print_predictions(model, predictions)
            for what, why in predictions.skipped.items():
                stderr().print(f"prediction: {what} skipped: {why}", markup=False)
        else:
            stderr().print(f"prediction: skipped: {skipped}", markup=False)
        plot_dir = plots or folder / "plots"
        shown = [_figure(plot_dir, v, model) for v in results]
        if json_file is not None:
            write_json(json_file, _report(model, results, predictions, horizons))
        if matrix:
            _matrix(runs, cfg, plot_dir)
        reused = " (up to date, reused)" if model.skipped else ""
        stderr().print(
            f"artifacts: {folder / 'greybox.h5'}{reused}, {validated}; "
            f"plots: {plot_dir} ({len(shown)} PNG)"
        )


validate.__doc__ = validate.__doc__.format(reuse=REUSE)


def _print_scores(model, results) -> None:
    print_estimates(model)
    table = Table(
        title=f"complete model, trained on {', '.join(model.train)} (*): free-run fit % (RMSE)"
    )
    for col in ("run", "p", "n_p", "n_m", f"Td model ({model.td_family})"):
        table.add_column(col, justify="right")
    for v in results:

        def cell(k, unit):
            return f"{v.fit_percent[k]:.1f} ({v.rmse[k]:.1f} {unit})" if v.stable else "unstable"

        td = "—" if v.td_fit_percent is None else f"{v.td_fit_percent:.1f}"
        table.add_row(
            v.run + (" *" if v.run in model.train else ""),
            cell("p", "bar"),
            cell("n_p", "rpm"),
            cell("n_m", "rpm"),
            td,
        )
    held = [v for v in results if v.run not in model.train and v.stable]
    if held:
        med = {k: np.median([v.fit_percent[k] for v in held]) for k in ("p", "n_p", "n_m")}
        err = {k: np.median([v.rmse[k] for v in held]) for k in ("p", "n_p", "n_m")}
        table.add_row(
            "median (held out)",
            f"{med['p']:.1f} ({err['p']:.1f} bar)",
            f"{med['n_p']:.1f} ({err['n_p']:.1f} rpm)",
            f"{med['n_m']:.1f} ({err['n_m']:.1f} rpm)",
            "",
        )
    out = stdout()
    print_table(table, out)
    out.print(f"initial state: {INITIAL_STATE_POLICY}")


def _report(model, results, predictions, horizons) -> dict:
    """The JSON: ``horizons_s``, and per run the free-run scores, the prediction scores by
    horizon (None where the observer cannot run) and ``greybox_skipped``."""
    scores = predictions.scores() if predictions is not None else {}
    report: dict = {"horizons_s": [h for _, h in horizons]}
    for v in results:
        report[v.run] = {
            **v.to_dict(),
            "prediction": scores.get(v.run),
            "greybox_skipped": model.skipped,
        }
    return report


def _print_predictions(model, predictions) -> None:
    labels = [label for label, _ in predictions.horizons]
    table = Table(
        title="k-step prediction from the observer, every sensor: p fit % (model / persistence)"
    )
    table.add_column("run", justify="right")
    for label in labels:
        table.add_column(f"{label} s", justify="right")

    def num(v):
        return "—" if v is None else f"{v:.1f}"

    for pr in predictions.runs:
        cells = [f"{num(pr.scores[h]['p'])} / {num(pr.scores[h]['persistence'])}" for h in labels]
        table.add_row(pr.run + (" *" if pr.run in model.train else ""), *cells)
    held = [pr for pr in predictions.runs if pr.run not in model.train]
    if held:

        def median(h, key):
            vals = [pr.scores[h][key] for pr in held if pr.scores[h][key] is not None]
            return float(np.median(vals)) if vals else None

        cells = [f"{num(median(h, 'p'))} / {num(median(h, 'persistence'))}" for h in labels]
        table.add_row("median (held out)", *cells)
    print_table(table)


def _figure(folder: Path, v, model) -> Path:
    scores = {
        k: (f"{v.fit_percent[k]:.1f} %" if v.stable else "unstable") for k in ("p", "n_p", "n_m")
    }
    return complete_model_figure(
        folder / f"complete_{v.run}.png",
        v.t,
        v.measured,
        v.simulated,
        scores=scores,
        title=f"complete model on {v.run}, estimated on {', '.join(model.train)} (cf. thesis Figure 6.19)",
    )


def _matrix(runs, cfg, folder: Path) -> None:
    names = list(runs)
    table = Table(title="cross-run matrix: pressure fit % (rows: trained on, columns: scored on)")
    table.add_column("train \\ score")
    for n in names:
        table.add_column(n[-2:], justify="right")
    matrix = {}
    with progress(len(names), "cross-run matrix") as advance:
        for i in names:
            model = estimate_complete_model(runs, cfg, train=[i])
            row = {v.run: v.to_dict()["p"] for v in validate_runs(model, runs)}
            matrix[i] = row
            table.add_row(i, *("—" if row[j] is None else f"{row[j]:.0f}" for j in names))
            advance()
    print_table(table)
    folder.mkdir(parents=True, exist_ok=True)
    write_json(folder / "matrix.json", matrix)
