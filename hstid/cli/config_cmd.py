"""``hstid config init [--from NAME|PATH] OUT.toml`` and ``hstid config show [--config C]``:
a config that holds only what differs from its base, and the config it merges into."""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Annotated, Optional

import typer

from ..config import (
    BASE_KEY,
    Config,
    bundled_configs,
    bundled_names,
    config_template,
    default_config_path,
    load_config,
    load_config_chain,
)
from ..errors import InputError
from ._checks import check_file_target, shown
from ._common import cli_command, is_stdout, print_text, stderr, write_json, write_text
from ._help import HelpCommand, HelpGroup
from ._options import Config as ConfigOption

__all__ = ["app", "config", "init", "show"]

app = typer.Typer(name="config", cls=HelpGroup, add_completion=False, no_args_is_help=True)


@app.callback()
def config() -> None:
    """Write a config that takes the rest from a base, or show a config merged over its bases.

    A config may start with base = "valmet-840" or base = "a/path.toml" and hold only its changes.
    """


@app.command("init", cls=HelpCommand)
@cli_command
def init(
    out: Annotated[
        Path,
        typer.Argument(help="The config file to write.", show_default=False, metavar="OUT.toml"),
    ],
    base: Annotated[
        str,
        typer.Option(
            "--from",
            metavar="NAME|FILE",
            help="Base of the new config: a bundled config's name or a config file.",
        ),
    ] = "valmet-840",
    force: Annotated[bool, typer.Option("--force", help="Overwrite OUT if it exists.")] = False,
) -> None:
    """Write a config holding only its base, the keys changed most shown commented out beside it.

    Each key is shown at the base's value: the file loads as the base until a line is uncommented.
    """
    if out.exists() and not force:
        raise InputError(f"{shown(out)}: exists; pass --force to overwrite it")
    check_file_target(out)
    ref, base_config = _base_of(base, out)
    write_text(out, config_template(ref, base_config))
    stderr().print(
        f"wrote {shown(out)} ({BASE_KEY} = {json.dumps(ref)}); `hstid config show --config {out}` "
        "prints the merged config",
        markup=False,
    )


@app.command("show", cls=HelpCommand)
@cli_command
def show(
    config: ConfigOption = None,
    json_file: Annotated[
        Optional[Path],
        typer.Option(
            "--json",
            metavar="FILE",
            help="Write the merged config, its chain and hash as JSON to FILE ('-': stdout, "
            "instead of the TOML).",
        ),
    ] = None,
) -> None:
    """Print a config merged over its chain of bases, as TOML (or JSON), the chain named at the top."""
    cfg, chain = load_config_chain(config)
    if json_file is not None:
        write_json(json_file, {"chain": chain, "hash": cfg.hash(), "config": cfg.to_dict()})
        if is_stdout(json_file):
            return
    if config is None:
        head = f"# the bundled config {default_config_path().stem}, no base"
    elif len(chain) == 1:
        head = f"# {chain[0]}, no base"
    else:
        head = f"# {chain[0]} merged over its bases: {' -> '.join(chain)}"
    print_text(f"{head}\n# config hash {cfg.hash()}\n{cfg.to_toml()}")


def _base_of(base: str, out: Path) -> tuple[str, Config]:
    """``--from``'s value as the new file's ``base`` (a path relative to ``out``'s folder) and
    the config it loads."""
    if base in bundled_names():
        return base, load_config(bundled_configs()[base])
    path = Path(base).expanduser()
    if not path.is_file():
        raise InputError(
            f"--from {base}: neither a bundled machine config ({', '.join(bundled_names())}) nor a file"
        )
    loaded = load_config(path)
    try:
        ref = Path(os.path.relpath(path.resolve(), out.parent.resolve())).as_posix()
    except ValueError:  # on another drive than out (Windows): no relative path
        ref = path.resolve().as_posix()
    return ref, loaded
