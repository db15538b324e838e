"""``hstid fit FILE... --workdir W [--train NAME] [--models ...] [--scheduler S] [--json FILE] [--plots DIR]``.

Raw run files -> ingest -> filter -> probable torques -> black-box models of Td and TL,
estimated on the training run(s) and scored on every run (thesis §6.3-6.4). The fit goes
to ``W/<train>/fit.h5`` for the config's ``[fit] models``, ``W/<train>/fit-<families>.h5``
for another ``--models`` set; an up-to-date fit is reused and said so.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer
from rich.table import Table

from ..errors import InputError
from ..plots import measured_vs_simulated
from ..estimators.families import experiment_of
from ..estimators.structure import StructureChoice
from ..stages.fit import (
    TARGETS,
    check_families,
    fit_artifact_name,
    fit_run_name,
    fit_torque_models,
)
from ..stages.scheduler import parse_scheduler
from ._checks import (
    check_run_folders,
    check_runs_named,
    check_training_columns_vary,
    check_training_signals_vary,
    check_writable_folder,
    run_sources,
)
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
from .iofit import selection_table
from ._runs import prepare_torque_runs
from ._options import (
    WORKDIR,
    Config,
    Decimal,
    HeaderRow,
    SchedulerOption,
    Separator,
    UnitRows,
    Workdir,
)

__all__ = ["fit"]

_LABEL = {"T_d": ("Td", "engine torque Td"), "T_L": ("TL", "ground torque TL")}


# The options of fit not shared with other commands (those are in ._options), one alias
# each, so that the command reads as its option table.
_Files = Annotated[
    list[Path],
    typer.Argument(
        help="Raw run files, anywhere (.csv, .csv.gz, .xlsx, .mat).",
        show_default=False,
        metavar="FILE",
    ),
]

_Train = Annotated[
    Optional[str],
    typer.Option(
        "--train",
        metavar="NAME[,NAME...]",
        help="Training run name(s), comma-separated; default: [fit] train (run_09).",
    ),
]

_Models = Annotated[
    Optional[str],
    typer.Option(
        "--models",
        metavar="FAMILY[,FAMILY...]",
        help=(
            "Model families, comma-separated: arx, armax, oe, narx, nn; default: [fit] models. "
            "Another set is stored beside that fit, as W/<train>/fit-<families>.h5 (e.g. fit-arx.h5)."
        ),
    ),
]

_JsonFile = Annotated[
    Optional[Path],
    typer.Option(
        "--json", metavar="FILE", help="Write the scores and models as JSON to FILE ('-': stdout)."
    ),
]

_Plots = Annotated[
    Optional[Path],
    typer.Option(
        "--plots",
        metavar="DIR",
        help=(
            "Folder for the PNG plots; default: W/<train>/plots, "
            "or plots-<families> beside fit-<families>.h5."
        ),
    ),
]

_PlotRun = Annotated[
    Optional[str],
    typer.Option(
        "--plot-run",
        metavar="RUN",
        help=(
            "Run to plot (the thesis validated on run_05); "
            "default: run_05 if given, else the first run not trained on."
        ),
    ),
]

_Force = Annotated[
    bool,
    typer.Option(
        "--force",
        help="Recompute even where the artifacts (ingest, filter, torque, fit) are up to date.",
    ),
]


def fit(
    files: _Files,
    workdir: Workdir = WORKDIR,
    config: Config = None,
    train: _Train = None,
    models: _Models = None,
    json_file: _JsonFile = None,
    plots: _Plots = None,
    plot_run: _PlotRun = None,
    force: _Force = False,
    no_wait: NoWait = False,
    separator: Separator = None,
    decimal: Decimal = None,
    header_row: HeaderRow = None,
    unit_rows: UnitRows = None,
    scheduler: SchedulerOption = "serial",
) -> None:
    """Estimate black-box models of the probable torques Td and TL and score them on every run.

    The fit is stored as W/<train>/fit.h5 for the families of [fit] models, and as
    W/<train>/fit-<families>.h5 for another --models set (families in the order arx, armax, oe,
    narx, nn: --models narx,arx writes fit-arx-narx.h5), so a fit of some families never
    replaces a fit of others.

    A fit whose torque artifacts, [fit] settings of its families, families, training runs
    and hstid version are unchanged is reused, not recomputed (the output and the JSON's
    "skipped" say so); --force recomputes.

    The structure keys a [fit.<family>] table lists in select (e.g. select = ["na", "nb"])
    are chosen on the training runs alone, as io-fit chooses them: held-out free-run RMS
    on the last 30 % of the last training run. The choice is printed and stored.

    With --scheduler processes[:N] or a Dask scheduler's address, each file's ingest, filter
    and torques are a task of their own; the models are fitted here, on the torque artifacts.
    """
    check_outputs(folders=[workdir, plots], files=[json_file])
    where = parse_scheduler(scheduler)
    cfg = load_user_config(
        config, separator=separator, decimal=decimal, header_row=header_row, unit_rows=unit_rows
    )
    families = split_names(models, "list each family once")
    check_families(families or [])  # before any work: nothing written for a bad option
    train_names = split_names(train) or list(cfg.fit.train)
    _check_before_work(files, workdir, cfg, train_names, plot_run)
    with writing_into(workdir, no_wait):
        chains, runs = prepare_torque_runs(files, workdir, cfg, force, where)
        _check_runs(runs, cfg, train_names, plot_run)
        name = fit_artifact_name(families or cfg.fit.models, cfg)
        out = workdir / fit_run_name(train_names) / name
        report = _fit_models(
            runs, [c[2].path for c in chains], cfg, train_names, families, out, force
        )
        out = Path(report.path or out)
        if report.skipped:
            stdout().print(f"fit: up to date, skipped ({out}; --force recomputes)")
        _print_table(report)
        _print_selections(report)
        plot_dir = plots or out.parent / ("plots" + out.name[len("fit") : -len(".h5")])
        shown = _plots(report, runs, plot_dir, plot_run)
        if json_file is not None:
            data = report.to_dict()
            data["plots"] = [str(p) for p in shown]
            write_json(json_file, data)
        err = stderr()
        err.print(f"fit artifact: {out}" + (" (up to date, reused)" if report.skipped else ""))
        err.print(f"plots: {', '.join(str(p) for p in shown)}")


def _check_runs(runs, cfg, train: list[str], plot_run: str | None) -> None:
    """Refuse a --plot-run the runs do not hold and a training run whose model signals are
    constant."""
    if plot_run is not None and plot_run not in runs:
        raise InputError(f"--plot-run '{plot_run}' is not among the runs given ({', '.join(runs)})")
    for target, inputs in _fit_signals(cfg).items():
        check_training_signals_vary(runs, train, [target, *inputs], _purpose(target, inputs))


def _fit_models(runs, parents: list[Path], cfg, train, families, out: Path, force: bool):
    """The fit stage with a progress bar over the models."""
    n_models = len(TARGETS) * len(families or cfg.fit.models)
    with progress(n_models, "fit") as advance:
        return fit_torque_models(
            runs,
            cfg,
            train=train,
            families=families,
            out_path=out,
            parents=parents,
            force=force,
            command=command_line(),
            on_model=lambda *_: advance(),
        )


def _check_before_work(
    files: list[Path], workdir: Path, cfg, train: list[str], plot_run: str | None
) -> None:
    """Refuse, before anything is written, training runs and a --plot-run that the files do
    not give, run folders or a fit folder that cannot be written, and a training run whose
    file holds a constant column behind a model input."""
    sources = run_sources(files)
    given = None if sources is None else list(sources)
    check_runs_named(train, given, "training run", listed=sorted(given or ()))
    if plot_run is not None:
        check_runs_named([plot_run], given, "--plot-run")
    check_run_folders(workdir, given)
    check_writable_folder(workdir / fit_run_name(train))
    check_training_columns_vary(
        sources,
        train,
        {_purpose(t, inputs): inputs for t, inputs in _fit_signals(cfg).items()},
        cfg,
    )


def _fit_signals(cfg) -> dict[str, list[str]]:
    """Target torque -> the signals its models take as inputs (``[fit] td_inputs``, ``tl_inputs``)."""
    return {target: list(getattr(cfg.fit, key)) for target, key in TARGETS.items()}


def _purpose(target: str, inputs: list[str]) -> str:
    return f"a model of {_LABEL[target][0]} on {', '.join(inputs)}"


def _print_table(report) -> None:
    out = stdout()
    for target, fams in report.fitted.items():
        label = _LABEL[target][0]
        table = Table(
            title=f"{label}: free-run fit % (RMSE N·m), trained on {', '.join(report.train)} (*); "
            "initial state from the measurement"
        )
        table.add_column("run")
        for fam in fams:
            table.add_column(fam, justify="right")
        for run in dict.fromkeys(s.run for s in report.scores):
            cells = []
            for fam in fams:
                s = report.score(run, target, fam)
                cells.append(f"{s.fit_percent:.1f} ({s.rmse:.0f})" if s.stable else "unstable")
            table.add_row(run + (" *" if run in report.train else ""), *cells)
        print_table(table, out)
        for fam, checks in report.sanity[target].items():
            bad = [c for c in checks if not c["passed"]]
            if bad:
                moved = ", ".join(c["input"] for c in bad)
                out.print(
                    f"[yellow]sanity: {label} {fam}: a step in {moved} moves it the wrong way[/yellow]"
                )


def _print_selections(report) -> None:
    """Per model whose structure was chosen: the chosen structure and the best candidates."""
    for target, fams in report.summaries.items():
        for fam, summary in fams.items():
            record = summary.get("selection")
            if record is not None:
                choice = StructureChoice.from_dict(fam, record)
                name = f"{_LABEL[target][0]} {fam}"
                print_table(selection_table(name, choice, "nk_from" in record), stdout())


def _plots(report, runs, folder: Path, plot_run: str | None) -> list[Path]:
    if plot_run is None:
        others = [r for r in runs if r not in report.train]
        plot_run = "run_05" if "run_05" in runs else (others[0] if others else report.train[0])
    if plot_run not in runs:
        raise InputError(f"--plot-run '{plot_run}' is not among the runs given")
    run = runs[plot_run]
    paths = []
    for target, fams in report.fitted.items():
        inputs = report.inputs[target]
        e = experiment_of(run, inputs, target)
        sims = {}
        for fam, m in fams.items():
            score = report.score(plot_run, target, fam)
            if score.stable:  # an unstable free run has nothing to show
                sims[f"{fam} ({score.fit_percent:.1f} %)"] = m.simulate(e.u, e.y)
        figure = {"T_d": "Figure 6.13", "T_L": "Figure 6.15"}[target]
        paths.append(
            measured_vs_simulated(
                folder / f"{target}_{plot_run}.png",
                run.t,
                e.y,
                sims,
                title=f"{_LABEL[target][1]} on {plot_run}, models trained on "
                f"{', '.join(report.train)} (cf. thesis {figure})",
                ylabel=_LABEL[target][0],
                si_unit="N*m",
                measured_label=(
                    "probable (eq 6.3, incl. the pump friction)"
                    if target == "T_d"
                    else "probable (eq 6.5, net of the motor friction: not the ground torque)"
                ),
            )
        )
    return paths
