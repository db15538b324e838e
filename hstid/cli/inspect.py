"""``hstid inspect ARTIFACT.h5 [--json]``: what made an artifact, verified, and what it holds."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from ..io.artifacts import describe
from ._common import print_json, stdout

__all__ = ["inspect"]


def inspect(
    artifact: Annotated[
        Path,
        typer.Argument(
            help="An hstid artifact (.h5), anywhere: inspect only reads it.", show_default=False
        ),
    ],
    json_out: Annotated[
        bool, typer.Option("--json", help="Print everything as JSON on stdout.")
    ] = False,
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
    info = describe(artifact)
    if json_out:
        print_json(info)
    else:
        _print(info)
    if strict and any(n["status"] not in ("ok", "root") for n in info["lineage"]):
        raise typer.Exit(2)


def _print(info: dict) -> None:
    from rich.table import Table  # 30 ms to import: --json never pays it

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
    out.print(table)
    if info["attrs"]:
        out.print("attributes:")
        for k, v in info["attrs"].items():
            text = str(v)
            out.print(f"  {k}: {text if len(text) < 160 else text[:157] + '...'}")
