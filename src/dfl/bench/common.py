"""Shared pieces of the benchmarks: start a federation, read what it wrote."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from dfl import allocator, assets, topology
from dfl.errors import DflError
from dfl.runlog import read_jsonl

#: The base run config (launch/demo.yaml, packaged with dfl so an installed wheel has it too).
BASE_CONFIG = assets.path("launch", "demo.yaml")


def federation(topo_name: str, sets: dict, run_dir: Path, *, method: str = "dfl", config: Path | None = None,
               fork: bool = True) -> float:
    """Train one federation on this machine (``dfl.silo``, or ``dfl.sfl`` with a server) and
    return the seconds the whole launch took. ``sets`` are overrides of ``config``
    (default :data:`BASE_CONFIG`); ``fork``: silos forked by :mod:`dfl.torchrun` as ``dfl run``
    starts them, else plain torchrun (a fresh interpreter each)."""
    n = topology.load(topo_name).num_silos + (1 if method == "sfl" else 0)
    module = "dfl.sfl" if method == "sfl" else "dfl.silo"
    launcher = "dfl.torchrun" if fork else "torch.distributed.run"
    cmd = [sys.executable, "-m", launcher, "--standalone", "--nproc-per-node", str(n), "-m", module,
           "--config", str(config or BASE_CONFIG), "--overwrite"]  # a benchmark rerun replaces its own earlier run
    for k, v in {"topology.name": topo_name, "output.dir": str(run_dir), "output.log_every": 0, **sets}.items():
        cmd += ["--set", f"{k}={v}"]
    t0 = time.monotonic()
    env = {**os.environ, "OMP_NUM_THREADS": "1", "GLOO_SOCKET_IFNAME": "lo"}
    proc = subprocess.run(cmd, capture_output=True, text=True, env={**env, **allocator.tuned(env)})  # as dfl run
    if proc.returncode != 0:
        lines = [line for line in proc.stderr.splitlines() if "error" in line.lower()]
        raise DflError(f"{topo_name} {method}: federation failed: {lines[0] if lines else proc.stderr[-300:]}")
    return time.monotonic() - t0


def silo_rows(run_dir: Path) -> list[list[dict]]:
    """Each silo's per-round rows, in silo order."""
    return [read_jsonl(p) for p in sorted((Path(run_dir) / "silos").glob("silo_*.jsonl"))]


def column(rows: list[list[dict]], key: str) -> np.ndarray:
    """``key`` as a (silos, rounds) array."""
    return np.array([[r[key] for r in silo] for silo in rows])


def synth_sets(root: Path, *, input_size: int, frames: int, test_frames: int = 200) -> dict:
    return {"data.format": "synth", "data.root": str(root), "data.input_size": input_size,
            "data.synth_frames": frames, "data.synth_test_frames": test_frames}


def _cpu_model(cpuinfo: Path) -> str | None:
    """The first ``model name`` of a /proc/cpuinfo, or None."""
    try:
        for line in cpuinfo.read_text().splitlines():
            key, _, value = line.partition(":")
            if key.strip() == "model name" and value.strip():
                return value.strip()
    except OSError:
        pass
    return None


def _last_cache(cache_dir: Path) -> str | None:
    """The largest cache level of CPU 0 as Linux lists it (``/sys/devices/system/cpu/cpu0/cache``), e.g.
    ``32 MB L3``, or None where it does not."""
    best = None
    for index in sorted(cache_dir.glob("index*")):
        try:
            level = int((index / "level").read_text())
            size = (index / "size").read_text().strip()
        except (OSError, ValueError):
            continue
        if best is None or level > best[0]:
            best = level, size
    if best is None:
        return None
    level, size = best
    if size.endswith("K") and size[:-1].isdigit():  # Linux gives KiB
        kib = int(size[:-1])
        size = f"{kib / 1024:g} MB" if kib >= 1024 else f"{kib} KB"
    return f"{size} L{level}"


def machine(*, cpuinfo: Path = Path("/proc/cpuinfo"),
            cache_dir: Path = Path("/sys/devices/system/cpu/cpu0/cache")) -> str:
    """The machine a benchmark ran on, for the line above its results: cores, and where Linux tells them the
    CPU model and its last-level cache (exchange and throughput figures move with the cache, so runs on
    different days compare only when this line matches)."""
    parts = [f"{os.cpu_count()} cores"]
    parts += [x for x in (_cpu_model(cpuinfo), _last_cache(cache_dir)) if x]
    return ", ".join(parts)


def report(rows: list[dict], format_rows, heading: str, out: Path | None) -> None:
    """Print the result table under a line naming the machine, and save the rows as JSON."""
    import json

    where = machine()
    print(f"\n{where}; {heading}\n")
    print(format_rows(rows))
    if out:
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(json.dumps([{**row, "machine": where} for row in rows], indent=2))  # figures with their machine
