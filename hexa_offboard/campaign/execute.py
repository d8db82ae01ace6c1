"""Spread a campaign's samples over workers: a local process pool, or a Dask cluster.

Both keep a bounded window of samples in flight (2 per worker), so a Ctrl-C has little to
cancel and memory stays flat however many samples a campaign has. The first Ctrl-C stops
submitting, cancels what has not started and lets the flights in progress finish (a few
seconds); a second abandons them. Either way the caller gets every result that finished.

Pool workers are started with the `forkserver` method (a fresh interpreter, not a fork of a
parent that may hold threads and a half-drawn progress bar) and ignore SIGINT, which only the
parent handles. Each result comes back as (sample id, metrics dict); which worker ran a sample
changes nothing in its flight (see flight.py), so the table is the same on any backend.
"""

from __future__ import annotations

import os
import signal
import sys
import threading
import time

from hexa_offboard.campaign.flight import fly_sample
from hexa_offboard.errors import ConfigError, MissingExtraError

WINDOW_PER_WORKER = 2


def default_workers() -> int:
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return max(1, os.cpu_count() or 1)


def _result(fut) -> dict:
    """A future's metrics; a worker that died or raised gives a failed run, not a dead campaign."""
    try:
        return fut.result()
    except Exception as exc:
        return {"exit_code": 1, "final_mode": "ERROR", "reason": f"worker: {type(exc).__name__}: {exc}"}


def _ignore_sigint() -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)


class Progress:
    """A plain-text progress bar on stderr: redrawn in place on a terminal, otherwise one line
    every 10 % of the runs or every 30 s, whichever comes first (logs and CI stay readable)."""

    def __init__(self, total: int, stream=None, label: str = "campaign", quiet: bool = False):
        self.total = total
        self.stream = stream if stream is not None else sys.stderr
        self.label = label
        self.quiet = quiet
        self.tty = hasattr(self.stream, "isatty") and self.stream.isatty()
        self.start = time.monotonic()
        self.done = self.passed = 0
        self._last_line = self.start
        self._last_decile = 0
        self._last_draw = 0.0

    def line(self) -> str:
        elapsed = time.monotonic() - self.start
        rate = self.done / elapsed * 60.0 if elapsed > 0 else 0.0
        width = 24
        filled = int(width * self.done / self.total) if self.total else width
        bar = "#" * filled + "." * (width - filled)
        eta = (self.total - self.done) / (rate / 60.0) if rate > 0 else float("nan")
        eta_txt = _duration(eta) if eta == eta else "?"
        pct = 100.0 * self.done / self.total if self.total else 100.0
        return (f"{self.label}: [{bar}] {self.done}/{self.total} ({pct:.0f} %) passed {self.passed} failed {self.done - self.passed} "
                f"| {rate:.1f} runs/min | elapsed {_duration(elapsed)} eta {eta_txt}")

    def update(self, passed: bool) -> None:
        self.done += 1
        self.passed += bool(passed)
        if self.quiet:
            return
        now = time.monotonic()
        if self.tty:
            if now - self._last_draw >= 0.2 or self.done == self.total:
                self.stream.write("\r\033[K" + self.line())
                self.stream.flush()
                self._last_draw = now
            return
        decile = int(10 * self.done / self.total) if self.total else 10
        if decile > self._last_decile or now - self._last_line >= 30.0 or self.done == self.total:
            self._last_decile = decile
            self._last_line = now
            self.stream.write(self.line() + "\n")
            self.stream.flush()

    def note(self, text: str) -> None:
        if self.tty and not self.quiet:
            self.stream.write("\r\033[K")
        self.stream.write(f"{self.label}: {text}\n")
        self.stream.flush()

    def close(self) -> None:
        if self.tty and not self.quiet:
            self.stream.write("\n")
            self.stream.flush()


def _duration(s: float) -> str:
    s = int(round(s))
    if s < 60:
        return f"{s}s"
    if s < 3600:
        return f"{s // 60}m{s % 60:02d}s"
    return f"{s // 3600}h{(s % 3600) // 60:02d}m"


