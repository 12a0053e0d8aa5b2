"""glibc's allocator settings for the processes that train (silos, the SFL server, CLL).

By default glibc hands the freed activations of a training step back to the kernel (it trims the
top of the heap, and blocks over its mmap threshold get mappings of their own that are unmapped
when freed), so the next step faults the same memory in again as fresh zeroed pages: thousands of
page faults and several ms of system time per step. Keeping blocks of up to 32 MiB in the heap and
up to 256 MiB free at its top means a step reuses what the previous one freed: a process's peak
memory is the same, it is only not returned between steps. ``python -m dfl.bench.throughput``
measures both ways (``--no-malloc-tuning``).

The settings travel in ``GLIBC_TUNABLES``, which glibc reads when a process starts, so whatever
starts a training process sets them: ``dfl run`` and ``dfl sfl`` for torchrun (forked or
``--exec``), :mod:`dfl.torchrun` for its fork server and silos (the table runner, the benchmarks
and the tests launch through it), the table runner for CLL, and the benchmarks for the processes
they spawn themselves. A tunable the user's own ``GLIBC_TUNABLES`` names is left as they set it
(glibc's older ``MALLOC_*_`` variables are not read: the tunables take precedence over them);
``DFL_MALLOC_TUNING=0`` leaves the allocator at glibc's defaults. Other C libraries ignore the
variable.
"""

from __future__ import annotations

from collections.abc import Mapping

#: What dfl adds to ``GLIBC_TUNABLES``: blocks up to 32 MiB come from the heap, and up to 256 MiB stay free at
#: its top before glibc returns any of it.
MALLOC_TUNABLES = {"glibc.malloc.mmap_threshold": "33554432", "glibc.malloc.trim_threshold": "268435456"}
#: Set to 0 to start dfl's processes with glibc's own allocator settings.
OPT_OUT = "DFL_MALLOC_TUNING"


def tuned(environ: Mapping[str, str]) -> dict[str, str]:
    """The variables to add to ``environ`` for a process that trains: ``GLIBC_TUNABLES`` with every one of
    :data:`MALLOC_TUNABLES` it does not name already; nothing under ``DFL_MALLOC_TUNING=0``."""
    if environ.get(OPT_OUT, "").strip() == "0":
        return {}
    current = environ.get("GLIBC_TUNABLES", "")
    named = {item.split("=", 1)[0].strip() for item in current.split(":") if item.strip()}
    extra = [f"{key}={value}" for key, value in MALLOC_TUNABLES.items() if key not in named]
    if not extra:
        return {}
    return {"GLIBC_TUNABLES": ":".join([*filter(None, [current]), *extra])}
