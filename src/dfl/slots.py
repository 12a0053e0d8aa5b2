"""Compute slots: at most K silos of one host run their local steps at the same time.

Eleven silo processes on two cores all want a core when a round starts. Left to
the scheduler, each runs a few milliseconds, is switched out for another, and
comes back to caches the others have filled. With ``runtime.compute_slots`` set
(``auto``: one slot per core where the silos outnumber the cores, or a count),
a host's silos share a counting semaphore: a silo takes a slot for its local
steps and gives it back before it exchanges, so the steps that run, run alone on
their core, and the others sleep until a slot is free. Only the order of the
silos' compute changes; what each computes, and the emulated clock (which counts
CPU time, or the configured Tc), do not. The time a silo waits for a slot is
logged as ``slot_wait_s``. It is off by default (0): on the 2-core machine dfl is
developed on it saved about 3% of CPU per FADNet step and gained no throughput
(interleaved runs, README), the waits offsetting the saving.

The semaphore is a POSIX named one (``sem_open``, glibc through ctypes), made by
each host's first silo and opened by the others during set-up; once every silo
holds it (the first round), its name is removed, so nothing is left in ``/dev/shm``
however the run ends later. A run that fails during set-up, before that, leaves
its 32-byte ``/dev/shm/sem.dfl-*`` behind (harmless; a later run with the same
name replaces it). A silo never holds a slot while it communicates, so a slot cannot wait on
a slot. A silo killed while holding one would leave the others a slot short,
until its neighbours' deadlines end the run; and a wait for a slot longer than
``comm.timeout_s`` runs the steps without one (logged), so no silo can be held
up for good.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import errno
import hashlib
import logging
import math
import os
import time

log = logging.getLogger(__name__)

_O_CREAT, _O_EXCL = os.O_CREAT, os.O_EXCL


class _Timespec(ctypes.Structure):
    _fields_ = [("tv_sec", ctypes.c_long), ("tv_nsec", ctypes.c_long)]


def _libc() -> ctypes.CDLL | None:
    """The C library with its semaphore functions typed, or None where it has none (not Linux/glibc)."""
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or None, use_errno=True)
        fns = (libc.sem_open, libc.sem_timedwait, libc.sem_post, libc.sem_close, libc.sem_unlink)
    except (OSError, AttributeError):
        return None
    sem_open, sem_timedwait, sem_post, sem_close, sem_unlink = fns
    sem_open.restype = ctypes.c_void_p
    sem_open.argtypes = [ctypes.c_char_p, ctypes.c_int, ctypes.c_uint, ctypes.c_uint]
    sem_timedwait.argtypes = [ctypes.c_void_p, ctypes.POINTER(_Timespec)]
    for fn in (sem_post, sem_close):
        fn.argtypes = [ctypes.c_void_p]
    sem_unlink.argtypes = [ctypes.c_char_p]
    return libc


def host_cores() -> int:
    """Cores this process may run on (its affinity mask, which containers and ``taskset`` narrow)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return os.cpu_count() or 1


def resolve(setting: int | str, silos_on_host: int, cores: int | None = None) -> int:
    """Slots for ``train.compute_slots``: 0 (no semaphore) or how many silos may compute at once.

    ``auto`` is one slot per core where the host's silos outnumber its cores, else 0 (each
    silo has a core of its own, nothing to share); an integer is taken as given, 0 turning it off.
    """
    cores = host_cores() if cores is None else cores
    if setting == "auto":
        return cores if silos_on_host > cores else 0
    return int(setting) if int(setting) < silos_on_host else 0


def semaphore_name(run_dir: str, master: str, attempt: str) -> str:
    """One name per run directory, rendezvous and torchrun attempt, short enough for any system."""
    key = f"{os.path.abspath(run_dir)}|{master}|{attempt}".encode()
    return "/dfl-" + hashlib.sha1(key).hexdigest()[:20]


class ComputeSlots:
    """One silo's handle on its host's slot semaphore.

    Args:
        name: The semaphore's name (:func:`semaphore_name`), the same on every silo of the host.
        slots: Its size, used by the creator.
        create: This silo makes it (the host's first silo), replacing any stale one of that name;
            the others open it after a barrier.
        timeout_s: The longest :meth:`acquire` waits before the steps run without a slot.
    """

    def __init__(self, name: str, slots: int, *, create: bool, timeout_s: float) -> None:
        libc = _libc()
        if libc is None:
            raise OSError(errno.ENOSYS, "POSIX named semaphores are not available")
        self._libc, self.name, self.slots, self.timeout_s = libc, name, slots, timeout_s
        raw = name.encode()
        if create:
            libc.sem_unlink(raw)  # a stale one (an earlier run killed before it removed the name)
            handle = libc.sem_open(raw, _O_CREAT | _O_EXCL, 0o600, slots)
        else:
            handle = libc.sem_open(raw, 0, 0, 0)
        if handle in (None, ctypes.c_void_p(-1).value):
            err = ctypes.get_errno()
            raise OSError(err, f"sem_open {name}: {os.strerror(err)}")
        self._sem = handle
        self._held = False
        self._linked = True

    def acquire(self) -> float:
        """Take a slot; return the seconds waited for it."""
        t0 = time.monotonic()
        deadline = time.time() + self.timeout_s
        spec = _Timespec(int(deadline), int((deadline - math.floor(deadline)) * 1e9))
        while self._libc.sem_timedwait(self._sem, ctypes.byref(spec)) != 0:
            err = ctypes.get_errno()
            if err == errno.EINTR:
                continue
            if err == errno.ETIMEDOUT:
                log.warning("no compute slot free after %g s (%s): running this round's steps without one",
                            self.timeout_s, self.name)
                return time.monotonic() - t0
            raise OSError(err, f"sem_timedwait {self.name}: {os.strerror(err)}")
        self._held = True
        return time.monotonic() - t0

    def release(self) -> None:
        """Give the slot back (nothing if :meth:`acquire` ran without one)."""
        if self._held:
            self._held = False
            self._libc.sem_post(self._sem)

    def unlink(self) -> None:
        """Remove the name once every silo has opened it; the handles stay usable."""
        if self._linked:
            self._linked = False
            self._libc.sem_unlink(self.name.encode())

    def close(self) -> None:
        self.release()
        if self._sem is not None:
            self._libc.sem_close(self._sem)
            self._sem = None


def plan(setting: int | str, run_dir: str, world: int) -> tuple[int, str, bool]:
    """``(slots, name, first)`` for this silo under torchrun: the host's slot count (0: none), the
    semaphore's name, and whether this silo is the host's first (which makes it)."""
    silos_on_host = int(os.environ.get("LOCAL_WORLD_SIZE", world))
    master = f"{os.environ.get('MASTER_ADDR', '')}:{os.environ.get('MASTER_PORT', '')}"
    name = semaphore_name(run_dir, master, os.environ.get("TORCHELASTIC_RESTART_COUNT", "0"))
    return resolve(setting, silos_on_host), name, int(os.environ.get("LOCAL_RANK", "0")) == 0


def open_slots(name: str, slots: int, *, create: bool, timeout_s: float) -> ComputeSlots | None:
    """:class:`ComputeSlots`, or None (logged) where the system cannot make or open the semaphore."""
    try:
        return ComputeSlots(name, slots, create=create, timeout_s=timeout_s)
    except OSError as exc:
        log.warning("compute slots off: %s", exc)
        return None
