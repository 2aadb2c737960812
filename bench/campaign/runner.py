"""Running a campaign's drives: on Dask (a ``distributed.LocalCluster`` on this machine, or any
scheduler) or one after the other in this process, collecting complete rows into a table that is
checkpointed atomically, so that Ctrl-C, or a failure, leaves a consistent partial campaign.

Every drive is one task, :func:`bench.campaign.drive.run_drive` of the campaign's context (sent
to every worker once) and the drive's index; its row depends on these alone, so the table is
the same on one worker, two, a cluster, or in this process.

The local cluster's worker processes are started with SIGINT ignored: Ctrl-C in a terminal
goes to the whole process group, and it is this process that stops the campaign (cancels the
tasks, writes what is complete, closes the cluster), not each worker on its own with a
traceback.
"""

from __future__ import annotations

import json
import logging
import math
import signal
import threading
import time
import uuid
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager, suppress
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from bench.campaign.drive import CampaignContext, drive_columns, run_drive
from bench.campaign.results import tally, write_table
from bench.errors import LinkError, UsageError
from bench.files import atomic_write

__all__ = ["Collector", "Executor", "dask_client", "run_dask", "run_in_process"]

log = logging.getLogger(__name__)

Row = dict[str, Any]
OnRow = Callable[[Row], None]

#: The campaign directory's files.
TABLE = "drives.parquet"
SUMMARY = "campaign.json"
SCHEMA_VERSION = 1


def _utc_now() -> str:
    return datetime.now(UTC).isoformat(timespec="seconds").replace("+00:00", "Z")


@dataclass
class Executor:
    """Where the drives run, for campaign.json.

    Attributes
    ----------
    kind : {"in-process", "local-cluster", "scheduler"}
    workers : int
        Worker processes (1 in process).
    address : str or None
        The scheduler's address.
    client : distributed.Client or None
    """

    kind: str
    workers: int
    address: str | None = None
    client: Any = None

    def as_dict(self) -> dict[str, Any]:
        return {"kind": self.kind, "workers": self.workers, "scheduler": self.address}


