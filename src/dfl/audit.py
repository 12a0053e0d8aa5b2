"""Audits a reviewer can switch on for any run: which files a process opened, and what it sent to whom.

    DFL_AUDIT=runs/audit dfl run launch/gaia.yaml     # every dfl process keeps two records, then
    python -m dfl.audit runs/audit                    # per process: bytes sent and received, by op and caller
    python -m dfl.audit runs/audit --under data/      # and which files under data/ each process opened

A process calls :func:`install_from_env` with its name (``silo_03``, ``server``)
at the start of its ``main``; with ``DFL_AUDIT=DIR`` set it then keeps, append-only
and flushed as each entry is made (a process killed later still leaves its
record up to then):

* ``DIR/<name>.files.txt`` (:func:`install_file_audit`): every file or folder the
  process opens, lists, renames or links, once each, as an absolute path with
  symbolic links resolved, one a line.
* ``DIR/<name>.comm.jsonl`` (:func:`install_comm_audit`): one JSON object per call
  of a ``torch.distributed`` function that moves data: the op, the payload size in
  bytes, the peer, the group size and the dfl function that made the call.

What the file audit sees: CPython's audit events (PEP 578, the 3.11 audit events
table) for ``open`` (``open()``, ``io.open``, ``Path.read_bytes``/``read_text``/``open``,
``os.open``, ``np.load`` and ``np.save``, ``torch.load`` and ``torch.save``, ``zipfile``,
and ``io.open_code``, so every Python module imported as well), ``os.listdir``
(``Path.iterdir`` too), ``os.scandir`` (``os.walk``, ``glob``, ``Path.glob``),
``os.rename`` (``os.replace``, ``shutil.move``), ``os.link``, ``os.symlink`` and
``mmap.__new__`` of a file descriptor. dfl's frames are all seen: cv2 decodes from
bytes Python read (``path.read_bytes()``) and the decode cache is opened by
``np.load`` through Python's ``open``. A path is recorded when the call is made,
before it runs, so an open that then fails is in the record too. Paths are made
absolute against the working directory of the moment and resolved with
``os.path.realpath``; an ``open`` of a descriptor is resolved through
``/proc/self/fd`` (Linux). The audit's own record files are opened before it
starts and are not in it.

What it does NOT see:

* opens in C or C++ code that raise no audit event: torch, cv2 and numpy loading
  their shared libraries, ``cv2.imread``/``imwrite``/``VideoCapture`` (dfl uses
  none of them), gloo's and the rendezvous store's sockets;
* calls with no audit event: ``stat``, ``exists``, ``is_file``, ``readlink``,
  ``access``, ``mkdir``, ``remove``, ``chmod``; and reads or writes of a file
  already open (only the open is an event, and it names the file);
* anything before the audit is installed (the interpreter's start-up imports),
  and other processes: a child records only if it installs its own audit (a dfl
  process started with ``DFL_AUDIT`` set does); a forked child inherits the hook
  and writes to the same record;
* the directory a descriptor-relative open is relative to: ``os.open(name,
  dir_fd=fd)`` (``shutil.rmtree``, ``os.fwalk``) is recorded as if ``name`` were
  relative to the working directory (the folder itself is recorded by the
  ``os.scandir`` of that descriptor).

The comm audit replaces the functions on the ``torch.distributed`` module, so every
``dist.X(...)`` call site is covered (all of dfl's; the Mixer posts through its
process group's own methods only while ``dist.isend``/``dist.irecv`` are torch's,
so with the audit on its messages go through the audited functions). It does not see a function
bound before the audit was installed (``from torch.distributed import isend``),
calls made through ``torch.distributed.distributed_c10d`` directly (torch's own
internals: ``all_gather_object`` calling ``all_gather`` is recorded once, as
``all_gather_object``), the rendezvous store (``TCPStore``, which carries
addresses and keys, not tensors) or any socket opened in C++. Calls are recorded
when made, so a receive that never completes is still in the record with the size
of its buffer. ``batch_isend_irecv`` is recorded as its isends and irecvs, and
``dist.P2POp`` becomes a subclass that accepts the audited ``dist.isend``/``dist.irecv``
(torch checks the op by identity).

``bytes`` in a comm record is the size (``numel * element_size``) of the call's data
on this process: the tensor sent or received (``send``, ``recv``, ``isend``,
``irecv``, ``broadcast``, ``reduce``, ``all_reduce``), this process's input
(``all_gather*``, ``gather``, ``all_to_all*``, ``reduce_scatter*``), the scatter
list on the source of a ``scatter`` and the output tensor elsewhere, 0 for a
barrier. For the ``*_object`` functions it is the size of the objects this process
contributes, pickled, and ``null`` where it receives (the size is unknown until the
call is done). ``dtypes`` and ``shapes`` describe the tensors counted, so a reviewer can
check that what crossed is parameter vectors (``float32``) and statistics, never an
image (``uint8``, ``(N, C, H, W)``).
"""

