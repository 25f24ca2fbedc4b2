"""Wall time of a batch of the shared trials: serial, in worker processes, on a Dask cluster.

Usage::

    python benchmarks/batch.py [--methods fte] [--workers 2] [--data DIR] [--json out.json]

For each method, the 11 shared trials are fitted by the command, ``wildmotion fit TRIALS
--out DIR`` in a new process (its start and imports included), each way into its own new
folder: serially (per-frame work on every core, as by default), serially with one thread
(``WILDMOTION_THREADS=1``: what the worker processes use), with ``--workers N`` (N processes
of one thread each), with ``--scheduler local --workers N`` (a local Dask cluster, its start
included), and on a Dask cluster started before the run as a lab's would be (``dask
scheduler`` and N ``dask worker --nthreads 1``, given with ``--scheduler ADDRESS``). The
``--workers`` run is then repeated, finding every estimate up to date (skipped), as the
command and as ``wildmotion.fit_many`` in this process. Every way's estimates are compared
with the serial ones (largest difference in positions, coordinates, torques and GRF). The
machine's load average is shown before and after each run: other work on the machine slows
the parallel runs most.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import csv  # noqa: E402
import json  # noqa: E402
import shutil  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from collections.abc import Iterator  # noqa: E402
from contextlib import contextmanager  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
from _common import benchmark_parser, shared_trials  # noqa: E402
from rich.console import Console  # noqa: E402
from rich.table import Table  # noqa: E402

import wildmotion as wm  # noqa: E402
from wildmotion.io.estimate import read_estimate  # noqa: E402

COMPARED = ("position", "q", "torque", "grf")


def _load() -> str:
    one, five, _ = os.getloadavg()
    return f"{one:.1f} / {five:.1f}"


def _largest_difference(out: Path, reference: Path, names: list[str]) -> float:
    worst = 0.0
    for name in names:
        ours = read_estimate(out / name / "estimate.nc")
        theirs = read_estimate(reference / name / "estimate.nc")
        for var in COMPARED:
            if var in theirs:
                diff = np.abs(ours[var].to_numpy() - theirs[var].to_numpy())
                worst = max(worst, float(np.nanmax(diff)))
    return worst


def _timed(label: str, run, console: Console) -> dict:
    before = _load()
    t0 = time.perf_counter()
    statuses = run()
    wall = time.perf_counter() - t0
    row = {"run": label, "wall_s": wall, "load_before": before, "load_after": _load()}
    row["statuses"] = {s: statuses.count(s) for s in sorted(set(statuses))}
    console.print(f"{label}: {wall:.1f} s {row['statuses']} (load {before} -> {row['load_after']})")
    return row


def _command(
    folders: list[Path], out: Path, method: str, *options: str, threads: str = ""
) -> list[str]:
    """Run ``wildmotion fit FOLDERS --out OUT --method METHOD OPTIONS``; the trials' statuses.

    ``threads`` sets ``WILDMOTION_THREADS`` for the command (default: as in this process).
    """
    cmd = [sys.executable, "-m", "wildmotion.cli.main", "fit", *map(str, folders)]
    cmd += ["--out", str(out), "--method", method, *options]
    env = dict(os.environ, **({"WILDMOTION_THREADS": threads} if threads else {}))
    done = subprocess.run(cmd, capture_output=True, text=True, env=env)
    if done.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed:\n{done.stdout}\n{done.stderr}")
    with (out / "summary.csv").open(newline="") as fh:
        return [row["status"] for row in csv.DictReader(fh)]


@contextmanager
def _dask_cluster(workers: int, folder: Path) -> Iterator[str]:
    """``dask scheduler`` on a free port and ``workers`` ``dask worker`` processes of 1 thread."""
    from distributed import Client

    dask = [str(Path(sys.executable).with_name("dask"))]
    info = folder / "scheduler.json"
    log = (folder / "dask.log").open("w")
    procs = [subprocess.Popen([*dask, "scheduler", "--port", "0", "--dashboard-address", ":0",
                               "--scheduler-file", str(info)], stdout=log, stderr=log)]  # fmt: skip
    try:
        while not info.is_file():
            time.sleep(0.1)
        address = json.loads(info.read_text())["address"]
        for _ in range(workers):
            procs.append(subprocess.Popen([*dask, "worker", address, "--nthreads", "1",
                                           "--no-dashboard"], stdout=log, stderr=log))  # fmt: skip
        with Client(address, timeout="60s") as client:
            client.wait_for_workers(workers, timeout=120)
        yield address
    finally:
        for proc in procs[::-1]:
            proc.terminate()
            proc.wait()
        log.close()


def bench_method(method: str, folders: list[Path], n: int, dask: bool, console: Console) -> list:
    """The runs of one method (see the module docstring), each into its own new folder."""
    names = [f.name for f in folders]
    root = Path(tempfile.mkdtemp(prefix=f"wildmotion-batch-{method}-"))
    out = {k: root / k for k in ("serial", "serial1", "workers", "local", "cluster")}
    runs = [
        ("serial", lambda: _command(folders, out["serial"], method), "serial"),
        ("serial, WILDMOTION_THREADS=1 (one thread per fit)",
         lambda: _command(folders, out["serial1"], method, threads="1"), "serial1"),
        (f"--workers {n}", lambda: _command(folders, out["workers"], method, "--workers", f"{n}"),
         "workers"),
    ]  # fmt: skip
    if dask:
        local = ("--scheduler", "local", "--workers", f"{n}")
        runs.append((f"--scheduler local --workers {n} (cluster start included)",
                     lambda: _command(folders, out["local"], method, *local), "local"))  # fmt: skip
    runs += [
        (f"second run, --workers {n}",
         lambda: _command(folders, out["workers"], method, "--workers", f"{n}"), "workers"),
        ("second run, in this process (fit_many)",
         lambda: [r.status for r in wm.fit_many(folders, out["workers"], method, workers=n)],
         "workers"),
    ]  # fmt: skip
    rows: list[dict] = []
    for label, run, folder in runs:
        rows.append(_row(label, run, out[folder], out["serial"], names, rows, console))
    if dask:
        with _dask_cluster(n, root) as address:
            label = f"--scheduler ADDRESS: dask scheduler + {n} dask workers (started before)"
            run = lambda: _command(folders, out["cluster"], method, "--scheduler", address)  # noqa: E731
            rows.append(_row(label, run, out["cluster"], out["serial"], names, rows, console))
    for row in rows:
        row["method"] = method
    shutil.rmtree(root, ignore_errors=True)
    return rows


def _row(label, run, out: Path, serial: Path, names: list[str], rows: list, console) -> dict:
    row = _timed(label, run, console)
    row["ratio"] = row["wall_s"] / (rows[0]["wall_s"] if rows else row["wall_s"])
    row["max_diff"] = _largest_difference(out, serial, names)
    return row


def main() -> None:
    parser = benchmark_parser(__doc__)
    parser.add_argument("--methods", default="fte")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--no-dask", action="store_true", help="leave out the Dask cluster")
    parser.add_argument("--json", type=Path, help="also write the rows as JSON")
    args = parser.parse_args()
    console = Console(width=max(120, shutil.get_terminal_size().columns))
    entries = shared_trials(args.data, console)
    if entries is None:
        return
    folders = [args.data / e["dir"] for e in entries]
    console.print(f"{len(folders)} trials; {os.cpu_count()} cores; load (1 / 5 min) {_load()}")
    rows = []
    for method in args.methods.split(","):
        rows += bench_method(method, folders, args.workers, not args.no_dask, console)
    table = Table(title=f"a batch of the {len(folders)} shared trials (this machine)")
    columns = ("method", "run", "wall s", "x serial", "trials", "max |diff| vs serial")
    for col in (*columns, "load before", "load after"):
        table.add_column(col, justify="left" if col in ("method", "run", "trials") else "right")
    for r in rows:
        table.add_row(
            r["method"],
            r["run"],
            f"{r['wall_s']:.1f}",
            f"{r['ratio']:.2f}",
            ", ".join(f"{v} {k}" for k, v in r["statuses"].items()),
            f"{r['max_diff']:.1e}",
            r["load_before"],
            r["load_after"],
        )
    console.print(table)
    console.print("load: the 1 and 5 minute load averages (`uptime`) on this machine's cores")
    if args.json:
        args.json.write_text(json.dumps(rows, indent=2))


if __name__ == "__main__":
    main()
