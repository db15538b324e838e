"""``hstid predict``: the complete model's k-step pressure prediction from the observer (§7.2, §8).

``hstid predict FILE... --train NAME[,NAME] --workdir W --horizon S[,S...] [--scheduler S]
[--measure p,n_p,n_m | n_p,n_m] [--json F] [--plots DIR]`` runs the observer stage as ``hstid observe`` does (writing
``W/<run>/observe.h5``), runs the model forward from the filtered state at every instant over
each horizon, scores it like MATLAB's ``predict(sys, data, k)`` beside persistence and a direct
k-step ARX predictor (:mod:`hstid.complete.predict`), and writes ``W/<run>/predict.h5``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer
from rich.table import Table

from ..plots import measured_vs_simulated
from ..stages.predict import check_horizons, predict_files
from ._common import (
    check_outputs,
    command_line,
    print_table,
    progress,
    stderr,
    write_json,
)
from ._lock import NoWait, writing_into
from ._options import (
    WORKDIR,
    Config,
    Decimal,
    GreyboxForce,
    HeaderRow,
    Nominal,
    ObservedFiles,
    ObserverMethod,
    SchedulerOption,
    Separator,
    UnitRows,
    Workdir,
)
from ..stages.scheduler import parse_scheduler
from .observe import check_observer_options

__all__ = ["predict"]


def predict(
    files: ObservedFiles,
    horizon: Annotated[
        str,
        typer.Option(
            "--horizon",
            metavar="S[,S...]",
            help="Prediction horizons in seconds, comma-separated (e.g. 0.1,0.5,1.0).",
            show_default=False,
        ),
    ],
    train: Annotated[
        Optional[str],
        typer.Option(
            "--train",
            metavar="NAME[,NAME...]",
            help="Training run(s), comma-separated: the grey-box estimate, the torques' means and the ARX baseline; "
            "default: [greybox] train.",
        ),
    ] = None,
    workdir: Workdir = WORKDIR,
    measure: Annotated[
        str,
        typer.Option(
            "--measure",
            metavar="SIGNAL[,SIGNAL...]",
            help="Sensors the observer sees: p,n_p,n_m or n_p,n_m (the baselines always read p).",
        ),
    ] = "p,n_p,n_m",
    config: Config = None,
    nominal: Nominal = False,
    json_file: Annotated[
        Optional[Path],
        typer.Option(
            "--json",
            metavar="FILE",
            help="Write {horizons_s, runs: {RUN: {<h>: {p, persistence, blackbox, peak_rmse_bar, "
            "...}}}} to FILE ('-': stdout).",
        ),
    ] = None,
    plots: Annotated[
        Optional[Path],
        typer.Option(
            "--plots",
            metavar="DIR",
            help="Folder for the PNG plots (measured and predicted p at the longest horizon, per run).",
        ),
    ] = None,
    force: GreyboxForce = False,
    method: ObserverMethod = "simulation",
    no_wait: NoWait = False,
    separator: Separator = None,
    decimal: Decimal = None,
    header_row: HeaderRow = None,
    unit_rows: UnitRows = None,
    scheduler: SchedulerOption = "serial",
) -> None:
    """Predict the pressure over each horizon from the observer's state, beside persistence and an ARX predictor.

    With --scheduler processes[:N] or a Dask scheduler's address, each file's ingest, filter
    and torques are a task of their own; the estimate, the filter and the predictions run here.
    """
    check_outputs(folders=[workdir, plots], files=[json_file])
    where = parse_scheduler(scheduler)
    horizons = check_horizons(horizon)
    layout = dict(separator=separator, decimal=decimal, header_row=header_row, unit_rows=unit_rows)
    cfg, train_names, sensors = check_observer_options(
        files, workdir, config, train, measure, method, layout
    )
    # One bar: the runs prepared, the grey-box iterations, the runs observed, the runs predicted.
    with (
        writing_into(workdir, no_wait),
        progress(
            3 * len(files) + cfg.greybox.max_evaluations,
            "ingest, filter, torques; grey-box estimation; observer; predictions",
        ) as advance,
    ):
        results, paths, gb, blackboxes = predict_files(
            files,
            workdir,
            cfg,
            horizons=horizons,
            train=train_names,
            nominal=nominal,
            measure=sensors,
            force=force,
            command=command_line(),
            on_prepared=lambda _r: advance(),
            on_greybox=lambda *_: advance(),
            on_observed=lambda _r: advance(),
            on_run=lambda _r: advance(),
            method=method,
            scheduler=where,
        )
    _print_scores(results, sensors)
    if json_file is not None:
        labels = [label for label, _ in horizons]
        write_json(
            json_file,
            {
                "horizons_s": [h for _, h in horizons],
                "measure": sensors,
                "train": train_names or list(cfg.greybox.train),
                "parameters": "nominal" if gb is None else str(gb),
                "blackbox": {label: b.describe() for label, b in zip(labels, blackboxes)},
                "runs": {pr.run: pr.scores for pr in results},
            },
        )
    shown = [_figure(plots, pr) for pr in results] if plots is not None else []
    where = f"; plots: {plots} ({len(shown)} PNG)" if plots is not None else ""
    stderr().print(f"prediction artifacts: {', '.join(str(p) for p in paths)}{where}")


def _print_scores(results, measured) -> None:
    table = Table(
        title=f"k-step prediction from the observer measuring {', '.join(measured)}: p fit % "
        "(model / persistence / ARX) and at the peaks"
    )
    for col in (
        "run",
        "horizon [s]",
        "model",
        "persistence",
        "ARX",
        "peak RMSE model [bar]",
        "persistence",
        "ARX",
        "ωp fit %",
        "ωm fit %",
    ):
        table.add_column(col, justify="right")

    def num(v, fmt=".1f"):
        return "—" if v is None else format(v, fmt)

    for pr in results:
        for label in pr.labels:
            s = pr.scores[label]
            table.add_row(
                pr.run,
                label,
                num(s["p"]),
                num(s["persistence"]),
                num(s["blackbox"]),
                num(s["peak_rmse_bar"], ".2f"),
                num(s["peak_rmse_bar_persistence"], ".2f"),
                num(s["peak_rmse_bar_blackbox"], ".2f"),
                num(s["omega_p"]),
                num(s["omega_m"]),
            )
    print_table(table)


def _figure(folder: Path, pr) -> Path:
    i = max(range(len(pr.labels)), key=lambda j: pr.horizons_s[j])
    label, s = pr.labels[i], pr.scores[pr.labels[i]]
    return measured_vs_simulated(
        folder / f"predict_{pr.run}.png",
        pr.t,
        pr.p_measured,
        {
            f"model (fit {s['p']} %)": pr.predictions[i, :, 2],
            f"persistence (fit {s['persistence']} %)": pr.persistence[i],
            f"ARX (fit {s['blackbox']} %)": pr.blackbox[i],
        },
        title=f"pressure predicted {label} s ahead on {pr.run}",
        ylabel="pressure p",
        si_unit="Pa",
    )