def run_local(samples, runner: str, workers: int, on_result, progress: Progress | None = None) -> bool:
    """Fly `samples` (an iterable of sample dicts) on a pool of `workers` processes;
    on_result(sample, metrics) for each as it finishes. Returns True if interrupted."""
    import multiprocessing
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
    from concurrent.futures.process import BrokenProcessPool

    ctx = multiprocessing.get_context("forkserver")
    ex = ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=_ignore_sigint)
    pending: dict = {}
    it = iter(samples)
    interrupted = False

    def top_up():
        while len(pending) < workers * WINDOW_PER_WORKER:
            s = next(it, None)
            if s is None:
                return
            pending[ex.submit(fly_sample, s, runner)] = s

    def collect(done):
        for fut in done:
            s = pending.pop(fut)
            if not fut.cancelled():
                on_result(s, _result(fut))

    # Ctrl-C only counts (a handler that raises could land inside the executor's own bookkeeping,
    # between a submit and its future, and leave a flight nobody waits for); the loop polls it.
    sigints = [0]
    main = threading.current_thread() is threading.main_thread()
    old_handler = signal.signal(signal.SIGINT, lambda signum, frame: sigints.__setitem__(0, sigints[0] + 1)) if main else None
    try:
        top_up()
        while pending and not sigints[0]:
            done, _ = wait(pending, timeout=0.2, return_when=FIRST_COMPLETED)
            collect(done)
            if not sigints[0]:
                top_up()
        if sigints[0]:
            interrupted = True
            for fut in pending:
                fut.cancel()
            running = [f for f in pending if not f.cancelled()]
            if progress is not None:
                progress.note(f"interrupted: finishing the {len(running)} flights already handed to workers (Ctrl-C again to abandon them)")
            while any(not f.done() for f in pending) and sigints[0] < 2:
                wait(pending, timeout=0.2)
            if sigints[0] >= 2:
                if progress is not None:
                    progress.note("abandoning the flights in progress")
                for p in list(getattr(ex, "_processes", {}).values()):  # no public terminate before 3.14
                    p.terminate()
            collect([f for f in list(pending) if f.done()])
    except BrokenProcessPool:  # a worker died (killed, out of memory): keep what finished
        interrupted = True
        collect([f for f in list(pending) if f.done()])
        if progress is not None:
            progress.note("a worker process died and broke the pool; writing the runs that finished")
    finally:
        if main:
            signal.signal(signal.SIGINT, old_handler)
        ex.shutdown(wait=not interrupted, cancel_futures=True)
    return interrupted


def _dask():
    try:
        import distributed
    except ImportError as exc:
        raise MissingExtraError("distributed", "cluster") from exc
    return distributed


def open_cluster(address: str, workers: int):
    """(client, cluster or None): `local` starts a dask LocalCluster of `workers` processes with
    one thread each (the flights are pure Python: threads would share one GIL)."""
    distributed = _dask()
    if address == "local":
        # Spawned processes inherit an ignored SIGINT (and Python leaves it ignored), so a Ctrl-C
        # reaches only this process, which cancels cleanly, as with the local pool.
        main = threading.current_thread() is threading.main_thread()
        old = signal.signal(signal.SIGINT, signal.SIG_IGN) if main else None
        try:
            cluster = distributed.LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=None, silence_logs=40)
        finally:
            if main:
                signal.signal(signal.SIGINT, old)
        return distributed.Client(cluster), cluster
    if not address.startswith(("tcp://", "tls://", "ucx://", "inproc://")) and ":" not in address:
        raise ConfigError(f"expected a scheduler address such as tcp://host:8786, or `local`; got {address!r}", source="command line", key="--cluster")
    try:
        return distributed.Client(address, timeout=10), None
    except OSError as exc:
        from hexa_offboard.errors import HexaError

        raise HexaError(f"cannot reach the Dask scheduler at {address}: {exc}") from None


def run_dask(samples, runner: str, address: str, workers: int, on_result, progress: Progress | None = None) -> bool:
    """The same as run_local on a Dask cluster (`tcp://host:8786`, or `local`)."""
    distributed = _dask()
    client, cluster = open_cluster(address, workers)
    interrupted = False
    pending: dict = {}
    try:
        n_workers = max(1, len(client.scheduler_info().get("workers", {})) or workers)
        window = n_workers * WINDOW_PER_WORKER
        it = iter(samples)
        ac = distributed.as_completed()

        def top_up():
            while len(pending) < window:
                s = next(it, None)
                if s is None:
                    return
                fut = client.submit(fly_sample, s, runner, pure=False, key=f"campaign-flight-{s['seed']}-{s['id']}")
                pending[fut.key] = (fut, s)
                ac.add(fut)

        try:
            top_up()
            for fut in ac:
                _, s = pending.pop(fut.key)
                on_result(s, _result(fut))
                top_up()
        except KeyboardInterrupt:
            interrupted = True
            if progress is not None:
                progress.note(f"interrupted: cancelling the {len(pending)} flights not yet back")
            client.cancel([f for f, _ in pending.values()])
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
    return interrupted
