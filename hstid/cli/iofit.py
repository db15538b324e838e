"""``hstid io-fit DATA --input COL[,COL] --output COL [--split N | --estimate A:B --test C:D]``.

The estimators on any measured input-output data (a valve bench test, a benchmark set):
fit on the estimation part, free-run simulate the test part, report simulation RMS and fit %.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import numpy as np
import typer
from rich.table import Table

from ..errors import InputError
from ..estimators._base import Experiment
from ..io.tables import read_columns
from ..plots import measured_vs_simulated
from ..stages.iofit import IoOrders, io_fit
from ._common import check_outputs, print_table, progress, split_names, write_json

__all__ = ["io_fit_command"]


# The options of io-fit, one alias each, so that the command reads as its option table.
_Data = Annotated[
    Path,
    typer.Argument(
        help="Data file: .csv, .csv.gz or .mat (variables are columns).",
        show_default=False,
        metavar="DATA",
    ),
]

_Input = Annotated[
    str,
    typer.Option("--input", metavar="COL[,COL...]", help="Input column(s), comma-separated."),
]

_Output = Annotated[str, typer.Option("--output", metavar="COL", help="Output column.")]

_Split = Annotated[
    Optional[int],
    typer.Option("--split", metavar="N", help="Estimate on the first N samples, test on the rest."),
]

_Estimate = Annotated[
    Optional[str],
    typer.Option(
        "--estimate", metavar="A:B", help="Estimation samples A:B (0-based, end excluded)."
    ),
]

_Test = Annotated[
    Optional[str],
    typer.Option("--test", metavar="C:D", help="Test samples C:D (0-based, end excluded)."),
]

_TestInput = Annotated[
    Optional[str],
    typer.Option(
        "--test-input",
        metavar="COL[,COL...]",
        help="Test record's input column(s), where it sits in other columns.",
    ),
]

_TestOutput = Annotated[
    Optional[str],
    typer.Option("--test-output", metavar="COL", help="Test record's output column."),
]

_Models = Annotated[
    str,
    typer.Option(
        "--models",
        metavar="FAMILY[,FAMILY...]",
        help="Families, comma-separated: arx, armax, oe, narx, nn.",
    ),
]

_CHOSEN = " Default: chosen on the estimation data."

_Na = Annotated[
    Optional[int],
    typer.Option(
        metavar="N",
        help="Output lags (ARX/ARMAX na; NARX/network ny)." + _CHOSEN,
        show_default=False,
    ),
]

_Nb = Annotated[
    Optional[int],
    typer.Option(
        help="Input coefficients per input (nb; NARX/network nu)." + _CHOSEN, show_default=False
    ),
]

_Nk = Annotated[
    Optional[int],
    typer.Option(metavar="N", help="Input delay in samples." + _CHOSEN, show_default=False),
]

_Nc = Annotated[
    Optional[int],
    typer.Option(metavar="N", help="ARMAX noise order." + _CHOSEN, show_default=False),
]

_Nf = Annotated[
    Optional[int],
    typer.Option(metavar="N", help="OE denominator order." + _CHOSEN, show_default=False),
]

_Degree = Annotated[
    Optional[int],
    typer.Option(metavar="N", help="NARX polynomial degree." + _CHOSEN, show_default=False),
]

_OutputDegree = Annotated[
    Optional[int],
    typer.Option(
        "--output-degree",
        metavar="N",
        help="NARX output factors per term at most (1: output terms linear)." + _CHOSEN,
        show_default=False,
    ),
]

_MaxTerms = Annotated[
    Optional[int],
    typer.Option(
        "--max-terms",
        metavar="N",
        help="NARX largest number of terms." + _CHOSEN,
        show_default=False,
    ),
]

_Hidden = Annotated[
    Optional[str],
    typer.Option(
        metavar="N[,N...]",
        help="Network hidden layer sizes, comma-separated." + _CHOSEN,
        show_default=False,
    ),
]

_Epochs = Annotated[
    int, typer.Option(metavar="N", help="Network training epochs (at most; early stopping).")
]

_Seed = Annotated[int, typer.Option(metavar="N", help="Random seed of the network.")]

_Initial = Annotated[
    str,
    typer.Option(
        metavar="measured|zero",
        help="Initial state of the test simulation: measured (first samples from the data) or zero.",
    ),
]

_JsonFile = Annotated[
    Optional[Path],
    typer.Option(
        "--json",
        metavar="FILE",
        help="Write {model: {sim_rms, fit_percent, selection, ...}} to FILE ('-': stdout).",
    ),
]

_Plot = Annotated[
    Optional[Path],
    typer.Option(
        "--plot",
        metavar="FILE.png",
        help="PNG of the test record, measured vs each model's simulation.",
    ),
]


def io_fit_command(
    data: _Data,
    input: _Input,
    output: _Output,
    split: _Split = None,
    estimate: _Estimate = None,
    test: _Test = None,
    test_input: _TestInput = None,
    test_output: _TestOutput = None,
    models: _Models = "arx,armax,oe,narx,nn",
    na: _Na = None,
    nb: _Nb = None,
    nk: _Nk = None,
    nc: _Nc = None,
    nf: _Nf = None,
    degree: _Degree = None,
    output_degree: _OutputDegree = None,
    max_terms: _MaxTerms = None,
    hidden: _Hidden = None,
    epochs: _Epochs = 300,
    seed: _Seed = 0,
    initial: _Initial = "measured",
    json_file: _JsonFile = None,
    plot: _Plot = None,
) -> None:
    """Fit the estimators on generic input-output data and score free-run simulation on a test part.

    Structure keys not given are chosen on the estimation part only:
    each candidate is fitted on its first 70 % and free-run simulated on
    the last 30 %; the smallest within 1 % of the best held-out RMS is
    refitted on the whole estimation part (ARMAX, OE and the network
    take the ARX search's delay).
    """
    check_outputs(files=[json_file, plot])
    inputs, out_name = split_names(input), output.strip()
    families = split_names(models)
    if initial not in ("measured", "zero"):
        raise InputError(f"--initial must be 'measured' or 'zero', got {initial!r}")
    orders = IoOrders(
        na=na,
        nb=nb,
        nk=nk,
        nc=nc,
        nf=nf,
        degree=degree,
        output_degree=output_degree,
        max_terms=max_terms,
        hidden=_hidden_sizes(hidden) if hidden is not None else None,
        epochs=epochs,
        seed=seed,
    )
    t_in = split_names(test_input) if test_input else None
    names = inputs + [out_name] + (t_in or []) + ([test_output] if test_output else [])
    cols = read_columns(data, list(dict.fromkeys(names)))
    est_exp, test_exp = _records(
        data, cols, inputs, out_name, split, estimate, test, t_in, test_output
    )
    try:
        with progress(len(families), "io-fit: families estimated and scored") as advance:
            report = io_fit(
                est_exp,
                test_exp,
                families,
                orders,
                input_names=inputs,
                output_name=out_name,
                initial=initial,
                on_family=advance,
            )
    except ValueError as exc:
        raise InputError(f"{data}: {exc}") from None
    _print(report, data, len(est_exp.y), len(test_exp.y))
    if json_file is not None:
        write_json(json_file, report.to_dict())
    if plot is not None:
        _plot(plot, report, data, test_exp, out_name)


def _hidden_sizes(hidden: str) -> tuple[int, ...]:
    """``"32,16"`` -> ``(32, 16)``."""
    try:
        return tuple(int(h) for h in split_names(hidden))
    except ValueError:
        raise InputError(f"--hidden must be integers separated by commas, got {hidden!r}") from None


def _plot(path: Path, report, data: Path, test_exp: Experiment, out_name: str) -> None:
    """The test record, measured against every stable model's free run."""
    sims = {
        f"{f} (RMS {s['sim_rms']:.3g})": report.simulations[f]
        for f, s in report.scores.items()
        if s["stable"]
    }
    measured_vs_simulated(
        path,
        np.arange(len(test_exp.y)),
        test_exp.y,
        sims,
        title=f"{data.name}: test record, free-run simulation",
        ylabel=out_name,
        si_unit="",
    )


def _records(
    data, cols, inputs, out_name, split, estimate, test, t_in, t_out
) -> tuple[Experiment, Experiment]:
    u = np.column_stack([cols[c] for c in inputs])
    y = cols[out_name]
    if len(y) != len(u):
        raise InputError(
            f"{data}: input and output columns differ in length ({len(u)} vs {len(y)})"
        )
    if t_in or t_out:
        if not (t_in and t_out):
            raise InputError("give both --test-input and --test-output")
        if split is not None or test is not None:
            raise InputError(
                "--test-input/--test-output name the test record: do not also give --split or --test"
            )
        ut = np.column_stack([cols[c] for c in t_in])
        yt = cols[t_out]
        if len(ut) != len(yt) or ut.shape[1] != u.shape[1]:
            raise InputError(
                f"{data}: test columns do not match (lengths {len(ut)} vs {len(yt)}, "
                f"{ut.shape[1]} vs {u.shape[1]} inputs)"
            )
        e = _slice(data, estimate, len(y)) if estimate else slice(None)
        return Experiment(u[e], y[e]), Experiment(ut, yt)
    if split is not None:
        if estimate or test:
            raise InputError("give either --split or --estimate/--test, not both")
        if not 0 < split < len(y):
            raise InputError(f"--split {split} must lie between 1 and {len(y) - 1}")
        return Experiment(u[:split], y[:split]), Experiment(u[split:], y[split:])
    if estimate and test:
        e, t = _slice(data, estimate, len(y)), _slice(data, test, len(y))
        return Experiment(u[e], y[e]), Experiment(u[t], y[t])
    raise InputError(
        "say how to split the data: --split N, --estimate A:B --test C:D, or --test-input/--test-output"
    )


def _slice(data, text: str, n: int) -> slice:
    try:
        a, b = (int(x) if x else None for x in text.split(":"))
    except ValueError:
        raise InputError(f"sample range must look like A:B, got {text!r}") from None
    s = slice(a, b)
    length = len(range(*s.indices(n)))
    if length < 10:
        raise InputError(f"{data}: sample range {text} holds {length} samples of {n}")
    return s


def _print(report, data, n_est, n_test) -> None:
    table = Table(
        title=f"{data.name}: estimated on {n_est} samples, "
        f"free-run simulation of the {n_test} test samples"
    )
    for col in ("model", "sim RMS", "fit %", "initial", "s"):
        table.add_column(col, justify="right")
    for fam, s in report.scores.items():
        if s["stable"]:
            table.add_row(
                fam,
                f"{s['sim_rms']:.4g}",
                f"{s['fit_percent']:.1f}",
                s["initial"],
                f"{s['seconds']:.2f}",
            )
        else:
            table.add_row(fam, "unstable", "—", s["initial"], f"{s['seconds']:.2f}")
    print_table(table)
    for fam, choice in report.selections.items():
        print_table(selection_table(fam, choice, fam in report.delay_from_arx))


# Candidates shown per family (every one is in --json).
_SHOWN = 5

_SHORT = {"degree": "deg", "output_degree": "ydeg", "max_terms": "terms"}


def _structure_text(s: dict) -> str:
    """``na=3 nb=3 nk=1 deg=3 ydeg=3 terms=15``."""
    parts = []
    for k, v in s.items():
        if k in ("n_params", "holdout_rms"):
            continue
        v = ",".join(map(str, v)) if isinstance(v, (tuple, list)) else v
        parts.append(f"{_SHORT.get(k, k)}={v}")
    return " ".join(parts)


def selection_table(family: str, choice, delay_from_arx: bool) -> Table:
    """The best candidates of one family's structure search, the chosen one marked."""
    nk = " (nk from the ARX search)" if delay_from_arx else ""
    table = Table(
        title=f"{family}: {_structure_text(choice.chosen)}{nk}",
        caption=f"{len(choice.rows)} candidates by {choice.rule} "
        f"({choice.holdout_samples} samples); all in --json",
    )
    for col in ("structure", "params", "held-out RMS", ""):
        table.add_column(col, justify="right")
    shown = choice.rows[:_SHOWN]
    chosen = next(r for r in choice.rows if _is(r, choice.chosen))
    if chosen not in shown:
        shown.append(chosen)
    for r in shown:
        rms = f"{r['holdout_rms']:.4g}" if np.isfinite(r["holdout_rms"]) else "diverged"
        mark = "chosen" if r is chosen else ""
        table.add_row(_structure_text(r), str(r["n_params"]), rms, mark)
    return table


def _is(row: dict, structure: dict) -> bool:
    return all(row.get(k) == v for k, v in structure.items())
