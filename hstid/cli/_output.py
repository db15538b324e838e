"""How much the running command prints (``--quiet``, ``--verbose``, ``--json -``)."""

from __future__ import annotations

import dataclasses

__all__ = ["OutputMode", "output_mode"]


@dataclasses.dataclass
class OutputMode:
    """How much a command prints: ``quiet`` only its errors (and JSON on stdout), ``verbose``
    also the detail lines; ``json_stdout`` when ``--json -`` has stdout, which then holds the
    JSON alone."""

    quiet: bool = False
    verbose: bool = False
    json_stdout: bool = False
    #: When the command started (:func:`time.perf_counter`), and whether it said its total time.
    start: float = 0.0
    timed: bool = False


#: The running command's output mode (set by :func:`with_output_options` for its call).
output_mode = OutputMode()
