"""Child processes a dfl command starts, and stops with it.

``dfl run`` and the table runner start torchrun (or ``dfl.cll``) as a child and
wait for it. Ctrl-C reaches the whole foreground process group, so torchrun
sees it and stops its silos; a ``kill PID`` (SIGTERM, what job schedulers, CI
runners and ``timeout`` send) reaches the dfl process alone, and Python's default
would end it there and leave the federation running on, orphaned, holding the
cores and writing into the run directory. While :func:`stopping_with` is active
a SIGTERM is passed on to the child instead (torchrun then stops its silos as
on Ctrl-C) and the caller learns of it when the child has ended.
"""

from __future__ import annotations

import signal
import subprocess
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass


@dataclass
class Stop:
    """What :func:`stopping_with` saw: the signal that asked this process to stop, or None."""

    signal: int | None = None

    @property
    def exit_code(self) -> int:
        """The shell's code for a process ended by that signal (143 for SIGTERM)."""
        return 128 + (self.signal or 0)


@contextmanager
def stopping_with(proc: subprocess.Popen) -> Iterator[Stop]:
    """Pass a SIGTERM sent to this process on to ``proc`` while the block runs.

    Only the main thread can install signal handlers; elsewhere the block runs with
    the handler it had.
    """
    stop = Stop()

    def forward(signum, frame) -> None:
        stop.signal = signum
        if proc.poll() is None:
            proc.terminate()

    if threading.current_thread() is not threading.main_thread():
        yield stop
        return
    previous = signal.signal(signal.SIGTERM, forward)
    try:
        yield stop
    finally:
        signal.signal(signal.SIGTERM, previous)
