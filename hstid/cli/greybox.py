"""``hstid greybox``: the complete model of §6.5 estimated on the training run(s).

``hstid greybox FILE... [--train run_09] [--workdir W] [--json FILE] [--method simulation|ml]``
prepares the runs (ingest, filter, torque), estimates the complete model's free parameters
and prints them with their standard errors. It reuses an up-to-date ``W/<train>/greybox.h5``
instead of estimating again (``--force`` estimates). The checks and steps here are shared by
``hstid validate``, ``hstid observe``, ``hstid predict`` and ``hstid discover``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer
from rich.markup import escape
from rich.table import Table

from ..complete.model import METHODS, CompleteModel, check_ml_config
from ..errors import InputError
from ..physics.effects import effects_from_vector
from ..stages.fit import fit_run_name
from ..stages.greybox import build_complete_model, params_record
from ..stages.pipeline import chain_runs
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
    detail,
    load_user_config,
    print_table,
    progress,
    split_names,
    stderr,
    stdout,
    write_json,
)
from ._lock import NoWait, writing_into
from ._runs import prepare_torque_runs
from ._options import (
    WORKDIR,
    Config,
    Decimal,
    GreyboxForce,
    GreyboxMethod,
    HeaderRow,
    RawFiles,
    Separator,
    Train,
    UnitRows,
    Workdir,
)

__all__ = [
    "greybox",
    "check_method",
    "check_greybox_options",
    "check_greybox_before_work",
    "check_greybox_training",
    "estimate_into",
    "prepare_complete_runs",
    "print_estimates",
    "REUSE",
]


#: What an up-to-date greybox.h5 depends on (the --help texts).
REUSE = (
    "A W/<train>/greybox.h5 whose training runs' torque artifacts, config sections ([greybox], [torque], "
    "[pump], [efficiency], [inertia], [friction], [hose], [valves], and of [fit] the Td/TL "
    "inputs and the orders of the families in the loop) and hstid version are unchanged is reused, not "
    "estimated again (says 'up to date, skipped'); --force estimates."
)


def check_method(method: str, config=None) -> str:
    """The ``--method`` given, checked against :data:`~hstid.complete.model.METHODS` (and,
    with ``config``, that the method can honour it)."""
    if method not in METHODS:
        raise InputError(f"--method: unknown method '{method}' (choose from {', '.join(METHODS)})")
    if method == "ml" and config is not None:
        check_ml_config(config)
    return method


def prepare_complete_runs(files, workdir, cfg, force):
    """Prepare the runs through the torque stage (artifacts reused when up to date): the torque
    runs, their torque artifacts and the ingest runs, each by run name."""
    chains, runs = prepare_torque_runs(files, workdir, cfg, force)
    return runs, {c[2].run: c[2].path for c in chains}, chain_runs(chains, "ingest")


def check_greybox_options(files, workdir, config, train, method, layout=None):
    """Check ``--method`` and ``--train``, read the config and refuse, before anything is
    written, what :func:`check_greybox_before_work` refuses; the config and the training runs
    given (None for the config's). ``layout``: the raw-file layout options (``--separator`` …)."""
    check_method(method)
    train_names = split_names(train)
    cfg = load_user_config(config, **(layout or {}))
    check_method(method, cfg)
    check_greybox_before_work(files, workdir, cfg, train_names)
    return cfg, train_names


#: The measured signals the complete model is estimated on (simulation error on p, ωp, ωm).
GREYBOX_SIGNALS = ("p", "omega_p", "omega_m")
_GREYBOX_PURPOSE = "the complete model (simulation error on p, ωp, ωm)"


def check_greybox_before_work(files, workdir, cfg, train) -> dict[str, Path] | None:
    """Refuse, before anything is written, training runs the files do not give, run folders
    or a model folder that cannot be written, and training runs whose files hold a column
    behind p, ωp or ωm that is constant over all of them; the runs the files give (run ->
    file; None where a file cannot be listed)."""
    train = list(train or cfg.greybox.train)
    sources = run_sources(files)
    given = None if sources is None else list(sources)
    check_runs_named(train, given, "training run", listed=sorted(given or ()))
    check_run_folders(workdir, given)
    check_writable_folder(workdir / fit_run_name(train))
    check_training_columns_vary(
        sources, train, {_GREYBOX_PURPOSE: GREYBOX_SIGNALS}, cfg, together=True
    )
    return sources


def check_greybox_training(runs, cfg, train) -> None:
    """Refuse training runs whose p, ωp or ωm is constant over all of them."""
    check_training_signals_vary(
        runs, list(train or cfg.greybox.train), GREYBOX_SIGNALS, _GREYBOX_PURPOSE, together=True
    )


def estimate_into(
    runs, cfg, train, torque_paths, workdir, force, method="simulation", ingested=None
):
    """Build the complete model into ``W/<train>/greybox.h5`` with a progress bar (or reuse it);
    the model and its folder."""
    check_greybox_training(runs, cfg, train)
    train = list(train or cfg.greybox.train)
    out = workdir / fit_run_name(train) / "greybox.h5"
    parents = [torque_paths[r] for r in train if r in torque_paths]
    with progress(cfg.greybox.max_evaluations, "grey-box estimation") as advance:
        model = build_complete_model(
            runs,
            cfg,
            train=train,
            out_path=out,
            parents=parents,
            force=force,
            command=command_line(),
            on_iteration=lambda *_: advance(),
            method=method,
            ingested=ingested,
        )
    if model.skipped:
        stderr().print(f"greybox: up to date, skipped ({out}; --force re-estimates)")
    else:
        detail(f"greybox: wrote {out} ({model.result.time:.1f} s)")
    return model, out.parent


def greybox(
    files: RawFiles,
    workdir: Workdir = WORKDIR,
    config: Config = None,
    train: Train = None,
    json_file: Annotated[
        Optional[Path],
        typer.Option(
            "--json",
            metavar="FILE",
            help='Write the estimates as JSON to FILE ("-": stdout; "skipped": true when greybox.h5 '
            "was reused).",
        ),
    ] = None,
    force: GreyboxForce = False,
    method: GreyboxMethod = "simulation",
    no_wait: NoWait = False,
    separator: Separator = None,
    decimal: Decimal = None,
    header_row: HeaderRow = None,
    unit_rows: UnitRows = None,
) -> None:
    """Estimate the complete model's free parameters (simulation error, or maximum likelihood through the observer).

    {reuse}
    """
    check_outputs(folders=[workdir], files=[json_file])
    layout = dict(separator=separator, decimal=decimal, header_row=header_row, unit_rows=unit_rows)
    cfg, train_names = check_greybox_options(files, workdir, config, train, method, layout)
    with writing_into(workdir, no_wait):
        runs, torque_paths, ingested = prepare_complete_runs(files, workdir, cfg, force)
        model, folder = estimate_into(
            runs, cfg, train_names, torque_paths, workdir, force, method, ingested
        )
        print_estimates(model)
        if json_file is not None:
            write_json(
                json_file,
                {
                    **model.result.to_dict(),
                    "params": params_record(model.result),
                    "method": model.method,
                    "skipped": model.skipped,
                },
            )
        stderr().print(
            f"grey-box artifact: {folder / 'greybox.h5'}"
            + (" (up to date, reused)" if model.skipped else "")
        )


greybox.__doc__ = greybox.__doc__.format(reuse=REUSE)


def print_estimates(model: CompleteModel) -> None:
    """The estimates table, the effects switched on and the warnings, on stdout."""
    r = model.result
    table = Table(
        title=f"grey-box estimates on {', '.join(model.train)} by {model.method} "
        f"({r.n_iterations} iterations, {r.time:.1f} s)"
    )
    for col in ("parameter", "estimate", "std error", "unit", "start"):
        table.add_column(col, justify="right")
    reasons = r.info.get("identifiable", {})
    for name, unit in zip(r.names, r.units):
        se = "not identifiable" if reasons.get(name) else f"{r.std_errors[name]:.2g}"
        table.add_row(escape(name), f"{r.estimates[name]:.5g}", se, unit, f"{r.initial[name]:.5g}")
    out = stdout()
    print_table(table, out)
    if model.effects:
        on = effects_from_vector(r.effect_vector, model.effects)
        out.print(f"effects switched on ([greybox.effects]): {'; '.join(e.spec() for e in on)}")
    for w in r.warnings:
        out.print(f"[yellow]warning: {escape(w)}[/yellow]")
