"""``hstid discover``: which physical effect the complete model is missing.

``hstid discover FILE... --train NAME[,NAME] [--workdir W] [--scheduler S] [--json FILE] [--plots DIR]
[--write-config OUT.toml]`` runs
ingest → filter → torque → nominal complete model → residual localisation → screen →
effect-only fits → refit of the leaders beside a paired reference → held-out acceptance,
repeated until nothing more is accepted, and prints the ranked candidate table (with each
candidate's training gain alone) and the fit % before and after per run and signal. With
``--write-config`` it writes the config it used with the final model's effects in
``[greybox.effects]`` (:func:`~hstid.stages.discover.discovered_config_text`), for
``hstid validate --config OUT.toml``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer
from rich.table import Table

from ..errors import InputError
from ..stages.discover import check_config_rewritable, discovered_config_text, run_discover
from ..stages.scheduler import parse_scheduler
from ..complete.discovery import ACCEPTANCE_CRITERION, DiscoveryOptions
from ._common import (
    check_outputs,
    command_line,
    load_user_config,
    print_table,
    split_names,
    stderr,
    steps,
    stdout,
    write_json,
    write_text,
)
from ._checks import check_held_out
from ._lock import NoWait, writing_into
from ._options import (
    WORKDIR,
    Config,
    Decimal,
    HeaderRow,
    SchedulerOption,
    Separator,
    Train,
    UnitRows,
    Workdir,
)
from ._runs import prepare_torque_runs
from .greybox import check_greybox_before_work, check_greybox_training

__all__ = ["discover"]


def discover(
    files: Annotated[
        list[Path],
        typer.Argument(
            help="Raw run files, anywhere (training and held-out).",
            show_default=False,
            metavar="FILE",
        ),
    ],
    train: Train = None,
    workdir: Workdir = WORKDIR,
    config: Config = None,
    json_file: Annotated[
        Optional[Path],
        typer.Option(
            "--json", metavar="FILE", help="Write the report as JSON to FILE ('-': stdout)."
        ),
    ] = None,
    plots: Annotated[
        Optional[Path],
        typer.Option(
            "--plots", metavar="DIR", help="Folder for before/after PNGs of the worst segments."
        ),
    ] = None,
    min_improvement: Annotated[
        float,
        typer.Option(
            "--min-improvement",
            metavar="FRACTION",
            help="Least relative held-out improvement to accept [1].",
        ),
    ] = 0.05,
    alpha: Annotated[
        float,
        typer.Option("--alpha", metavar="LEVEL", help="Level of the held-out F-test [1]."),
    ] = 0.01,
    write_config: Annotated[
        Optional[Path],
        typer.Option(
            "--write-config",
            metavar="OUT.toml",
            help="Write the config used, with the final model's effects (accepted ones at their "
            "estimates) in [greybox.effects], to this TOML file for validate --config.",
        ),
    ] = None,
    no_wait: NoWait = False,
    separator: Separator = None,
    decimal: Decimal = None,
    header_row: HeaderRow = None,
    unit_rows: UnitRows = None,
    scheduler: SchedulerOption = "serial",
) -> None:
    """Find the missing physical effect(s), add them, re-estimate, and show how much of the gap closed.

    With --scheduler processes[:N] or a Dask scheduler's address, each file's ingest, filter
    and torques are a task of their own; the search runs here, on the torque artifacts.
    """
    if not 0 < alpha < 1:
        raise InputError(f"--alpha must lie in (0, 1), got {alpha}")
    if not 0 <= min_improvement < 1:
        raise InputError(f"--min-improvement must lie in [0, 1), got {min_improvement}")
    check_outputs(folders=[workdir, plots], files=[json_file, write_config])
    where = parse_scheduler(scheduler)
    train_names = split_names(train)
    cfg = load_user_config(
        config, separator=separator, decimal=decimal, header_row=header_row, unit_rows=unit_rows
    )
    if write_config is not None:
        check_config_rewritable(cfg)
    sources = check_greybox_before_work(files, workdir, cfg, train_names)
    check_held_out(train_names or cfg.greybox.train, None if sources is None else list(sources))
    with writing_into(workdir, no_wait):
        chains, runs = prepare_torque_runs(files, workdir, cfg, scheduler=where)
        check_greybox_training(runs, cfg, train_names)
        paths = [c[2].path for c in chains]
        with steps("discover") as step:
            report, artifact = run_discover(
                runs,
                cfg,
                workdir,
                train=train_names,
                options=DiscoveryOptions(alpha=alpha, min_improvement=min_improvement),
                parents=paths,
                command=command_line(),
                on_progress=step,
            )
        _print(report)
        shown = []
        if plots is not None:
            from ..plots import (
                before_after_figure,
            )  # matplotlib: 0.4 s to import, only with --plots

            for run in report.held_out:
                shown.append(
                    before_after_figure(
                        plots / f"discover_{run}.png",
                        report.traces[run],
                        title=f"{run}: worst 10 s of the nominal pressure; "
                        f"effects {', '.join(report.accepted) or 'none'}",
                    )
                )
        if json_file is not None:
            write_json(json_file, report.to_dict())
        if write_config is not None:
            write_text(write_config, discovered_config_text(report, cfg))
            out_config = f"; config: {write_config} (hstid validate --config {write_config})"
        else:
            out_config = ""
        stderr().print(
            f"artifact: {artifact}"
            + (f"; plots: {plots} ({len(shown)} PNG)" if plots is not None else "")
            + out_config
            + f" ({report.time:.0f} s)"
        )


def _print(report) -> None:
    out = stdout()
    table = Table(
        title=f"candidate effects (trained on {', '.join(report.train)}; held out {', '.join(report.held_out)})"
    )
    for col in (
        "candidate",
        "round",
        "screen ρ²",
        "gain alone",
        "held-out gain",
        "p-value",
        "ΔBIC",
        "parameters",
        "accepted",
    ):
        table.add_column(col, justify="right")
    for c in report.ranked():
        t = c.test
        params = ", ".join(
            f"{k}={v['value']:.4g}±{v['std_error']:.2g} {v['unit']}" for k, v in c.params.items()
        )
        status = "yes" if c.accepted else ("not identifiable" if not c.identifiable else "no")
        alone = f"{100 * c.effect_only_gain:.1f} %" if c.effect_only else "—"
        table.add_row(
            c.name,
            str(c.round),
            f"{c.score:.3f}",
            alone,
            "—" if t is None else f"{100 * t.improvement:.1f} %",
            "—" if t is None else f"{t.p_value:.2g}",
            "—" if t is None else f"{t.delta_bic:+.0f}",
            params or "—",
            status,
        )
    print_table(table, out)
    fits = Table(title="free-run fit % before → after (held-out runs marked)")
    for col in ("run", "p", "n_p", "n_m"):
        fits.add_column(col, justify="right")
    for run in report.fit_before:
        b, a = report.fit_before[run], report.fit_after[run]
        fits.add_row(
            run + ("" if run in report.train else " (held out)"),
            *(f"{b[k]:.1f} → {a[k]:.1f}" for k in ("p", "n_p", "n_m")),
        )
    print_table(fits, out)
    found = [spec for spec in report.effects if spec.partition(":")[0] in report.accepted]
    out.print(
        f"accepted: {', '.join(report.accepted) or 'none'}"
        + (f" ({'; '.join(found)})" if found else "")
    )
    for n in report.notes:
        out.print(f"note: {n}")
    out.print(f"criterion: {ACCEPTANCE_CRITERION}")
