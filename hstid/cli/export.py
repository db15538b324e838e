"""``hstid export MODEL.h5 [--format json|mat|csv] [--out FILE]``.

A saved model (``fit*.h5`` of ``hstid fit``, ``greybox.h5`` of ``hstid greybox``) written in
plain SI terms for use outside hstid (:mod:`hstid.stages.export`): the black-box coefficients
folded to the raw signals, the grey-box parameters with units, standard errors and status.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from ..errors import InputError
from ..stages.export import (
    FORMATS,
    export_bytes,
    export_model,
    model_sample_time,
    read_model_to_export,
)
from ._common import check_outputs, detail, is_stdout, stderr, write_bytes
from ._options import ModelFile

__all__ = ["export"]

_Format = Annotated[
    Optional[str],
    typer.Option(
        "--format",
        metavar="json|mat|csv",
        help="File format; default: from the --out suffix, else json.",
        show_default=False,
    ),
]

_Out = Annotated[
    Optional[Path],
    typer.Option(
        "--out",
        "-o",
        metavar="FILE",
        help='Where to write ("-": stdout, json and csv); default: <MODEL>-export.<format> '
        "beside the model.",
        show_default=False,
    ),
]


def export(model: ModelFile, fmt: _Format = None, out: _Out = None) -> None:
    """Write a saved fit or grey-box model in plain SI terms (JSON, MATLAB .mat, CSV).

    A fit: each black-box model with its coefficients in terms of the raw SI signals, the
    equation stated beside them (ARX, ARMAX, OE: A, B, C, D, F as idpoly takes them, the
    constant k and the operating point u0, y0; NARX: monomials with SI coefficients; the
    network: weights and the scaling of its regressors). A grey-box model: the physical
    parameters with units, standard errors and estimated/fixed status, the volumetric-efficiency
    tables, the pump-map correction, the effects and the Td model in the loop.
    """
    fmt = _format(fmt, out)
    if out is not None and is_stdout(out) and fmt == "mat":
        raise InputError("--out -: a .mat file is binary; give a file name")
    saved = read_model_to_export(model)
    target = out or model.with_name(f"{model.stem}-export.{fmt}")
    check_outputs(files=[target])
    data = export_bytes(export_model(saved, model_sample_time(saved)), fmt)
    if is_stdout(target):
        typer.echo(data.decode(), nl=False)
        return
    write_bytes(target, data)
    detail(f"model {saved.id}: {saved.kind}, trained on {', '.join(saved.trained_on)}")
    stderr().print(f"export: {target} ({fmt}, {saved.kind} {saved.id})")


def _format(fmt: str | None, out: Path | None) -> str:
    """The format asked for, else the one of ``out``'s suffix, else json."""
    if fmt is None:
        suffix = "" if out is None or is_stdout(out) else out.suffix.lstrip(".").lower()
        fmt = suffix if suffix in FORMATS else "json"
    if fmt not in FORMATS:
        raise InputError(f"--format: unknown format '{fmt}' (choose from {', '.join(FORMATS)})")
    return fmt
