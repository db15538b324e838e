"""``hstid inspect ARTIFACT.h5 [--json FILE]``: what made an artifact, verified, and what it holds."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from ..io.artifacts import describe
from ._common import check_outputs, is_stdout, print_table, stdout, write_json
from ._options import JsonOut

__all__ = ["inspect"]


def inspect(
    artifact: Annotated[
        Path,
        typer.Argument(
            help="An hstid artifact (.h5), anywhere: inspect only reads it.",
            show_default=False,
            metavar="ARTIFACT.h5",
        ),
    ],
    json_file: JsonOut = None,
    strict: Annotated[
        bool,
        typer.Option(
            "--strict",
            help="Exit with 2 if a parent is missing or changed, or an artifact of the chain was edited.",
        ),
    ] = False,
) -> None:
    """Show an artifact's schema, provenance, lineage (parents' hashes checked) and datasets.

    Every artifact of the chain is also checked against the digest of its content recorded
    when it was written (EDITED if it differs). Takes no workdir lock: artifacts are replaced
    atomically.
    """
    check_outputs(files=[json_file])
    info = describe(artifact)
    if not is_stdout(json_file):
        _print(info)
    if json_file is not None:
        write_json(json_file, info)
    if strict and any(n["status"] not in ("ok", "root") for n in info["lineage"]):
        raise typer.Exit(2)


def _print(info: dict) -> None:
    from rich.table import Table  # 30 ms to import: --json - never pays it

    out = stdout()
    out.print(f"[bold]{info['path']}[/bold]  {info['schema']}")
    for key in ("hstid_version", "created_utc", "config_hash", "command"):
        out.print(f"  {key}: {info['header'].get(key, '')}")
    out.print("lineage:")
    for node in info["lineage"]:
        mark = {
            "root": " ",
            "ok": "✓",
            "changed": "✗ CHANGED",
            "missing": "✗ MISSING",
            "edited": "✗ EDITED",
            "unreadable": "✗ UNREADABLE",
        }.get(node["status"], node["status"])
        indent = "  " * (node["depth"] + 1)
        out.print(
            f"{indent}{mark} {node['path']}  {node['schema'] or 'raw file'}  sha256 {node['sha256'][:16]}…"
        )
    table = Table("dataset", "shape", "dtype", "units", title=None, box=None)
    for d in info["datasets"]:
        table.add_row(d["name"], "×".join(map(str, d["shape"])) or "scalar", d["dtype"], d["units"])
    print_table(table, out)
    if info["attrs"]:
        out.print("attributes:")
        for k, v in info["attrs"].items():
            text = str(v)
            out.print(f"  {k}: {text if len(text) < 160 else text[:157] + '...'}")
