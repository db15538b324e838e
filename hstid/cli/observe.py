"""``hstid observe``: the ground-torque observer on every run (thesis §3.7, §6.4, §8).

``hstid observe FILE... --train NAME[,NAME] --workdir W [--scheduler S]
[--measure p,n_p,n_m | n_p,n_m] [--json F] [--plots DIR]`` prepares the runs (ingest, filter,
torque), estimates the complete model on the training run(s) (or reuses an up-to-date
``W/<train>/greybox.h5``), filters and smooths every run with the observer and writes
``W/<run>/observe.h5``. ``--measure n_p,n_m`` is a virtual pressure sensor: the filter never
sees p.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer
from rich.table import Table

from ..plots import observer_figure
from ..stages.observe import check_measure, check_observer_effects, observe_files
from ._common import (
    check_outputs,
    command_line,
    load_user_config,
    print_table,
    progress,
    split_names,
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
from .greybox import check_greybox_before_work, check_method

__all__ = ["observe", "check_observer_options"]


def check_observer_options(files, workdir, config, train, measure, method, layout=None):
    """Check ``--method``, ``--measure`` and ``--train``, read the config, refuse effects the
    observer cannot carry and, before anything is written, what
    :func:`~hstid.cli.greybox.check_greybox_before_work` refuses; the config, the training runs
    given (None for the config's) and the sensors measured."""
    check_method(method)
    sensors = list(check_measure(split_names(measure, "a sensor would count double") or []))
    train_names = split_names(train)
    cfg = load_user_config(config, **(layout or {}))
    check_method(method, cfg)
    check_observer_effects(cfg)
    check_greybox_before_work(files, workdir, cfg, train_names)
    return cfg, train_names, sensors


def observe(
    files: ObservedFiles,
    train: Annotated[
        Optional[str],
        typer.Option(
            "--train",
            metavar="NAME[,NAME...]",
            help="Training run(s), comma-separated: the grey-box estimate and the torques' means; "
            "default: [greybox] train.",
        ),
    ] = None,
    workdir: Workdir = WORKDIR,
    measure: Annotated[
        str,
        typer.Option(
            "--measure",
            metavar="SIGNAL[,SIGNAL...]",
            help="Sensors the filter sees: p,n_p,n_m or n_p,n_m (a virtual pressure sensor).",
        ),
    ] = "p,n_p,n_m",
    config: Config = None,
    nominal: Nominal = False,
    json_file: Annotated[
        Optional[Path],
        typer.Option(
            "--json",
            metavar="FILE",
            help="Write {measure, runs: {RUN: {p, p_rmse_bar, p_coverage_2sigma, T_L, p_mode, "
            "T_L_reference, ...}}} to FILE ('-': stdout).",
        ),
    ] = None,
    plots: Annotated[
        Optional[Path],
        typer.Option(
            "--plots",
            metavar="DIR",
            help="Folder for the PNG plots (p and TL with their 2σ bands, per run).",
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
    """Estimate the ground torque TL, the engine torque and the pressure online (a Kalman filter on the HST model).

    With --scheduler processes[:N] or a Dask scheduler's address, each file's ingest, filter
    and torques are a task of their own; the estimate and the filter run here.
    """
    check_outputs(folders=[workdir, plots], files=[json_file])
    where = parse_scheduler(scheduler)
    layout = dict(separator=separator, decimal=decimal, header_row=header_row, unit_rows=unit_rows)
    cfg, train_names, sensors = check_observer_options(
        files, workdir, config, train, measure, method, layout
    )
    # One bar (rich shows one live display at a time): the runs prepared, the grey-box iterations, the runs observed.
    with (
        writing_into(workdir, no_wait),
        progress(
            2 * len(files) + cfg.greybox.max_evaluations,
            "ingest, filter, torques; grey-box estimation; observer",
        ) as advance,
    ):
        results, paths, gb = observe_files(
            files,
            workdir,
            cfg,
            train=train_names,
            nominal=nominal,
            measure=sensors,
            force=force,
            command=command_line(),
            on_prepared=lambda _r: advance(),
            on_greybox=lambda *_: advance(),
            on_run=lambda _r: advance(),
            method=method,
            scheduler=where,
        )
    measured = list(results[0].result.measure) if results else sensors
    _print_scores(results, measured)
    if json_file is not None:
        write_json(
            json_file,
            {
                "measure": measured,
                "train": train_names or list(cfg.greybox.train),
                "parameters": "nominal" if gb is None else str(gb),
                "runs": {
                    ob.run: {**ob.scores, "observability": ob.observability.summary()["text"]}
                    for ob in results
                },
            },
        )
    shown = []
    if plots is not None:
        shown = [_figure(plots, ob) for ob in results]
    where = f"; plots: {plots} ({len(shown)} PNG)" if plots is not None else ""
    stderr().print(f"observer artifacts: {', '.join(str(p) for p in paths)}{where}")


def _print_scores(results, measured) -> None:
    p_mode = results[0].scores["p_mode"] if results else ""
    table = Table(
        title=f"ground-torque observer, measuring {', '.join(measured)}: p as {p_mode}, TL smoothed"
    )
    for col in (
        "run",
        "p fit %",
        "p RMSE [bar]",
        "p within 2σ",
        "p σ median [bar]",
        "TL fit %",
        "TL against",
    ):
        table.add_column(col, justify="right")

    def num(v, fmt):
        return "—" if v is None else format(v, fmt)

    for ob in results:
        s = ob.scores
        table.add_row(
            ob.run,
            num(s["p"], ".1f"),
            num(s["p_rmse_bar"], ".2f"),
            num(s["p_coverage_2sigma"], ".1%"),
            num(s["p_std_median_bar"], ".1f"),
            num(s["T_L"], ".1f"),
            s["T_L_reference"],
        )
    out = stdout()
    print_table(table, out)
    if results:
        out.print(results[0].observability.text())


def _figure(folder: Path, ob) -> Path:
    r = ob.result
    f = r.filtered
    seen = "p" in r.measure
    p_hat, p_std = (
        (f.x_pred[:, 2], r.std_pred[:, 2]) if seen else (f.x_filt[:, 2], r.std_filt[:, 2])
    )
    s = ob.scores
    return observer_figure(
        folder / f"observe_{ob.run}.png",
        ob.t,
        ob.p_measured,
        p_hat,
        p_std,
        ob.tl_reference,
        r.x_smooth[:, 3],
        r.std_smooth[:, 3],
        p_label=f"{s['p_mode']} (fit {s['p']} %, {s['p_coverage_2sigma']} within 2σ)",
        tl_label=f"smoothed (fit {s['T_L']} %)",
        reference_label=f"{s['T_L_reference']} TL",
        title=f"ground-torque observer on {ob.run}, measuring {', '.join(r.measure)}",
    )
