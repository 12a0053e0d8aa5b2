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
    """What :func:`stopping_with` saw: the signal that asked this process to stop while its child ran, or None."""

    signal: int | None = None
    child: subprocess.Popen | None = None

    @property
    def exit_code(self) -> int:
        """The shell's code for a process ended by that signal (143 for SIGTERM)."""
        return 128 + (self.signal or 0)

    def attach(self, child: subprocess.Popen) -> subprocess.Popen:
        """The child to pass a SIGTERM on to; one that came before it started stops it at once."""
        self.child = child
        if self.signal is not None:
            child.terminate()
        return child

    def _forward(self, signum, frame) -> None:
        if self.signal is not None:  # told once: a second SIGTERM would cut torchrun's own teardown short
            return
        if self.child is not None and self.child.poll() is not None:  # it has ended: nothing is left to stop
            return
        self.signal = signum
        if self.child is not None:
            self.child.terminate()


@contextmanager
def stopping_with() -> Iterator[Stop]:
    """Pass a SIGTERM sent to this process on to the child given to ``Stop.attach`` while the block runs.

    Enter it before starting the child, so no moment is left in which a SIGTERM ends this process alone.
    Only the main thread can install signal handlers; elsewhere the block runs with the handler it had.
    """
    stop = Stop()
    if threading.current_thread() is not threading.main_thread():
        yield stop
        return
    previous = signal.signal(signal.SIGTERM, stop._forward)
    try:
        yield stop
    finally:
        # None: the handler was not installed from Python (inherited); the default is what it did
        signal.signal(signal.SIGTERM, signal.SIG_DFL if previous is None else previous)
