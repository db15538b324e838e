"""How every command's ``--help`` reads: typer's conventions (``FILE...``, ``TEXT``, ``N``)
instead of the type labels it shows by default (``<bool>``, ``<list[Path]>``), and help texts
whose bracketed config sections (``[fit]``, ``[greybox.effects]``) stay in the output.

:class:`HelpCommand` is the class of every command (``typer.Typer.command(cls=...)``),
:class:`HelpGroup` of a command with subcommands; the metavars the options declare themselves
are kept, the others given by their type.
"""

from __future__ import annotations

import enum
import re
from pathlib import Path
from typing import Any

from typer.core import TyperArgument, TyperCommand, TyperGroup, TyperOption

__all__ = ["ReadableHelp", "HelpCommand", "HelpGroup", "escape_sections", "conventional_metavar"]

#: A ``[`` that rich markup would take for the start of a tag (``[fit]``, ``[bold]``), not
#: already escaped.
_TAG_START = re.compile(r"(?<!\\)\[(?=[a-z#/@])")

#: Metavars by value type, as click names them.
_BY_TYPE = {str: "TEXT", int: "INTEGER", float: "FLOAT", Path: "PATH"}


def escape_sections(text: str | None) -> str | None:
    """``text`` with every ``[`` that rich markup would swallow (``[fit]``) escaped, so that
    typer's rich help shows it; idempotent."""
    return None if text is None else _TAG_START.sub(r"\\[", text)


def conventional_metavar(annotation: Any) -> str:
    """The metavar of a value of type ``annotation`` (``TEXT``, ``INTEGER``, ``PATH``, the
    choices of an enum as ``[a|b]``); a list's is its element's."""
    args = getattr(annotation, "__args__", None)
    if args and getattr(annotation, "__origin__", None) is list:
        annotation = args[0]
    if isinstance(annotation, type) and issubclass(annotation, enum.Enum):
        return "[" + "|".join(str(m.value) for m in annotation) + "]"
    return _BY_TYPE.get(annotation, "VALUE")


class _Argument(TyperArgument):
    """A positional argument shown by its label (``FILE``; ``FILE...`` when it takes several),
    without typer's ``<type>`` beside it."""

    label: str = ""

    @property
    def display_name_raw(self) -> str:
        return self.label or self.name or ""

    def display_type_rich(self, ctx: Any) -> str | None:
        return None


class ReadableHelp:
    """Mixin of a click command or group whose help follows typer's conventions (see the
    module): its help texts escaped, its arguments and options given metavars."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.help = escape_sections(self.help)

    def get_params(self, ctx: Any) -> list[Any]:
        """The parameters, ``--help`` and typer's completion options among them, made readable
        (idempotent: a parameter already made readable is left as it is)."""
        params = super().get_params(ctx)
        for param in params:
            param.help = escape_sections(getattr(param, "help", None))
            if isinstance(param, TyperArgument):
                _readable_argument(param)
            elif isinstance(param, TyperOption):
                _readable_option(param)
        return params


class HelpCommand(ReadableHelp, TyperCommand):
    """A typer command whose help follows typer's conventions."""


class HelpGroup(ReadableHelp, TyperGroup):
    """A typer group (a command with subcommands) whose help follows typer's conventions."""


def _readable_argument(param: TyperArgument) -> None:
    """Show an argument as its metavar, else its name in capitals, ``...`` added for several."""
    if isinstance(param, _Argument):
        return
    label = param.metavar or (param.name or "").upper()
    param.metavar = None  # typer adds the "..." of several values only to an argument without
    param.__class__ = _Argument
    param.label = label  # type: ignore[attr-defined]


def _readable_option(param: TyperOption) -> None:
    """Give an option without a metavar its type's (none for a flag)."""
    if param.metavar is not None:
        return
    if param.is_flag or param.count:
        param.metavar = ""
    else:
        param.metavar = conventional_metavar(param.type_descriptor.annotation)
