"""A requested stop of a study run: the flag a signal handler sets and the check every stage makes."""
from __future__ import annotations

import signal

__all__ = ["STOP", "stop_point"]

STOP = {"requested": False}
"""Set by a signal handler (the CLI's SIGTERM handler) when the run must stop: :func:`~toolbox.studies.pipeline.run_folder`
then refuses to replace the output even if the ``SystemExit`` was swallowed on the way (Python
ignores exceptions raised in some callbacks, e.g. at-fork handlers and finalisers)."""


def stop_point(k=None, plant=None) -> None:
    """``closed_loop``'s ``on_step`` (and a check between stages): end the run when a stop was requested.

    The SIGTERM's ``SystemExit`` can be raised inside a controller's CasADi call, which turns it
    into another exception (SWIG's ``NotImplementedError``), and ``closed_loop`` counts that as
    a failed solve and goes on. A scenario worker stopped by its pool then ran its whole
    scenario before exiting, and the stopped run waited for it (a CI run took over 60 s).
    """
    if STOP["requested"]:
        raise SystemExit(128 + signal.SIGTERM)
