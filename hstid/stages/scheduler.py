"""Where a command's per-run tasks run: ``serial`` (in this process, one after another),
``processes[:N]`` (a local Dask cluster of N worker processes) or ``tcp://host:port`` (a
running Dask scheduler and its workers).

A task is a pure per-run stage function (ingest → filter → torque, a run's estimate or
score): it reads its inputs from the workdir, writes its artifacts there atomically under
their skip keys and returns a small result. A worker killed mid-task leaves at most a hidden
temporary file (:mod:`hstid.io.artifacts`); Dask reruns the task on another worker, which
reuses what is complete and remakes the rest, so the artifacts are those of a serial run.
Workers of a ``tcp://`` scheduler must see the workdir and the input files at the same paths.
"""

from __future__ import annotations

import contextlib
import functools
import logging
import os
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from typing import Any, Literal, TypeVar

from ..errors import InputError

__all__ = ["Scheduler", "SERIAL", "parse_scheduler", "map_tasks", "map_on_client", "open_client"]

T = TypeVar("T")

#: How long a ``tcp://`` scheduler may take to answer before the command gives up [s].
CONNECT_TIMEOUT_S = 10


@dataclass(frozen=True)
class Scheduler:
    """A parsed ``--scheduler``: ``kind`` serial, processes (``workers`` local processes of one
    thread each) or address (a Dask scheduler at ``address``)."""

    kind: Literal["serial", "processes", "address"]
    workers: int = 1
    address: str = ""

    def describe(self) -> str:
        """The option as the user would type it, the number of workers made explicit."""
        if self.kind == "processes":
            return f"processes:{self.workers}"
        return self.address or self.kind


#: The default: every task in this process, in input order.
SERIAL = Scheduler("serial")

_GRAMMAR = "serial, processes[:N] or tcp://host:port"


def parse_scheduler(text: str | None) -> Scheduler:
    """The scheduler that ``text`` names (None: :data:`SERIAL`); InputError in one line for
    anything else. ``processes`` alone takes one worker per core this process may use."""
    if text is None or text == "serial":
        return SERIAL
    if text == "processes":
        return Scheduler("processes", workers=_cores())
    if text.startswith("processes:"):
        return Scheduler("processes", workers=_count(text, text.removeprefix("processes:")))
    if text.startswith("tcp://"):
        _check_address(text)
        return Scheduler("address", address=text)
    raise InputError(f"--scheduler {text!r}: not one of {_GRAMMAR}")


def map_tasks(
    scheduler: Scheduler,
    task: Callable[..., T],
    items: Sequence[Any],
    *,
    on_done: Callable[[int], None] | None = None,
    **kwargs: Any,
) -> list[T]:
    """``[task(item, **kwargs) for item in items]`` on ``scheduler``, in input order.

    ``on_done(k)`` is called as item ``k``'s task completes (a progress bar), in completion
    order. Serial runs the tasks in order and stops at the first error, as a loop would.
    Elsewhere every task runs to its end (none still writing into the workdir when this
    returns) and the error of the first failed item, in input order, is raised as it was
    raised in the worker.
    """
    if scheduler.kind == "serial":
        out = []
        for k, item in enumerate(items):
            out.append(task(item, **kwargs))
            if on_done:
                on_done(k)
        return out
    with open_client(scheduler) as client:
        return map_on_client(client, task, items, on_done=on_done, **kwargs)


@contextlib.contextmanager
def open_client(scheduler: Scheduler) -> Iterator[Any]:
    """A ``distributed.Client`` of ``scheduler`` (not serial), closed on exit with the local
    cluster it made; InputError when a ``tcp://`` scheduler cannot be reached."""
    # Imported here: distributed takes about 0.4 s to import, paid only off the serial path.
    from distributed import Client, LocalCluster

    if scheduler.kind == "processes":
        cluster = LocalCluster(
            n_workers=scheduler.workers,
            threads_per_worker=1,
            processes=True,
            dashboard_address=None,
            silence_logs=logging.ERROR,
        )
        with cluster, Client(cluster) as client:
            yield client
        return
    try:
        client = Client(scheduler.address, timeout=CONNECT_TIMEOUT_S)
    except (OSError, TimeoutError) as exc:
        raise InputError(
            f"--scheduler {scheduler.address}: no Dask scheduler answers there ({exc})"
        ) from None
    with client:
        yield client


def map_on_client(
    client: Any,
    task: Callable[..., T],
    items: Sequence[Any],
    *,
    on_done: Callable[[int], None] | None = None,
    **kwargs: Any,
) -> list[T]:
    """:func:`map_tasks` on the workers of an open ``distributed.Client`` (one that serves
    several calls: a benchmark, an interactive notebook)."""
    from distributed import as_completed  # as in open_client: paid only off the serial path

    # The keywords bound first: none of them can be taken for one of Client.map's own.
    futures = client.map(functools.partial(task, **kwargs), list(items), pure=False)
    index = {f.key: k for k, f in enumerate(futures)}
    for future in as_completed(futures):
        if on_done:
            on_done(index[future.key])
    for future in futures:
        if future.status == "error":
            raise future.exception()
    return client.gather(futures)


def _cores() -> int:
    """The cores this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


def _count(text: str, value: str) -> int:
    if not value.isdigit() or int(value) < 1:
        raise InputError(f"--scheduler {text!r}: N of processes:N must be a whole number ≥ 1")
    return int(value)


def _check_address(text: str) -> None:
    host, _, port = text.removeprefix("tcp://").rpartition(":")
    if not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise InputError(f"--scheduler {text!r}: a Dask scheduler address is tcp://host:port")