from __future__ import annotations

import argparse
import functools
import inspect
import json
import os
import pickle
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path

from dfl.errors import DflError, run_cli
from dfl.runlog import read_jsonl

#: Set to a folder, it makes every dfl process that calls :func:`install_from_env` keep both records there.
ENV_VAR = "DFL_AUDIT"

# ---------------------------------------------------------------------------------------------------- file audit

#: The audit events that name a file or folder a process opens, lists, moves or links, and the positions of
#: their path arguments (CPython 3.11 audit events table). An int is a file descriptor.
FILE_EVENTS: dict[str, tuple[int, ...]] = {
    "open": (0,),  # open, io.open, io.open_code, os.open: (path, mode, flags)
    "os.listdir": (0,),  # (path); None is the working directory
    "os.scandir": (0,),
    "os.rename": (0, 1),  # (src, dst, src_dir_fd, dst_dir_fd); os.replace raises it too
    "os.link": (0, 1),
    "os.symlink": (0, 1),  # a relative target is recorded against the working directory, not the link's
    "mmap.__new__": (0,),  # (fileno, length, access, offset); -1 is anonymous memory
}


def _fd_path(fd: int) -> str | None:
    """The file an open descriptor refers to, or None (not a file: a socket, a pipe; not Linux)."""
    if fd < 0:
        return None
    try:
        target = os.readlink(f"/proc/self/fd/{fd}")
    except OSError:
        return None
    return target if target.startswith("/") else None


class _FileRecord:
    """The distinct paths one process touched, appended to a text file as they come."""

    def __init__(self, path: str | os.PathLike) -> None:
        self.path = os.path.realpath(path)
        os.makedirs(os.path.dirname(self.path), exist_ok=True)
        self._seen: set[str] = set()  # resolved paths already in the record
        if os.path.exists(self.path):  # a restarted process appends to its predecessor's record
            self._seen = read_files(self.path)
        # absolute paths as given: a repeat costs no realpath (a link re-pointed later is not followed again)
        self._given: set[str] = set()
        self._lock = threading.Lock()
        self._local = threading.local()
        # backslashreplace: a path that is not valid UTF-8 is still written, escaped, rather than dropped
        self._file = open(self.path, "a", encoding="utf-8", errors="backslashreplace")

    def note(self, args: tuple, where: tuple[int, ...]) -> None:
        local = self._local
        if getattr(local, "busy", False):  # nothing below raises a file event, but never recurse if it did
            return
        local.busy = True
        try:
            for i in where:
                if i < len(args):
                    self._note_one(args[i])
        except Exception:  # an exception in an audit hook fails the audited call: the audit must never break a run
            pass
        finally:
            local.busy = False

    def _note_one(self, arg) -> None:
        if isinstance(arg, int):
            path = _fd_path(arg)
            if path is None:
                return
        else:
            path = os.fsdecode("." if arg is None else arg)  # str, bytes or path-like
            if not path.startswith("/"):
                path = os.path.join(os.getcwd(), path)
        if path in self._given:
            return
        self._given.add(path)
        real = os.path.realpath(path)
        with self._lock:
            if real in self._seen:
                return
            self._seen.add(real)
            self._file.write(real.replace("\n", "\\n") + "\n")
            self._file.flush()

    def close(self) -> None:
        with self._lock:
            self._file.close()


_files: _FileRecord | None = None
_hooked = False


