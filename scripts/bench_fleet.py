"""Fleet throughput: N short runs through ingest → filter → torque → scoring, each run a Dask
task, on ``processes:1``, ``processes:2`` and a separate local cluster of 2 workers reached by
its ``tcp://`` address (as ``--scheduler tcp://host:port`` reaches one), beside ``serial``.

    .venv/bin/python scripts/bench_fleet.py [--runs 1000] [--seconds 3] [--modes serial,...]

Data: run 9 of the virtual campaign (``hstid simulate``, the nominal plant, seed 0), its
duration scaled to about ``--seconds`` s, written once and copied under N names (the ingest
key holds the path, so every copy is a run of its own). Scoring: an ARX model of Td fitted
once, before any timing, on that run's torques, then scored per run by free-run simulation
(:func:`hstid.stages.fit.score_model`, as ``hstid fit`` scores). Each mode writes into a
fresh workdir, so nothing is reused.

Printed per mode: the cluster's start-up [s] (not in the rest), the wall time of the N tasks,
the throughput per worker [runs/s], each worker's peak memory (its process's maximum RSS,
``getrusage``, read in the worker) and the scheduler overhead per task: (workers × wall −
Σ task time) / N, where a task's time is measured inside it.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import resource
import shutil
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from typer.testing import CliRunner  # noqa: E402

from hstid.cli import app  # noqa: E402
from hstid.config import load_config  # noqa: E402
from hstid.stages.fit import fit_torque_models, score_model  # noqa: E402
from hstid.stages.pipeline import chain_runs, prepare_runs  # noqa: E402
from hstid.stages.scheduler import (  # noqa: E402
    SERIAL,
    Scheduler,
    map_on_client,
    map_tasks,
    open_client,
)

#: The modes, as ``--modes`` names them.
MODES = ("serial", "processes:1", "processes:2", "cluster:2")

#: The run copied N times, and its length in the campaign's plan [s] (§5.2.2).
TEMPLATE_RUN = "run_09"
TEMPLATE_SECONDS = 120.0


def score_task(path: Path, *, workdir: Path, config, model, inputs) -> dict:
    """One run: ingest, filter, torque into ``workdir``, then the Td model's free-run score;
    the task's own time [s], its process and that process's peak RSS [bytes]."""
    t0 = time.perf_counter()
    chains = prepare_runs([path], workdir, config, through="torque")
    ((name, run),) = chain_runs(chains, "torque").items()
    score, _ = score_model(model, run, inputs, name, "T_d", "arx")
    return {
        "fit_percent": score.fit_percent,
        "seconds": time.perf_counter() - t0,
        "pid": os.getpid(),
        "peak_rss": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024,
    }


def make_runs(folder: Path, n: int, seconds: float) -> list[Path]:
    """The template run simulated once (about ``seconds`` long) and copied ``n`` times."""
    sim = folder / "sim"
    scale = seconds / TEMPLATE_SECONDS
    args = ["simulate", "--out", str(sim), "--run", TEMPLATE_RUN, "--duration-scale", f"{scale}"]
    r = CliRunner().invoke(app, [*args, "-q"])
    if r.exit_code:
        raise SystemExit(r.output)
    source = sim / f"{TEMPLATE_RUN}.csv"
    runs = folder / "runs"
    runs.mkdir()
    paths = []
    for k in range(n):
        paths.append(runs / f"r{k:06d}.csv")
        shutil.copyfile(source, paths[-1])
    return paths


def fit_model(path: Path, workdir: Path, config):
    """The ARX model of Td on the template run's torques (``[fit]``'s inputs and orders)."""
    chains = prepare_runs([path], workdir, config, through="torque")
    runs = chain_runs(chains, "torque")
    report = fit_torque_models(runs, config, train=list(runs), families=["arx"])
    return report.fitted["T_d"]["arx"], report.inputs["T_d"]


def run_mode(mode: str, paths: list[Path], work: Path, kwargs: dict) -> dict:
    """Start-up [s], wall [s], workers and the tasks' records of one mode."""
    kwargs = {**kwargs, "workdir": work / mode.replace(":", "-")}
    if mode == "serial":
        t0 = time.perf_counter()
        records = map_tasks(SERIAL, score_task, paths, **kwargs)
        return {"startup": 0.0, "wall": time.perf_counter() - t0, "workers": 1, "tasks": records}
    n = int(mode.split(":")[1])
    t0 = time.perf_counter()
    with _client(mode, n) as client:
        client.wait_for_workers(n)
        # Every worker imports hstid and loads its compiled kernels before the clock starts.
        client.run(_warm, paths[0], work / "warm", kwargs["config"])
        startup = time.perf_counter() - t0
        t0 = time.perf_counter()
        records = map_on_client(client, score_task, paths, **kwargs)
        wall = time.perf_counter() - t0
    return {"startup": startup, "wall": wall, "workers": n, "tasks": records}