@contextmanager
def _children_ignore_sigint() -> Iterator[None]:
    """SIGINT ignored while worker processes are started (they inherit it)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    before = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, before)


@contextmanager
def dask_client(workers: int, scheduler: str | None = None,
                timeout_s: float = 10.0) -> Iterator[Executor]:
    """A Dask client: on a new local cluster of ``workers`` single-threaded processes, or on
    the scheduler at ``scheduler``; closed (and the cluster shut down) on exit.

    Raises
    ------
    bench.errors.UsageError
        A malformed scheduler address (exit 2).
    bench.errors.LinkError
        The scheduler cannot be reached in ``timeout_s``, has no worker within it, or its
        workers cannot run fineseek (exit 3).
    """
    from distributed import Client, LocalCluster

    cluster = None
    if not log.isEnabledFor(logging.INFO):  # the scheduler's and the nannies' chatter
        logging.getLogger("distributed").setLevel(logging.ERROR)
    if scheduler is not None:
        if "://" not in scheduler:
            raise UsageError(f"--scheduler {scheduler!r}: expected PROTOCOL://HOST:PORT, e.g. "
                             "tcp://10.0.0.5:8786")
        try:
            client = Client(scheduler, timeout=timeout_s, set_as_default=False)
        except (OSError, TimeoutError) as exc:
            raise LinkError(f"Dask scheduler {scheduler}: cannot connect within "
                            f"{timeout_s:g} s: {exc}") from None
        except ValueError as exc:
            raise UsageError(f"--scheduler {scheduler!r}: {exc}") from None
        executor = Executor("scheduler", 0, scheduler, client)
    else:
        with _children_ignore_sigint():
            # on the loopback only; no dashboard, and its HTTP server on a free port
            cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                                   host="127.0.0.1", dashboard_address=None,
                                   scheduler_kwargs={"dashboard": False,
                                                     "dashboard_address": "127.0.0.1:0"},
                                   silence_logs=logging.ERROR)
        client = Client(cluster, set_as_default=False)
        executor = Executor("local-cluster", workers, cluster.scheduler_address, client)
    try:
        if scheduler is not None:
            _check_workers(client, scheduler, timeout_s)
            executor.workers = len(client.nthreads())
        yield executor
    finally:
        with suppress(Exception):
            client.close(timeout=5)
        if cluster is not None:
            with suppress(Exception):
                cluster.close(timeout=10)


def _check_workers(client: Any, address: str, timeout_s: float) -> None:
    """The scheduler has a worker, and its workers run this fineseek."""
    from bench.recording import software_version

    try:
        client.wait_for_workers(1, timeout=timeout_s)
    except TimeoutError:
        raise LinkError(f"Dask scheduler {address}: no worker joined within "
                        f"{timeout_s:g} s") from None
    try:
        versions = client.run(_worker_version)
    except Exception as exc:  # noqa: BLE001 - a worker that cannot import fineseek
        raise LinkError(f"Dask scheduler {address}: its workers cannot run fineseek: "
                        f"{exc}") from None
    ours = software_version()
    other = sorted({v for v in versions.values() if v != ours})
    if other:
        raise LinkError(f"Dask scheduler {address}: its workers run fineseek "
                        f"{', '.join(other)}, this is {ours}")


def _worker_version() -> str:
    from bench.recording import software_version

    return software_version()


def _drive_task(index: int, ctx: CampaignContext) -> Row:
    return run_drive(ctx, index)


def run_in_process(ctx: CampaignContext, indices: Sequence[int], on_row: OnRow) -> None:
    """Run the drives one after the other in this process (no Dask)."""
    for i in indices:
        on_row(run_drive(ctx, i))


def run_dask(executor: Executor, ctx: CampaignContext, indices: Sequence[int],
             on_row: OnRow) -> None:
    """Run the drives as Dask tasks; ``on_row`` receives each row as it completes (in this
    thread). The tasks still pending are cancelled when this returns or raises (Ctrl-C).

    Raises
    ------
    bench.errors.LinkError
        A worker died running a drive (more often than Dask retries it), or the scheduler
        went away (exit 3).
    """
    from distributed import as_completed
    from distributed.scheduler import KilledWorker

    client = executor.client
    token = uuid.uuid4().hex[:8]
    shared = client.scatter(ctx, broadcast=True, hash=False)
    futures = [client.submit(_drive_task, i, shared, key=f"fineseek-drive-{token}-{i}",
                             pure=False) for i in indices]
    try:
        for _future, row in as_completed(futures, loop=client.loop, with_results=True):
            on_row(row)
    except KilledWorker as exc:
        raise LinkError(f"a Dask worker died running the campaign: {exc}") from None
    except (OSError, TimeoutError) as exc:
        raise LinkError(f"lost the Dask scheduler: {exc}") from None
    finally:
        with suppress(Exception):
            client.cancel(futures)


@dataclass
class Collector:
    """The complete rows of a campaign and its files: ``drives.parquet`` and ``campaign.json``,
    checkpointed every ``checkpoint_s`` and at the end, each written whole.

    Attributes
    ----------
    out_dir : pathlib.Path
    ctx : CampaignContext
    meta : dict
        What campaign.json says of the inputs and the executor.
    total : int
        Drives asked for.
    checkpoint_s : float
        Wall time between checkpoints, s.
    progress : callable or None
        ``progress(done, total)``.
    """

    out_dir: Path
    ctx: CampaignContext
    meta: dict[str, Any]
    total: int
    checkpoint_s: float = 10.0
    progress: Callable[[int, int], None] | None = None
    rows: dict[int, Row] = field(default_factory=dict)
    kept: int = 0
    started: float = field(default_factory=time.monotonic)
    started_utc: str = field(default_factory=_utc_now)
    first_row_s: float | None = None
    _last_write: float = field(default_factory=time.monotonic)

    def __post_init__(self) -> None:
        if self.progress is not None:
            self.progress(0, self.total)

    def keep(self, rows: Sequence[Row]) -> None:
        """Rows of an earlier run of the campaign (``--resume``): kept as they are."""
        for row in rows:
            self.rows[int(row["drive"])] = row
        self.kept = len(self.rows)
        if self.progress is not None:
            self.progress(len(self.rows), self.total)

    def add(self, row: Row) -> None:
        """Keep a complete row; checkpoint when it is time."""
        self.rows[int(row["drive"])] = row
        if self.first_row_s is None:
            self.first_row_s = time.monotonic() - self.started
        if self.progress is not None:
            self.progress(len(self.rows), self.total)
        if time.monotonic() - self._last_write >= self.checkpoint_s:
            self.write("running")

    def write(self, status: str, error: str | None = None) -> dict[str, Any]:
        """Write the table and campaign.json (``status``: running, complete, interrupted,
        failed); returns campaign.json's content."""
        self._last_write = time.monotonic()
        rows = [self.rows[i] for i in sorted(self.rows)]
        speeds = self.ctx.speeds_rpm
        pop = self.ctx.population
        write_table(self.out_dir / TABLE, rows, speeds,
                    metadata={"fineseek.campaign.seed": str(pop.seed),
                              "fineseek.campaign.population": pop.source,
                              "fineseek.campaign.design_sha256": self.ctx.controller.sha256})
        elapsed = time.monotonic() - self.started
        rate = None
        new = len(rows) - self.kept
        if new > 1 and self.first_row_s is not None and elapsed > self.first_row_s:
            rate = (new - 1) / (elapsed - self.first_row_s)
        data = {
            "schema_version": SCHEMA_VERSION, "status": status, "error": error,
            **self.meta,
            "started_utc": self.started_utc, "updated_utc": _utc_now(),
            "duration_s": elapsed, "drives_requested": self.total, "drives_done": len(rows),
            "throughput_drives_per_s": rate,
            "results": tally(rows),
            "table": {"file": TABLE, "format": "parquet", "rows": len(rows),
                      "columns": [{"name": n, "type": t, "doc": d}
                                  for n, t, d in drive_columns(speeds)]},
        }
        text = json.dumps(_finite(data), indent=2, allow_nan=False) + "\n"
        atomic_write(self.out_dir / SUMMARY, text)
        return data


def _finite(value: Any) -> Any:
    """Plain JSON data with every non-finite float as null (JSON has no NaN)."""
    from bench.summary import to_jsonable

    value = to_jsonable(value)
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: _finite(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_finite(v) for v in value]
    return value