def _file_hook(event: str, args: tuple, _events=FILE_EVENTS) -> None:
    """The audit hook. It runs for every audit event of the process (``sys._getframe``, ``id``, ``exec``, ...),
    so it returns after one dict lookup unless the event names a file."""
    if event not in _events:
        return
    record = _files
    if record is not None:
        record.note(args, _events[event])


def install_file_audit(path: str | os.PathLike) -> None:
    """Record every file or folder this process opens or lists from now on in the text file ``path``.

    Each distinct path is appended once, absolute and resolved, and flushed at
    once. Installing again with another path moves the record there; with the
    same path it does nothing. Python cannot remove an audit hook, so
    :func:`uninstall` only makes it inert. See the module docstring for what is
    recorded and what is not.
    """
    global _files, _hooked
    if _files is not None and _files.path == os.path.realpath(path):
        return
    old, _files = _files, None  # no record is active while the new one is opened, so it does not list itself
    if old is not None:
        old.close()
    record = _FileRecord(path)
    if not _hooked:
        sys.addaudithook(_file_hook)
        _hooked = True
    _files = record


def read_files(path: str | os.PathLike) -> set[str]:
    """The paths in a file record; a torn last line (the process killed mid-write) is left out."""
    text = Path(path).read_text(encoding="utf-8", errors="backslashreplace")
    lines = text.split("\n")
    return {line for line in lines[:-1] if line}  # the piece after the last newline is empty or torn


# ---------------------------------------------------------------------------------------------------- comm audit


@dataclass(frozen=True)
class _Op:
    """What a ``torch.distributed`` function moves, in terms of its parameters."""

    payload: tuple[str, ...] = ()  # parameters holding this process's data (tensors, or objects for *_object)
    peer: str | None = None  # the parameter naming the other rank (``dst``/``src``); ``group_<peer>`` is read too
    objects: bool = False  # the payload is Python objects, sized pickled
    member: tuple[str, ...] | None = None  # the payload on a rank other than the root (``peer``), if it differs


#: Every function wrapped, and what it moves (absent ones, in an older or newer torch, are skipped).
OPS: dict[str, _Op] = {
    "send": _Op(("tensor",), "dst"),
    "isend": _Op(("tensor",), "dst"),
    "recv": _Op(("tensor",), "src"),
    "irecv": _Op(("tensor",), "src"),
    "broadcast": _Op(("tensor",), "src"),
    "all_reduce": _Op(("tensor",)),
    "all_reduce_coalesced": _Op(("tensors",)),
    "reduce": _Op(("tensor",), "dst"),
    "all_gather": _Op(("tensor",)),
    "all_gather_into_tensor": _Op(("input_tensor",)),
    "all_gather_single": _Op(("input_tensor",)),
    "_all_gather_base": _Op(("input_tensor",)),
    "all_gather_coalesced": _Op(("input_tensor_list",)),
    "gather": _Op(("tensor",), "dst"),
    "scatter": _Op(("scatter_list",), "src", member=("tensor",)),
    "all_to_all": _Op(("input_tensor_list",)),
    "all_to_all_single": _Op(("input",)),
    "reduce_scatter": _Op(("input_list",)),
    "reduce_scatter_tensor": _Op(("input",)),
    "reduce_scatter_single": _Op(("input",)),
    "_reduce_scatter_base": _Op(("input",)),
    "barrier": _Op(),
    "monitored_barrier": _Op(),
    "all_gather_object": _Op(("obj",), objects=True),
    "gather_object": _Op(("obj",), "dst", objects=True),
    "broadcast_object_list": _Op(("object_list",), "src", objects=True, member=()),
    "scatter_object_list": _Op(("scatter_object_input_list",), "src", objects=True, member=()),
    "send_object_list": _Op(("object_list",), "dst", objects=True),
    "recv_object_list": _Op((), "src", objects=True),
}
#: Point-to-point ops by direction, for :func:`summarise` (``batch_isend_irecv`` is recorded as its isends and irecvs).
SENDS = frozenset({"send", "isend", "send_object_list"})
RECEIVES = frozenset({"recv", "irecv", "recv_object_list"})
#: How far up the stack the dfl caller is looked for.
MAX_FRAMES = 10
_COMPREHENSIONS = frozenset({"<listcomp>", "<dictcomp>", "<setcomp>", "<genexpr>"})
#: A module global listing the code objects of its functions that only pass a call on to ``torch.distributed``
#: (``dfl.comm.PointToPoint``): the record names the function that called them instead.
RELAYS = "__audit_relays__"
#: At most this many tensor shapes per record (an all_to_all over many ranks).
MAX_SHAPES = 8


