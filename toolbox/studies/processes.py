"""Work items in forked processes, one process per item, that fail loudly and leave nothing behind.

:func:`fork_map` runs ``fn(item)`` for each item in a process of its own (``fork``: the process
inherits ``fn`` and everything it refers to, nothing is pickled on the way in), at most ``jobs``
at a time. Each process writes its outcome to a file of its own (renamed in when whole), and the
parent waits on the processes themselves, not on a shared queue: a process that dies (a signal,
the out-of-memory killer) is seen at once, an item's error or stop ends the others at once
(killed), and no lock is shared that a dead process could leave held. ``multiprocessing.Pool``,
used before, replaced a dead worker and never ended its task (the run waited for ever), and
``concurrent.futures``' executor can block in its shutdown when a worker dies mid-result.
"""
from __future__ import annotations

import contextlib
import multiprocessing
import os
import pickle
import shutil
import signal
import tempfile
import traceback
from multiprocessing.connection import wait
from pathlib import Path
from typing import Callable, Sequence

__all__ = ["fork_jobs", "fork_map", "worker_init"]


def usable_cores() -> int:
    """The CPU cores this process may run on: its affinity mask where the system has one (a
    container's or a batch job's share of a bigger machine), else every core, at least 1."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):  # no affinity on this system (macOS, Windows)
        return max(1, os.cpu_count() or 1)


def fork_jobs(requested: int, items: int) -> int:
    """Processes for ``items`` work items: ``requested`` (0: one per usable core, :func:`usable_cores`),
    at most one per item, at least 1."""
    return max(1, min(requested or usable_cores(), items))


def worker_init() -> None:
    """Start of a forked worker: SIGTERM and SIGINT unblocked, and a progress-bar lock of its own.

    tqdm's default write lock holds a ``multiprocessing.RLock`` that forked processes share
    with their parent. A worker ended (killed, a signal) while drawing its bar left it held,
    and the parent's next bar waited for it for ever: a CI run hung in a later test's
    ``closed_loop``. A lock local to the worker cannot block anyone else (its bars may
    interleave with the other worker's).
    """
    import threading

    from tqdm import std
    from tqdm.auto import tqdm as auto_tqdm

    for cls in {std.tqdm, auto_tqdm}:
        cls.set_lock(threading.RLock())
    signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGTERM, signal.SIGINT})


def _child(fn, item, label: str, path) -> None:
    """Body of one forked process: write ``("ok", result)``, ``("exit", code)`` or ``("error", exc, text)``."""
    worker_init()
    try:
        outcome = ("ok", fn(item))
    except SystemExit as exc:  # a stop: its code as a number (with tblib installed, e.g. by
        outcome = ("exit", exc.code)  # distributed, an unpickled SystemExit has lost its code)
    except BaseException as exc:  # noqa: BLE001 - the parent re-raises it
        outcome = ("error", exc, traceback.format_exc())
    tmp = f"{path}.partial"
    try:
        with open(tmp, "wb") as fh:
            pickle.dump(outcome, fh, protocol=pickle.HIGHEST_PROTOCOL)
    except Exception as exc:  # noqa: BLE001 - an outcome that does not pickle: say so instead
        what = "its error" if outcome[0] == "error" else "its result"
        with open(tmp, "wb") as fh:
            pickle.dump(("error", RuntimeError(f"{label} {item!r}: {what} cannot be sent back ({exc})"),
                         outcome[-1] if outcome[0] == "error" else ""), fh)
    os.replace(tmp, path)  # the parent reads a whole file or none


def _start_held(proc) -> None:
    """Fork ``proc`` with SIGTERM and SIGINT held: a signal in the fork would land in an at-fork
    handler, where Python ignores the SystemExit it raises (the child unblocks them itself)."""
    held = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGTERM, signal.SIGINT})
    try:
        proc.start()
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, held)


def fork_map(fn: Callable, items: Sequence, jobs: int, *, check: Callable[[], None] | None = None,
             label: str = "item", hint: str = "") -> list:
    """``[fn(item) for item in items]``, each item in a forked process of its own.

    Parameters
    ----------
    fn : callable
        Called as ``fn(item)`` in the child; its result must pickle.
    items : sequence
        The work items.
    jobs : int
        Processes at a time; 1 (or a platform without ``fork``) runs everything in this process.
    check : callable, optional
        Called every 0.2 s while waiting, and before an item's error is re-raised: e.g. a stop
        check that raises ``SystemExit`` (the children are then killed).
    label : str
        What an item is, for the messages (``"run"``, ``"data run"``).
    hint : str
        Appended to the message of a process that died.

    Returns
    -------
    list
        The results, in the order of ``items``.

    Raises
    ------
    RuntimeError
        When an item's process ended without its outcome (killed by a signal or out of memory);
        the message names the item and the signal.
    SystemExit
        When an item stopped (its code).
    Exception
        An item's own error, re-raised here, with its traceback in the cause.
    """
    if jobs <= 1 or "fork" not in multiprocessing.get_all_start_methods():
        return [fn(item) for item in items]
    ctx = multiprocessing.get_context("fork")
    tmp = Path(tempfile.mkdtemp(prefix="deepc-fork-"))
    todo = list(enumerate(items))
    running, results, procs = {}, {}, []
    try:
        while todo or running:
            while todo and len(running) < jobs:
                i, item = todo.pop(0)
                proc = ctx.Process(target=_child, args=(fn, item, label, tmp / f"{i}.pkl"), daemon=True)
                procs.append(proc)  # before the fork: a stop raised as it ends still finds it
                _start_held(proc)
                running[proc.sentinel] = (i, item, proc)
            if check is not None:
                check()
            for sentinel in wait(list(running), timeout=0.2):
                i, item, proc = running.pop(sentinel)
                proc.join()
                path = tmp / f"{i}.pkl"
                if not path.is_file():
                    how = (f"killed by signal {-proc.exitcode}" if proc.exitcode and proc.exitcode < 0
                           else f"exit code {proc.exitcode}")
                    raise RuntimeError(f"the process running {label} {item!r} ended ({how}) without its result: "
                                       f"killed or out of memory?{' (' + hint + ')' if hint else ''}")
                with open(path, "rb") as fh:
                    outcome = pickle.load(fh)
                path.unlink()
                if outcome[0] == "ok":
                    results[i] = outcome[1]
                    continue
                if check is not None:
                    check()  # this process's own stop first
                if outcome[0] == "exit":  # the item stopped: the whole map stops
                    raise SystemExit(outcome[1])
                exc, text = outcome[1], outcome[2]
                raise exc from RuntimeError(f"in the process of {label} {item!r}:\n{text}")
        return [results[i] for i in range(len(items))]
    finally:
        live = [proc for proc in procs if proc.pid is not None and proc.exitcode is None]
        for proc in live:  # a stop or an error: the others end now
            with contextlib.suppress(Exception):
                proc.kill()
        for proc in live:
            proc.join(10)
        shutil.rmtree(tmp, ignore_errors=True)