def _client(mode: str, n: int):
    """``processes:N`` as ``--scheduler`` makes it; ``cluster:N`` a cluster of its own, reached
    by its address."""
    if mode.startswith("processes:"):
        return open_client(Scheduler("processes", workers=n))
    return _separate_cluster(n)


@contextlib.contextmanager
def _separate_cluster(n: int):
    """A LocalCluster started here and a client of its ``tcp://`` address."""
    from distributed import LocalCluster  # as open_client: paid only by the modes that use it

    with LocalCluster(
        n_workers=n, threads_per_worker=1, processes=True, dashboard_address=None
    ) as cluster:
        with open_client(Scheduler("address", address=cluster.scheduler_address)) as client:
            yield client


def _warm(path: Path, work: Path, config) -> None:
    """Prepare one run in a worker (imports, kernels compiled or loaded from numba's cache)."""
    prepare_runs([path], work / str(os.getpid()), config, through="torque")


def summary(mode: str, result: dict, n: int) -> str:
    tasks = result["tasks"]
    wall, workers = result["wall"], result["workers"]
    busy = sum(t["seconds"] for t in tasks)
    peaks = {}
    for t in tasks:
        peaks[t["pid"]] = max(peaks.get(t["pid"], 0), t["peak_rss"])
    overhead = (workers * wall - busy) / n
    mib = ", ".join(f"{p / 2**20:.0f}" for p in sorted(peaks.values()))
    return (
        f"{mode:12s} start-up {result['startup']:5.1f} s | wall {wall:7.2f} s | "
        f"{n / wall:6.1f} runs/s, {n / wall / workers:6.1f} per worker | task "
        f"{busy / n * 1e3:6.1f} ms | overhead {overhead * 1e3:6.1f} ms/task | "
        f"peak RSS per worker [MiB]: {mib}"
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=1000, help="runs N (default 1000)")
    ap.add_argument("--seconds", type=float, default=3.0, help="length of a run [s]")
    ap.add_argument("--modes", default=",".join(MODES), help=f"of {', '.join(MODES)}")
    args = ap.parse_args()
    modes = args.modes.split(",")
    unknown = [m for m in modes if m not in MODES]
    if unknown:
        raise SystemExit(f"unknown mode {unknown[0]!r}: one of {', '.join(MODES)}")
    config = load_config()
    with tempfile.TemporaryDirectory(prefix="bench-fleet-") as tmp:
        tmp = Path(tmp)
        paths = make_runs(tmp, args.runs, args.seconds)
        model, inputs = fit_model(paths[0], tmp / "model", config)
        print(
            f"{args.runs} runs of {args.seconds:g} s ({TEMPLATE_RUN}), {os.cpu_count()} CPUs, "
            f"load average {os.getloadavg()[0]:.2f} at the start"
        )
        results = {}
        for mode in modes:
            kwargs = {"config": config, "model": model, "inputs": inputs}
            results[mode] = run_mode(mode, paths, tmp, kwargs)
            print(summary(mode, results[mode], args.runs), flush=True)
        scores = {m: [t["fit_percent"] for t in r["tasks"]] for m, r in results.items()}
        same = all(s == next(iter(scores.values())) for s in scores.values())
        print(f"scores equal across modes: {same}")
        if "processes:1" in results and "processes:2" in results:
            speedup = results["processes:1"]["wall"] / results["processes:2"]["wall"]
            print(f"processes:2 / processes:1 throughput: {speedup:.2f}x")


if __name__ == "__main__":
    main()