class _CommRecord:
    """Append-only JSONL, one line per call, flushed per line."""

    def __init__(self, path: str | os.PathLike) -> None:
        self.path = os.path.realpath(path)
        os.makedirs(os.path.dirname(self.path), exist_ok=True)
        self._lock = threading.Lock()
        self._file = open(self.path, "a", encoding="utf-8")

    def write(self, row: dict) -> None:
        line = json.dumps(row) + "\n"
        with self._lock:
            self._file.write(line)
            self._file.flush()

    def close(self) -> None:
        with self._lock:
            self._file.close()


_comm: _CommRecord | None = None
_originals: dict[str, object] = {}  # name on torch.distributed -> what was there before install_comm_audit


def _module_of(frame) -> str:
    """The module a frame runs in; a module run with ``python -m`` is named by its spec, not ``__main__``."""
    g = frame.f_globals
    name = g.get("__name__", "?")
    if name == "__main__":
        spec = g.get("__spec__")
        if spec is not None:
            return spec.name
    return name


def _caller() -> str:
    """``module:qualname`` of the nearest dfl function up the stack (a few frames), else of the direct caller.

    The rule: a call made by dfl code, directly or through a helper outside dfl,
    is attributed to the dfl function; a call from outside dfl (a test, a
    notebook) to the function that made it. A relay (:data:`RELAYS`) is never the caller.
    """
    frame = sys._getframe(1)
    while frame is not None and frame.f_globals is globals():  # this module's wrappers
        frame = frame.f_back
    direct = None
    for _ in range(MAX_FRAMES):
        if frame is None:
            break
        if frame.f_code.co_name in _COMPREHENSIONS:  # the function it runs in is the caller (3.12 inlines them)
            frame = frame.f_back
            continue
        if frame.f_code in frame.f_globals.get(RELAYS, ()):  # a function that only passes the call on
            frame = frame.f_back
            continue
        module = _module_of(frame)
        where = f"{module}:{frame.f_code.co_qualname}"
        if module == "dfl" or module.startswith("dfl."):
            return where
        direct = direct or where
        frame = frame.f_back
    return direct or "?"


def _tensors(value) -> list:
    """The tensors in a parameter value: a tensor, or (nested) lists of them."""
    import torch

    if isinstance(value, torch.Tensor):
        return [value]
    if isinstance(value, (list, tuple)):
        return [t for v in value for t in _tensors(v)]
    return []


def _pickled_size(values: list) -> int | None:
    """The pickled size of objects, as the ``*_object`` functions send them (each on its own), or None."""
    try:
        return sum(len(pickle.dumps(v)) for v in values)
    except Exception:  # an object that cannot be pickled: the call itself will say so
        return None


def _global_peer(params: dict, name: str | None) -> int | None:
    """The peer rank a call names, as a global rank (``group_dst``/``group_src`` mapped through the group)."""
    if name is None:
        return None
    if params.get(name) is not None:
        return int(params[name])
    group_peer = params.get(f"group_{name}")
    if group_peer is None:
        return None
    group = params.get("group")
    if group is None:
        return int(group_peer)
    import torch.distributed as dist

    return int(dist.get_global_rank(group, group_peer))


def _group_facts(group) -> tuple[int | None, int | None]:
    """(this process's global rank, the group's size), or Nones before the process group exists."""
    import torch.distributed as dist

    if not dist.is_initialized():
        return None, None
    return dist.get_rank(), dist.get_world_size(group)


def _describe(name: str, op: _Op, params: dict) -> dict:
    """The record of one call, from its bound arguments."""
    rank, group_size = _group_facts(params.get("group"))
    peer = _global_peer(params, op.peer)
    payload = op.payload if op.member is None or rank is None or rank == peer else op.member
    row: dict = {"op": name, "bytes": 0, "peer": peer, "group_size": group_size, "rank": rank}
    if op.objects:
        objects = []
        for key in payload:
            value = params.get(key)
            objects.extend(value if key.endswith("_list") and isinstance(value, (list, tuple)) else [value])
        row["bytes"] = _pickled_size(objects) if payload else None
        row["objects"] = len(objects) if payload else None
        return row
    tensors = [t for key in payload for t in _tensors(params.get(key))]
    _add_tensors(row, tensors)
    return row


