"""``hstid greybox`` and ``hstid validate``: the complete model of §6.5, estimated and scored.

``hstid validate FILE... --train run_09 [--workdir W] [--json FILE] [--plots DIR] [--matrix]``
estimates on the training run(s), free-run simulates every run and prints a runs × signals
table of fit % (p, ωp, ωm) with RMSE in bar and rpm beside each. Both commands reuse an
up-to-date ``W/<train>/greybox.h5`` instead of estimating again (``--force`` estimates).
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import numpy as np
import typer

from ..errors import InputError
from ..stages.common import read_run
from ..stages.fit import fit_run_name
from ..stages.greybox import (
    INITIAL_STATE_POLICY,
    build_complete_model,
    estimate_complete_model,
    validate_runs,
    write_validate_artifact,
)
from ..stages.greybox_ml import METHODS, check_ml_config, params_record
from ..stages.pipeline import prepare_runs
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
    progress,
    stderr,
    stdout,
    write_json,
)
from ._lock import NoWait, writing_into
from .fit import split_names

__all__ = ["greybox", "validate", "check_method"]


#: What an up-to-date greybox.h5 depends on (the --help texts).
_REUSE = (
    "A W/<train>/greybox.h5 whose training runs' torque artifacts, config sections (\\[greybox], \\[torque], \\[pump], \\[efficiency], "
    "\\[inertia], \\[friction], \\[hose], \\[valves], and of \\[fit] the Td/TL inputs and the orders of the families in the loop) "
    "and hstid version are unchanged is reused, not estimated again (says 'up to date, skipped'); --force estimates."
)
_FORCE = "Recompute even where the artifacts (ingest, filter, torque, greybox) are up to date."
_METHOD = (
    "How the physical parameters are estimated: simulation (free-run simulation error on p, ωp, ωm) or ml (maximum likelihood "
    "through the observer's Kalman filter, TL and Td as states with free means per run); greybox.h5 records it and is reused only for the same method."
)


def check_method(method: str, config=None) -> str:
    """The ``--method`` given, checked against :data:`~hstid.stages.greybox_ml.METHODS` (and,
    with ``config``, that the method can honour it)."""
    if method not in METHODS:
        raise InputError(f"--method: unknown method '{method}' (choose from {', '.join(METHODS)})")
    if method == "ml" and config is not None:
        check_ml_config(config)
    return method


def _prepared(files, workdir, cfg, force):
    with progress(len(files), "ingest, filter, torques") as advance:
        chains = prepare_runs(
            files,
            workdir,
            cfg,
            through="torque",
            force=force,
            command=command_line(),
            on_run=lambda _r: advance(),
        )
    runs = {c[2].run: c[2].data if c[2].data is not None else read_run(c[2].path) for c in chains}
    ingested = {
        c[2].run: c[0].data if c[0].data is not None else read_run(c[0].path) for c in chains
    }
    return runs, {c[2].run: c[2].path for c in chains}, ingested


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


def _estimate(runs, cfg, train, torque_paths, workdir, force, method="simulation", ingested=None):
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
    return model, out.parent


def greybox(
    files: Annotated[
        list[Path], typer.Argument(help="Raw run files, anywhere.", show_default=False)
    ],
    workdir: Annotated[
        Path, typer.Option("--workdir", "-w", help="Folder of the artifacts.")
    ] = Path("work"),
    config: Annotated[
        Optional[Path],
        typer.Option("--config", "-c", help="Machine config; default: the bundled Valmet 840.2."),
    ] = None,
    train: Annotated[
        Optional[str],
        typer.Option(
            "--train", help="Training run(s), comma-separated; default: \\[greybox] train."
        ),
    ] = None,
    json_file: Annotated[
        Optional[Path],
        typer.Option(
            "--json",
            help='Write the estimates as JSON to this file ("skipped": true when greybox.h5 was reused).',
        ),
    ] = None,
    force: Annotated[bool, typer.Option("--force", help=_FORCE)] = False,
    method: Annotated[str, typer.Option("--method", help=_METHOD)] = "simulation",
    no_wait: NoWait = False,
) -> None:
    """Estimate the complete model's free parameters (simulation error on p, ωp, ωm, or maximum likelihood through the observer).

    {reuse}
    """
    check_outputs(folders=[workdir], files=[json_file])
    check_method(method)
    train_names = split_names(train)
    cfg = load_user_config(config)
    check_method(method, cfg)
    check_greybox_before_work(files, workdir, cfg, train_names)
    with writing_into(workdir, no_wait):
        runs, torque_paths, ingested = _prepared(files, workdir, cfg, force)
        model, folder = _estimate(
            runs, cfg, train_names, torque_paths, workdir, force, method, ingested
        )
        _print_estimates(model)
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


def validate(
    files: Annotated[
        list[Path], typer.Argument(help="Raw run files, anywhere.", show_default=False)
    ],
    train: Annotated[
        Optional[str],
        typer.Option(
            "--train", help="Training run(s), comma-separated; default: \\[greybox] train (run_09)."
        ),
    ] = None,
    workdir: Annotated[
        Path, typer.Option("--workdir", "-w", help="Folder of the artifacts.")
    ] = Path("work"),
    config: Annotated[
        Optional[Path],
        typer.Option("--config", "-c", help="Machine config; default: the bundled Valmet 840.2."),
    ] = None,
    json_file: Annotated[
        Optional[Path],
        typer.Option(
            "--json",
            help="Write {run: {p, n_p, n_m, rmse, ..., greybox_skipped}} to this file (greybox_skipped: true when the model was read from an up-to-date greybox.h5).",
        ),
    ] = None,
    plots: Annotated[
        Optional[Path],
        typer.Option(
            "--plots",
            help="Folder for the PNG plots (Figure 6.19 per run); default: W/<train>/plots.",
        ),
    ] = None,
    matrix: Annotated[
        bool,
        typer.Option(
            "--matrix",
            help="Also train on every run and score on every run (p fit %); these models are estimated again on every call and not stored.",
        ),
    ] = False,
    force: Annotated[bool, typer.Option("--force", help=_FORCE)] = False,
    method: Annotated[str, typer.Option("--method", help=_METHOD)] = "simulation",
    no_wait: NoWait = False,
) -> None:
    """Estimate the complete model on the training run(s) and free-run simulate every run.

    {reuse} The runs are simulated and scored on every call.
    """
    check_outputs(folders=[workdir, plots], files=[json_file])
    check_method(method)
    train_names = split_names(train)
    cfg = load_user_config(config)
    check_method(method, cfg)
    check_greybox_before_work(files, workdir, cfg, train_names)
    with writing_into(workdir, no_wait):
        runs, torque_paths, ingested = _prepared(files, workdir, cfg, force)
        model, folder = _estimate(
            runs, cfg, train_names, torque_paths, workdir, force, method, ingested
        )
        results = validate_runs(model, runs)
        write_validate_artifact(
            results,
            cfg,
            folder / "validate.h5",
            parents=[folder / "greybox.h5", *torque_paths.values()],
            command=command_line(),
            greybox_skipped=model.skipped,
        )
        _print_scores(model, results)
        plot_dir = plots or folder / "plots"
        shown = [_figure(plot_dir, v, model) for v in results]
        if json_file is not None:
            write_json(
                json_file,
                {v.run: {**v.to_dict(), "greybox_skipped": model.skipped} for v in results},
            )
        if matrix:
            _matrix(runs, cfg, plot_dir)
        reused = " (up to date, reused)" if model.skipped else ""
        stderr().print(
            f"artifacts: {folder / 'greybox.h5'}{reused}, {folder / 'validate.h5'}; plots: {plot_dir} ({len(shown)} PNG)"
        )


greybox.__doc__ = greybox.__doc__.format(reuse=_REUSE)
validate.__doc__ = validate.__doc__.format(reuse=_REUSE)


def _print_estimates(model) -> None:
    from rich.markup import escape
    from rich.table import Table

    r = model.result
    table = Table(
        title=f"grey-box estimates on {', '.join(model.train)} by {model.method} ({r.n_iterations} iterations, {r.time:.1f} s)"
    )
    for col in ("parameter", "estimate", "std error", "unit", "start"):
        table.add_column(col, justify="right")
    reasons = r.info.get("identifiable", {})
    for name, unit in zip(r.names, r.units):
        se = "not identifiable" if reasons.get(name) else f"{r.std_errors[name]:.2g}"
        table.add_row(escape(name), f"{r.estimates[name]:.5g}", se, unit, f"{r.initial[name]:.5g}")
    out = stdout()
    out.print(table)
    if model.effects:
        from ..physics.effects import effects_from_vector

        out.print(
            f"effects switched on ([greybox.effects]): {'; '.join(e.spec() for e in effects_from_vector(r.effect_vector, model.effects))}"
        )
    for w in r.warnings:
        out.print(f"[yellow]warning: {escape(w)}[/yellow]")


def _print_scores(model, results) -> None:
    from rich.table import Table

    _print_estimates(model)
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
    out.print(table)
    out.print(f"initial state: {INITIAL_STATE_POLICY}")


def _figure(folder: Path, v, model) -> Path:
    from ..plots import complete_model_figure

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
    from rich.table import Table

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
    stdout().print(table)
    folder.mkdir(parents=True, exist_ok=True)
    write_json(folder / "matrix.json", matrix)