def _add_tensors(row: dict, tensors: list) -> None:
    row["bytes"] = sum(t.numel() * t.element_size() for t in tensors)
    if tensors:
        row["dtypes"] = sorted({str(t.dtype).removeprefix("torch.") for t in tensors})
        row["shapes"] = [list(t.shape) for t in tensors[:MAX_SHAPES]]


def _write(row: dict) -> None:
    record = _comm
    if record is None:  # uninstalled, reached through a reference taken while installed
        return
    row.update(caller=_caller(), pid=os.getpid(), t=time.time())
    try:
        record.write(row)
    except (OSError, ValueError):  # a full disk or a closed record must not stop the federation
        pass


def _wrap(name: str, fn: Callable, op: _Op) -> Callable:
    """``fn`` recording each call before it runs (a call that then fails or hangs is in the record)."""
    names = list(inspect.signature(fn).parameters)

    @functools.wraps(fn)
    def audited(*args, **kwargs):
        if _comm is not None:
            try:
                row = _describe(name, op, {**dict(zip(names, args)), **kwargs})
            except Exception as exc:  # arguments the real function will refuse: still a call, unsized
                row = {"op": name, "bytes": None, "error": f"{type(exc).__name__}: {exc}"}
            _write(row)
        return fn(*args, **kwargs)

    audited._dfl_audit = True
    return audited


def _unwrap(fn):
    return fn.__wrapped__ if getattr(fn, "_dfl_audit", False) else fn


def _wrap_batch(fn: Callable) -> Callable:
    """``batch_isend_irecv``, recording each of its isends and irecvs (torch runs them through its own
    ``isend``/``irecv``, which the audit does not see)."""
    from torch.distributed import distributed_c10d as c10d

    @functools.wraps(fn)
    def audited(p2p_op_list):
        if _comm is not None:
            for p2p in p2p_op_list if isinstance(p2p_op_list, list) else []:
                try:
                    name = "isend" if _unwrap(p2p.op) is c10d.isend else "irecv"
                    row = {"op": name, "bytes": 0, "peer": p2p.peer, "batch": True}
                    row["rank"], row["group_size"] = _group_facts(p2p.group)
                    _add_tensors(row, _tensors(p2p.tensor))
                except Exception as exc:
                    row = {"op": "batch_isend_irecv", "bytes": None, "error": f"{type(exc).__name__}: {exc}"}
                _write(row)
        return fn(p2p_op_list)

    audited._dfl_audit = True
    return audited


def _audited_p2pop(base: type) -> type:
    """``P2POp`` accepting the audited ``dist.isend``/``dist.irecv``: torch checks ``op`` by identity."""

    class P2POp(base):
        def __new__(cls, op, *args, **kwargs):
            return super().__new__(cls, _unwrap(op), *args, **kwargs)

        def __init__(self, op, *args, **kwargs):
            super().__init__(_unwrap(op), *args, **kwargs)

    P2POp.__doc__, P2POp.__module__, P2POp.__qualname__ = base.__doc__, base.__module__, base.__qualname__
    P2POp._dfl_audit = True
    return P2POp


def install_comm_audit(path: str | os.PathLike) -> None:
    """Record every data-moving ``torch.distributed`` call of this process from now on in the JSONL file ``path``.

    Each record: ``op``, ``bytes`` (see the module docstring), ``peer`` (the
    global rank of ``dst``/``src``, or null), ``group_size``, ``rank`` (this
    process), ``caller`` (``module:qualname``, the nearest dfl function up the
    stack, else the direct caller), ``pid``, ``t`` (Unix time), and for tensors
    ``dtypes`` and ``shapes``; ``objects`` for the ``*_object`` functions,
    ``batch`` for the parts of a ``batch_isend_irecv``. Installing again wraps
    nothing twice; another path moves the record there.
    """
    global _comm
    import torch.distributed as dist

    if _comm is not None and _comm.path == os.path.realpath(path):
        return
    old, _comm = _comm, _CommRecord(path)
    if old is not None:
        old.close()
    if _originals:
        return
    for name, op in OPS.items():
        fn = getattr(dist, name, None)
        if fn is not None and not getattr(fn, "_dfl_audit", False):
            _originals[name] = fn
            setattr(dist, name, _wrap(name, fn, op))
    if not getattr(dist.batch_isend_irecv, "_dfl_audit", False):
        _originals["batch_isend_irecv"] = dist.batch_isend_irecv
        dist.batch_isend_irecv = _wrap_batch(dist.batch_isend_irecv)
    if not getattr(dist.P2POp, "_dfl_audit", False):
        _originals["P2POp"] = dist.P2POp
        dist.P2POp = _audited_p2pop(dist.P2POp)


def uninstall() -> None:
    """Undo both audits (for tests): ``torch.distributed`` gets its functions back, both records are closed.

    The file audit's hook stays registered (Python cannot remove one) but records nothing.
    """
    global _comm, _files
    if _originals:
        import torch.distributed as dist

        for name, fn in _originals.items():
            setattr(dist, name, fn)
        _originals.clear()
    for record in (_comm, _files):
        if record is not None:
            record.close()
    _comm = _files = None


def install_from_env(name: str) -> None:
    """With ``DFL_AUDIT=DIR`` set, keep ``DIR/<name>.comm.jsonl`` and ``DIR/<name>.files.txt``; else do nothing.

    Call it first thing in a process's ``main``: what happens before is not seen.

    Args:
        name: The process, e.g. ``silo_03`` or ``server``; a file name, no folders.
    """
    folder = os.environ.get(ENV_VAR)
    if not folder:
        return
    if not name or os.sep in name or name in (".", ".."):
        raise ValueError(f"audit name {name!r} must be a plain file name, like silo_03")
    install_comm_audit(Path(folder) / f"{name}.comm.jsonl")  # first, so the file record does not list it
    install_file_audit(Path(folder) / f"{name}.files.txt")


# ---------------------------------------------------------------------------------------------------- reading


def read_comm(path: str | os.PathLike) -> list[dict]:
    """Every complete record of a comm record file, in call order (a torn last line is left out)."""
    return read_jsonl(path)


@dataclass
class OpTotal:
    """Calls of one op from one caller, and the bytes they moved (unsized calls count as 0)."""

    count: int = 0
    bytes: int = 0


@dataclass
class ProcessSummary:
    """What one process's audit records add up to.

    Attributes:
        sent_bytes: Point-to-point bytes sent (``send``, ``isend``, batched or not, ``send_object_list``).
        received_bytes: Point-to-point bytes received into (``recv``, ``irecv``; ``recv_object_list`` is unsized).
        sent_to: Point-to-point bytes sent, by peer rank.
        received_from: Point-to-point bytes received, by peer rank (-1: from any source).
        calls: ``(op, caller)`` to the count and bytes of its calls, collectives included.
        unsized: Calls whose size is unknown (objects received, calls that failed to describe).
        files: Distinct paths in the file record, or None without one.
    """

    sent_bytes: int = 0
    received_bytes: int = 0
    sent_to: dict[int, int] = field(default_factory=dict)
    received_from: dict[int, int] = field(default_factory=dict)
    calls: dict[tuple[str, str], OpTotal] = field(default_factory=dict)
    unsized: int = 0
    files: int | None = None


def summarise_records(rows: list[dict]) -> ProcessSummary:
    """Add up one process's comm records."""
    out = ProcessSummary()
    for row in rows:
        op, size = row.get("op", "?"), row.get("bytes")
        if size is None:
            out.unsized += 1
        size = int(size or 0)
        total = out.calls.setdefault((op, row.get("caller", "?")), OpTotal())
        total.count += 1
        total.bytes += size
        peer = -1 if row.get("peer") is None else int(row["peer"])
        if op in SENDS:
            out.sent_bytes += size
            out.sent_to[peer] = out.sent_to.get(peer, 0) + size
        elif op in RECEIVES:
            out.received_bytes += size
            out.received_from[peer] = out.received_from.get(peer, 0) + size
    return out


def _records(folder: Path, suffix: str) -> dict[str, Path]:
    return {p.name[: -len(suffix)]: p for p in sorted(folder.glob(f"*{suffix}"))}


def summarise(folder: str | os.PathLike) -> dict[str, ProcessSummary]:
    """Per process (``silo_03``, ``server``), the summary of the records in an audit folder."""
    folder = Path(folder)
    comm, files = _records(folder, ".comm.jsonl"), _records(folder, ".files.txt")
    out = {}
    for name in sorted(comm.keys() | files.keys()):
        out[name] = summarise_records(read_comm(comm[name])) if name in comm else ProcessSummary()
        if name in files:
            out[name].files = len(read_files(files[name]))
    return out


def _by_peer(totals: dict[int, int]) -> str:
    return ", ".join(f"{'any' if k < 0 else k}: {v:,}" for k, v in sorted(totals.items())) or "-"


def format_summary(summaries: dict[str, ProcessSummary]) -> str:
    """The summary as tables: one line per process, then per process its calls by op and caller."""
    lines = [f"{'process':<12} {'p2p sent B':>14} {'p2p received B':>15} {'calls':>7} {'unsized':>8} {'files':>7}"]
    for name, s in summaries.items():
        calls = sum(t.count for t in s.calls.values())
        files = "-" if s.files is None else str(s.files)
        lines.append(f"{name:<12} {s.sent_bytes:>14,} {s.received_bytes:>15,} {calls:>7} {s.unsized:>8} {files:>7}")
    for name, s in summaries.items():
        if not s.calls:
            continue
        lines += ["", f"{name}  (p2p bytes to ranks {_by_peer(s.sent_to)}; from ranks {_by_peer(s.received_from)})",
                  f"  {'op':<24} {'caller':<48} {'calls':>7} {'bytes':>16}"]
        for (op, caller), t in sorted(s.calls.items()):
            lines.append(f"  {op:<24} {caller:<48} {t.count:>7} {t.bytes:>16,}")
    return "\n".join(lines)


def _as_json(summaries: dict[str, ProcessSummary]) -> dict:
    out = {}
    for name, s in summaries.items():
        d = asdict(s)
        d["calls"] = [{"op": op, "caller": caller, **asdict(t)} for (op, caller), t in sorted(s.calls.items())]
        out[name] = d
    return out


def files_under(folder: Path, root: Path) -> dict[str, list[str]]:
    """Per process, the recorded paths that are ``root`` or inside it."""
    prefix = os.path.realpath(root)
    return {name: sorted(p for p in read_files(path) if p == prefix or p.startswith(prefix.rstrip("/") + "/"))
            for name, path in _records(folder, ".files.txt").items()}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m dfl.audit", formatter_class=argparse.RawDescriptionHelpFormatter,
        description="Summarise the audit records of a run started with DFL_AUDIT=DIR: per process, the bytes it "
                    "sent and received point-to-point, its torch.distributed calls by op and caller, and how many "
                    "files it opened or listed.",
        epilog="examples:\n  DFL_AUDIT=runs/audit dfl run launch/gaia.yaml\n  python -m dfl.audit runs/audit\n"
               "  python -m dfl.audit runs/audit --under data/   # which data files each process opened")
    parser.add_argument("dir", type=Path, metavar="DIR",
                        help="the DFL_AUDIT folder: <name>.comm.jsonl and <name>.files.txt per process")
    parser.add_argument("--under", type=Path, metavar="PATH",
                        help="also list, per process, every recorded file or folder inside PATH (e.g. the data root)")
    parser.add_argument("--json", action="store_true", help="print the summary as one JSON object instead")
    args = parser.parse_args(argv)
    if not args.dir.is_dir():
        raise DflError(f"{args.dir}: no such folder (give the folder DFL_AUDIT named)")
    summaries = summarise(args.dir)
    if not summaries:
        raise DflError(f"{args.dir}: no audit records (*.comm.jsonl, *.files.txt) in it")
    under = files_under(args.dir, args.under) if args.under is not None else None
    if args.json:
        print(json.dumps({"processes": _as_json(summaries), **({"under": under} if under is not None else {})},
                         indent=2))
        return 0
    print(format_summary(summaries))
    for name, paths in (under or {}).items():
        print(f"\n{name}: {len(paths)} under {args.under}", *(f"  {p}" for p in paths), sep="\n")
    return 0


if __name__ == "__main__":
    run_cli(main)
