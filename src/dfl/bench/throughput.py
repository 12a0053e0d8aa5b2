"""Training throughput: dfl's one-process-per-silo runtime against the machine's limit and a one-process simulation.

    python -m dfl.bench.throughput [--topology gaia] [--rounds 30] [--input-size 64] [--model fadnet]

Everything is measured in one run, on the same synthetic frames, model, input size, normalisation, batch size,
optimiser and local step (:meth:`dfl.dpasgd.LocalTrainer.step`), and reported as training samples per second of
all processes together (start-up, warm-up and evaluation excluded):

* the physical limit (:func:`physical_limit`): as many processes as cores, one thread each, every one stepping
  its own model alone (no exchange, nothing to wait for), started together for a fixed time, their rates summed;
  measured right before and right after the federation, whose ratio uses their mean (:func:`bracket`), so a
  machine that speeds up or slows down during the run shows as the limit's drift instead of skewing the ratio;
* the same with one process per silo: what sharing the cores between that many processes costs by itself;
* dfl's federation with links off (:func:`multiprocess`), from the silos' own wall clocks, and again with
  compute slots (``runtime.compute_slots: auto``, :mod:`dfl.slots`: one per core, the silos taking turns);
* the sequential simulation of the reference studies (:func:`simulate`): step silo 0, step silo 1, ..., then
  ``X <- A X``, in one process with torch's default thread count, as such a script would run.

It prints the ratios dfl / limit and dfl / simulation, then where the federation's time goes
(:func:`time_split`, from ``silos/silo_NN.jsonl``: compute on a core, compute waiting for a core, waiting for
neighbours, the rest) and how the machine's core-seconds were spent while it trained (:class:`Probe`: the
silos' training steps, their other threads and work, other processes, idle), and warns when other jobs took
a noticeable share of the cores (the ratios then mean little).

Every process it starts gets the same launch settings: glibc's allocator told to keep freed memory, as
``dfl run`` starts its silos (:mod:`dfl.allocator`; ``--no-malloc-tuning`` for glibc's defaults) and, with
``--slice-ms``, a longer scheduler
time slice. dfl / limit then divides cleanly into the share of the cores spent in training steps and the
step's CPU cost alone against in the federation; both are printed.
"""

from __future__ import annotations

import argparse
import contextlib
import ctypes
import json
import logging
import multiprocessing as mp
import os
import platform
import queue
import re
import resource
import tempfile
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import psutil
import torch

from dfl import allocator, delay, mixing, overlay, slots, topology
from dfl.bench.common import BASE_CONFIG, column, federation, machine, silo_rows, synth_sets
from dfl.config import load_config
from dfl.data import Frames, load_frames, partition
from dfl.dpasgd import LocalTrainer
from dfl.errors import DflError, run_cli
from dfl.flat import FlatMessage, flatten_into
from dfl.models import build
from dfl.silodata import prepare_data

log = logging.getLogger(__name__)

#: The target of the issue that introduced the limit: dfl should reach this share of it.
TARGET = 0.85
#: Thread-pool sizes for every process that steps a model alone: one thread, as each silo runs
#: (``dfl.silo`` calls ``torch.set_num_threads(1)``); set before torch is imported in a spawned child.
ONE_THREAD = {"OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


# ------------------------------------------------------------------ launch settings

def malloc_env(tuning: bool) -> dict[str, str]:
    """The allocator settings every process of the benchmark starts with: dfl's (:mod:`dfl.allocator`, what
    ``dfl run`` gives its silos) or, without ``tuning``, glibc's defaults for all of them (the federation's
    launcher is told not to add dfl's)."""
    return allocator.tuned(os.environ) if tuning else {allocator.OPT_OUT: "0"}


class SchedAttr(ctypes.Structure):
    """Linux's ``struct sched_attr`` (``sched_setattr(2)``)."""

    _fields_ = [("size", ctypes.c_uint32), ("sched_policy", ctypes.c_uint32), ("sched_flags", ctypes.c_uint64),
                ("sched_nice", ctypes.c_int32), ("sched_priority", ctypes.c_uint32),
                ("sched_runtime", ctypes.c_uint64), ("sched_deadline", ctypes.c_uint64),
                ("sched_period", ctypes.c_uint64), ("sched_util_min", ctypes.c_uint32),
                ("sched_util_max", ctypes.c_uint32)]


#: ``sched_setattr``'s system call number, by machine.
SYS_SCHED_SETATTR = {"x86_64": 314, "aarch64": 274}


def time_slice_ms() -> float | None:
    """This thread's time slice under the fair scheduler, from ``/proc/thread-self/sched`` (None if not shown)."""
    with contextlib.suppress(OSError):
        for line in Path("/proc/thread-self/sched").read_text().splitlines():
            if line.startswith("se.slice"):
                return int(line.split(":")[1]) / 1e6
    return None


def set_time_slice(ms: float) -> float | None:
    """Ask the fair scheduler for ``ms`` millisecond time slices for this thread, and so for every process it
    starts afterwards (they inherit it); return the slice in force, None where the kernel shows none.

    Linux 6.12+ (EEVDF) takes a custom slice, 0.1 to 100 ms, as ``sched_runtime`` of ``SCHED_OTHER``; older
    kernels ignore or refuse it, and then nothing changes. Nothing needs privileges: it only makes this run's
    own processes run longer before the scheduler switches to another runnable one.

    A diagnostic, off by default: on 2 cores with FADNet 64x64, 50 ms slices (against the kernel's 1.4 ms) let
    eleven independent processes step as fast as two, so the per-step slowdown of sharing cores is the
    switching; dfl's federation gained nothing from them, as its exchange then cost more CPU.
    """
    number = SYS_SCHED_SETATTR.get(platform.machine())
    if number is not None and ms > 0:
        attr = SchedAttr(size=ctypes.sizeof(SchedAttr), sched_policy=os.SCHED_OTHER,
                         sched_nice=os.getpriority(os.PRIO_PROCESS, 0), sched_runtime=int(ms * 1e6))
        libc = ctypes.CDLL(None, use_errno=True)
        if libc.syscall(number, 0, ctypes.byref(attr), 0) != 0:
            log.warning("could not set a %g ms time slice: %s", ms, os.strerror(ctypes.get_errno()))
    return time_slice_ms()


# ------------------------------------------------------------------ the silos' local step, outside dfl


def silo_frames(data: Path, input_size: int, silos: int) -> list[Frames]:
    """Every silo's training frames, split as the federation splits them (``by_sequence``, seed 0)."""
    train = load_frames(data / "training", fmt="dronet", size=(input_size, input_size))
    return [train.subset(p) for p in partition(train, silos, method="by_sequence", seed=0)]


def make_trainer(model_name: str, norm: str, frames: Frames, *, input_size: int, batch_size: int,
                 rank: int) -> tuple[LocalTrainer, FlatMessage]:
    """Silo ``rank``'s model (the federation's seed-0 initialisation, flat parameters) and its local step."""
    torch.manual_seed(0)
    model = build(model_name, (1, input_size, input_size), norm)
    msg = flatten_into(model)
    return LocalTrainer(model, frames, batch_size=batch_size, lr=1e-3, seed=rank), msg


@dataclass(frozen=True)
class StepJob:
    """What one limit process does: silo ``rank``'s local step on its frames, for ``seconds``."""

    model: str
    norm: str
    data: str
    input_size: int
    batch_size: int
    silos: int
    rank: int
    seconds: float
    warmup_steps: int


def step_alone(job: StepJob, barrier, results) -> None:
    """Child process: warm up, wait for the others, then step for ``job.seconds``; put what it measured."""
    torch.set_num_threads(1)
    frames = silo_frames(Path(job.data), job.input_size, job.silos)[job.rank]
    trainer, _ = make_trainer(job.model, job.norm, frames, input_size=job.input_size, batch_size=job.batch_size,
                              rank=job.rank)
    for _ in range(job.warmup_steps):  # first steps allocate and pick kernels: not the steady state
        trainer.step()
    barrier.wait(timeout=600)
    use0, cpu0, t0 = resource.getrusage(resource.RUSAGE_SELF), time.thread_time(), time.monotonic()
    steps, t1 = 0, t0
    while t1 - t0 < job.seconds:
        trainer.step()
        steps += 1
        t1 = time.monotonic()
    use1 = resource.getrusage(resource.RUSAGE_SELF)
    results.put({"rank": job.rank, "steps": steps, "wall_s": t1 - t0, "cpu_s": time.thread_time() - cpu0,
                 "start": t0, "end": t1, "voluntary_switches": use1.ru_nvcsw - use0.ru_nvcsw,
                 "involuntary_switches": use1.ru_nivcsw - use0.ru_nivcsw})


@contextlib.contextmanager
def environ(**values: str):
    """Set environment variables for what starts inside the block (spawned children inherit them)."""
    old = {k: os.environ.get(k) for k in values}
    os.environ.update(values)
    try:
        yield
    finally:
        for k, v in old.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def collect(procs: list, results, timeout_s: float) -> list[dict]:
    """One result per process; a child that dies, or a run past ``timeout_s``, is an error (the rest are ended)."""
    rows: list[dict] = []
    deadline = time.monotonic() + timeout_s
    try:
        while len(rows) < len(procs):
            try:
                rows.append(results.get(timeout=1.0))
            except queue.Empty:
                dead = [p.exitcode for p in procs if p.exitcode not in (None, 0)]
                if dead or time.monotonic() > deadline:
                    raise DflError(f"limit measurement: a stepping process failed (exit codes {dead})" if dead
                                   else f"limit measurement: no result within {timeout_s:g} s") from None
    finally:
        for p in procs:
            p.join(timeout=30)
            if p.is_alive():
                p.terminate()
    return sorted(rows, key=lambda r: r["rank"])


def physical_limit(model_name: str, data: Path, *, processes: int, silos: int, input_size: int, batch_size: int,
                   norm: str = "group", seconds: float = 10.0, warmup_steps: int = 3) -> dict:
    """Samples per second of ``processes`` processes each stepping its own model alone, started together.

    Process k trains silo ``k % silos``'s frames with the federation's model and local step, one thread, for
    ``seconds`` after every process has warmed up (a barrier starts them together). Nothing is exchanged and
    nothing waits, so with one process per core this is what the machine can train; the federation's
    samples per second against it is the share dfl achieves.

    Returns:
        ``samples_per_s`` (summed), ``processes``, ``step_ms`` (mean CPU ms per step), ``cpu_share`` (mean CPU
        seconds per wall second of a process), ``overlap`` (the share of the longest process's time that all
        of them were stepping at once), context switches per process-second, and the ``per_process`` rows.
    """
    ctx = mp.get_context("spawn")  # a fresh interpreter each: no torch state forked from this process
    barrier, results = ctx.Barrier(processes), ctx.Queue()
    jobs = [StepJob(model_name, norm, str(data), input_size, batch_size, silos, k % silos, seconds, warmup_steps)
            for k in range(processes)]
    with Probe() as probe:  # to tell whether other jobs took cores from it
        with environ(**ONE_THREAD):
            procs = [ctx.Process(target=step_alone, args=(job, barrier, results), daemon=True) for job in jobs]
            for p in procs:
                p.start()
        rows = collect(procs, results, timeout_s=600 + 10 * seconds)
    return {**summarise_limit(rows, batch_size), "other_processes": others_share(probe, rows)}


def bracket(before: dict, after: dict) -> dict:
    """The limit for a federation timed between two limit runs: their mean rate and step time, both rates and
    the drift (after / before - 1); the quiet-machine diagnostics are the worse of the two."""
    rates = before["samples_per_s"], after["samples_per_s"]
    others = [x for x in (before.get("other_processes"), after.get("other_processes")) if x is not None]
    return {**after, "samples_per_s": sum(rates) / 2, "step_ms": (before["step_ms"] + after["step_ms"]) / 2,
            "before_samples_per_s": rates[0], "after_samples_per_s": rates[1], "drift": rates[1] / rates[0] - 1,
            "cpu_share": min(before["cpu_share"], after["cpu_share"]), "other_processes": max(others, default=None),
            "per_process_before": before["per_process"]}


def others_share(probe: Probe, rows: list[dict]) -> float | None:
    """The share of the machine's core-seconds that processes other than the limit's used while all of them
    stepped (None if the probe missed the window)."""
    to_unix = time.time() - time.monotonic()  # the children's stamps are monotonic, a clock of the whole machine
    t0, t1 = max(r["start"] for r in rows), min(r["end"] for r in rows)
    win = probe.window(t0 + to_unix, t1 + to_unix, 0) if t1 > t0 else None
    if win is None:
        return None
    ours = sum(r["cpu_s"] * (t1 - t0) / r["wall_s"] for r in rows)
    return max(0.0, win["busy_s"] - ours) / (os.cpu_count() * win["seconds"])


def summarise_limit(rows: list[dict], batch_size: int) -> dict:
    """The summed rate and the diagnostics of :func:`physical_limit` from its per-process rows."""
    rates = [r["steps"] * batch_size / r["wall_s"] for r in rows]
    together = min(r["end"] for r in rows) - max(r["start"] for r in rows)
    longest = max(r["end"] for r in rows) - min(r["start"] for r in rows)
    wall = sum(r["wall_s"] for r in rows)
    return {"processes": len(rows), "samples_per_s": float(sum(rates)),
            "step_ms": 1e3 * sum(r["cpu_s"] for r in rows) / sum(r["steps"] for r in rows),
            "cpu_share": float(np.mean([r["cpu_s"] / r["wall_s"] for r in rows])),
            "overlap": max(0.0, together) / longest,
            "voluntary_switches_per_s": sum(r["voluntary_switches"] for r in rows) / wall,
            "involuntary_switches_per_s": sum(r["involuntary_switches"] for r in rows) / wall,
            "per_process": [{**r, "samples_per_s": rate} for r, rate in zip(rows, rates)]}


# ------------------------------------------------------------------ the one-process simulation


def simulate(topo_name: str, design: str, model_name: str, data: Path, *, input_size: int, rounds: int,
             batch_size: int, norm: str = "group", warmup_rounds: int = 0) -> float:
    """Samples per second of the sequential one-process simulation of DPASGD (the first ``warmup_rounds`` untimed)."""
    n = topology.load(topo_name).num_silos
    silos = [make_trainer(model_name, norm, frames, input_size=input_size, batch_size=batch_size, rank=rank)
             for rank, frames in enumerate(silo_frames(data, input_size, n))]
    g = overlay.build(design, topology.load(topo_name), delay.DelayParams(model_bits=silos[0][1].nbytes * 8))
    a = torch.from_numpy(mixing.consensus_matrix(g)).float()
    for r in range(rounds):
        if r == warmup_rounds:
            t0 = time.perf_counter()
        for trainer, _ in silos:
            trainer.step()
        x = torch.stack([msg.params for _, msg in silos])
        mixed = a @ x
        with torch.no_grad():
            for (_, msg), row in zip(silos, mixed):
                msg.params.copy_(row)
    return n * batch_size * (rounds - warmup_rounds) / (time.perf_counter() - t0)


def in_child(fn, *args, **kwargs):
    """``fn(*args, **kwargs)`` and torch's thread count, in a fresh spawned process: it starts with this one's
    environment as it is now (the allocator settings of :func:`malloc_env` act only at a process's start)."""
    with mp.get_context("spawn").Pool(1) as pool:
        return pool.apply(_with_threads, (fn, args, kwargs))


def _with_threads(fn, args: tuple, kwargs: dict):
    return fn(*args, **kwargs), torch.get_num_threads()


# ------------------------------------------------------------------ the federation, and where its time goes


class Probe:
    """Samples, while a federation runs, the machine's CPU counters and every silo process's CPU time and
    context switches, so the training window's core-seconds can be accounted for afterwards.

    A background thread reads ``/proc/stat`` and the silo processes (children of this one running
    ``dfl.silo``) every ``every_s`` seconds; :meth:`window` interpolates the counters at two Unix times.
    """

    def __init__(self, every_s: float = 0.25) -> None:
        self.every_s = every_s
        self.samples: list[dict] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="throughput-probe", daemon=True)
        self._procs: dict[int, psutil.Process] = {}

    def __enter__(self) -> Probe:
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._thread.join()

    def _silos(self) -> dict[int, psutil.Process]:
        """This process's ``dfl.silo`` descendants, by rank (looked up until all have started)."""
        for p in psutil.Process().children(recursive=True):
            if p.pid in {q.pid for q in self._procs.values()}:
                continue
            with contextlib.suppress(psutil.Error):
                match = re.fullmatch(r"silo_(\d+)", p.name())  # the name each silo gives itself
                if match:  # a silo, not torchrun or the launcher
                    self._procs[int(match.group(1))] = p
        return self._procs

    def _run(self) -> None:
        while not self._stop.wait(self.every_s):
            sample = {"time": time.time(), **read_proc_stat(), "silos": {}}
            for rank, p in list(self._silos().items()):
                with contextlib.suppress(psutil.Error):
                    cpu, switches = p.cpu_times(), p.num_ctx_switches()
                    sample["silos"][rank] = (cpu.user + cpu.system, switches.voluntary, switches.involuntary)
            self.samples.append(sample)

    def window(self, t0: float, t1: float, ranks: int) -> dict | None:
        """Counter increments between Unix times ``t0`` and ``t1`` (linear between samples), or None if the
        samples do not cover the window with every silo present."""
        rows = [s for s in self.samples if len(s["silos"]) == ranks]
        if len(rows) < 2 or not rows[0]["time"] <= t0 < t1 <= rows[-1]["time"]:
            return None
        times = np.array([s["time"] for s in rows])

        def delta(values: list[float]) -> float:
            return float(np.interp(t1, times, values) - np.interp(t0, times, values))

        per_silo = [[delta([s["silos"][r][k] for s in rows]) for k in range(3)] for r in range(ranks)]
        return {"seconds": t1 - t0, "busy_s": delta([s["busy_s"] for s in rows]),
                "idle_s": delta([s["idle_s"] for s in rows]), "steal_s": delta([s["steal_s"] for s in rows]),
                "switches": delta([s["ctxt"] for s in rows]),
                "silo_cpu_s": [c for c, _, _ in per_silo], "silo_voluntary": [v for _, v, _ in per_silo],
                "silo_involuntary": [i for _, _, i in per_silo]}


def read_proc_stat() -> dict:
    """The machine's cumulative busy, idle (with iowait) and steal CPU seconds, and context switches."""
    tick = os.sysconf("SC_CLK_TCK")
    with open("/proc/stat") as f:
        lines = {line.split()[0]: line.split()[1:] for line in f}
    cpu = [int(v) / tick for v in lines["cpu"][:8]]  # user nice system idle iowait irq softirq steal
    return {"busy_s": sum(cpu[:3]) + cpu[5] + cpu[6], "idle_s": cpu[3] + cpu[4], "steal_s": cpu[7],
            "ctxt": int(lines["ctxt"][0])}


def multiprocess(topo_name: str, design: str, model_name: str, data: Path, *, input_size: int, rounds: int,
                 batch_size: int, frames: int, run_dir: Path, norm: str = "group",
                 warmup_rounds: int = 0, compute_slots: int | str = 0) -> tuple[float, list[list[dict]], Probe]:
    """Samples per second of the real federation (training time only, from the silos' wall clocks), its
    per-round rows and the :class:`Probe` that watched it; ``compute_slots`` is ``runtime.compute_slots``.

    Rounds from ``warmup_rounds`` on are timed: from the earliest silo's end of round ``warmup_rounds - 1``
    (the start of training with none) to the latest silo's end of the last round.
    """
    sets = {"topology.overlay": design, "links.mode": "none", "model.name": model_name, "model.norm": norm,
            **synth_sets(data, input_size=input_size, frames=frames, test_frames=TEST_FRAMES),
            "train.rounds": rounds, "train.local_steps": 1, "train.batch_size": batch_size, "eval.every": rounds,
            "checkpoint.every": 0, "runtime.compute_slots": compute_slots}
    with Probe() as probe:
        federation(topo_name, sets, run_dir)
    rows = silo_rows(run_dir)
    wall = column(rows, "wall_s")
    start = float(wall[:, warmup_rounds - 1].min()) if warmup_rounds else 0.0
    return wall.shape[0] * batch_size * (rounds - warmup_rounds) / (float(wall[:, -1].max()) - start), rows, probe


def time_split(rows: list[list[dict]], warmup_rounds: int) -> dict:
    """Each silo's wall time over the timed rounds, as shares: computing on a core (its CPU time), computing
    but waiting for a core, waiting for a compute slot (``slot_wait_s``, :mod:`dfl.slots`), waiting for its
    neighbours' messages (``wait_s``), and the rest of the round (averaging, the metrics row); as mean, min and
    max over silos, plus the mean CPU ms per local step (one a round, as :func:`multiprocess` sets)."""
    wall = column(rows, "wall_s")
    round_s = np.diff(wall, axis=1, prepend=0.0)[:, warmup_rounds:]
    cpu = column(rows, "compute_s")[:, warmup_rounds:]
    compute = column(rows, "compute_wall_s")[:, warmup_rounds:]
    wait = column(rows, "wait_s")[:, warmup_rounds:]
    slot = np.array([[r.get("slot_wait_s", 0.0) for r in silo] for silo in rows])[:, warmup_rounds:]
    total = round_s.sum(axis=1)
    parts = {"compute_on_core": cpu.sum(axis=1), "compute_waiting_for_core": (compute - cpu).sum(axis=1),
             "waiting_for_compute_slot": slot.sum(axis=1), "waiting_for_neighbours": wait.sum(axis=1),
             "other": (round_s - compute - slot - wait).sum(axis=1)}
    shares = {k: v / total for k, v in parts.items()}
    return {"shares": {k: {"mean": float(v.mean()), "min": float(v.min()), "max": float(v.max())}
                       for k, v in shares.items()},
            "step_ms": float(1e3 * cpu.mean()), "compute_cpu_s": cpu.sum(axis=1).tolist()}


def core_account(rows: list[list[dict]], probe: Probe, split: dict, warmup_rounds: int, cores: int) -> dict | None:
    """How the machine's ``cores x seconds`` went while the federation trained: the silos' training steps
    (their main threads' CPU), the silos' other CPU (gloo's threads, message checks, averaging, logging),
    other processes, idle and steal; plus context switches per silo-second. None if the probe missed it."""
    n = len(rows)
    t0 = min(silo[warmup_rounds - 1]["time"] if warmup_rounds else silo[0]["time"] - silo[0]["wall_s"]
             for silo in rows)
    win = probe.window(t0, max(silo[-1]["time"] for silo in rows), n)
    if win is None:
        return None
    capacity = cores * win["seconds"]
    steps = sum(split["compute_cpu_s"])
    silo_cpu = sum(win["silo_cpu_s"])
    return {"window_s": win["seconds"], "steps": steps / capacity, "silo_other": (silo_cpu - steps) / capacity,
            "other_processes": (win["busy_s"] - silo_cpu) / capacity, "idle": win["idle_s"] / capacity,
            "steal": win["steal_s"] / capacity,
            "voluntary_switches_per_silo_s": sum(win["silo_voluntary"]) / (n * win["seconds"]),
            "involuntary_switches_per_silo_s": sum(win["silo_involuntary"]) / (n * win["seconds"]),
            "machine_switches_per_s": win["switches"] / win["seconds"]}


# ------------------------------------------------------------------ the report


def format_report(row: dict) -> str:
    """The printed result: rates, ratios, the federation's time split and core-seconds."""
    lim, over, split, acct = row["limit"], row.get("limit_per_silo"), row["split"], row.get("core_account")
    n, cores = row["silos"], row["limit"]["processes"]
    lines = ["| runtime | processes | samples/s (all together) |", "|---|---:|---:|",
             f"| physical limit: each process steps alone, one per core{bracket_note(lim)} | {cores} | "
             f"{lim['samples_per_s']:.0f} |"]
    if over:
        lines.append(f"| each process steps alone, one per silo (cores shared) | {n} | {over['samples_per_s']:.0f} |")
    lines += [f"| dfl, one process per silo | {n} | {row['dfl_samples_per_s']:.0f} |"]
    if row.get("dfl_slots_samples_per_s"):
        lines.append(f"| dfl, one process per silo, {row['compute_slots']} compute slots | {n} | "
                     f"{row['dfl_slots_samples_per_s']:.0f} |")
    lines += [
              f"| one-process simulation ({row['simulation_threads']} threads) | 1 | "
              f"{row['simulation_samples_per_s']:.0f} |", "",
              f"ratio dfl / limit: {row['ratio_to_limit']:.2f} (target {TARGET})",
              f"ratio dfl / simulation: {row['ratio']:.2f}"]
    if row.get("dfl_slots_samples_per_s"):
        lines.append(f"ratio dfl with {row['compute_slots']} compute slots / limit: {row['ratio_slots_to_limit']:.2f}")
    if over:
        lines.append(f"cores shared by {n} processes alone / limit: {over['samples_per_s'] / lim['samples_per_s']:.2f}"
                     f"; dfl / that: {row['dfl_samples_per_s'] / over['samples_per_s']:.2f}")
    lines += ["", quiet_note(row)]
    lines += ["", "federation, per silo, timed rounds: share of wall time (mean, min, max over silos)",
              "| spent | mean | min | max |", "|---|---:|---:|---:|"]
    lines += [f"| {k.replace('_', ' ')} | {v['mean']:.3f} | {v['min']:.3f} | {v['max']:.3f} |"
              for k, v in split["shares"].items()]
    steps = f"CPU ms per step: alone {lim['step_ms']:.1f}"
    lines += ["", steps + (f", {n} alone {over['step_ms']:.1f}" if over else "") + f", in dfl {split['step_ms']:.1f}"]
    if acct:
        lines += ["", f"machine, {cores} cores x {acct['window_s']:.1f} s of training: share of core-seconds",
                  "| spent on | share |", "|---|---:|"]
        lines += [f"| {label} | {acct[k]:.3f} |" for k, label in (
            ("steps", "silos' training steps"), ("silo_other", "silos' other CPU (gloo threads, checks, averaging)"),
            ("other_processes", "other processes"), ("idle", "idle"), ("steal", "steal"))]
        lines.append(f"context switches per silo-second (main thread): {acct['voluntary_switches_per_silo_s']:.0f} "
                     f"voluntary, {acct['involuntary_switches_per_silo_s']:.0f} involuntary (limit, per process: "
                     f"{lim['voluntary_switches_per_s']:.0f}, {lim['involuntary_switches_per_s']:.0f})")
        # dfl / limit = (n R / (cores T)) x t_alone = share of core time in steps x (step alone / step in dfl)
        efficiency = lim["step_ms"] / split["step_ms"]
        lines.append(f"dfl / limit ~ core share in training steps x step cost alone / in dfl = {acct['steps']:.3f} x "
                     f"{efficiency:.3f} = {acct['steps'] * efficiency:.3f}")
    return "\n".join(lines)


def bracket_note(lim: dict) -> str:
    """How the limit was taken: the mean of the runs before and after the federation, when it was."""
    if "drift" not in lim:
        return ""
    return (f" (mean of {lim['before_samples_per_s']:.0f} before and {lim['after_samples_per_s']:.0f} after the "
            f"federation)")


#: Above this share of the cores taken by other processes in a window, the report warns that the numbers are off.
BUSY = 0.05
#: Above this change of the limit between before and after the federation, the report warns that the machine drifted.
DRIFT = 0.05
#: Test frames of the benchmark's synthetic set (only the federation's one evaluation reads them).
TEST_FRAMES = 32


def quiet_note(row: dict) -> str:
    """How much of a core each limit process had and what other jobs took, with a warning if that was much."""
    lim, acct = row["limit"], row.get("core_account") or {}
    shares = {"the limit": lim.get("other_processes"),
              "the per-silo limit": (row.get("limit_per_silo") or {}).get("other_processes"),
              "the federation": acct.get("other_processes")}
    seen = {k: v for k, v in shares.items() if v is not None}
    text = (f"each limit process had {lim['cpu_share']:.2f} of a core; other processes took "
            + ", ".join(f"{v:.1%} of the cores during {k}" for k, v in seen.items()))
    if lim["cpu_share"] < 0.9 or any(v > BUSY for v in seen.values()):
        text += "\nWARNING: the machine was not quiet; other jobs skew these ratios (rerun when it is)"
    if abs(lim.get("drift", 0.0)) > DRIFT:
        text += (f"\nWARNING: the limit changed by {lim['drift']:+.0%} across the federation; the machine's speed "
                 "drifted, so the ratio to their mean is uncertain by about that much (rerun)")
    return text


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m dfl.bench.throughput", description=__doc__.splitlines()[0],
        epilog="example:\n  python -m dfl.bench.throughput --topology gaia --rounds 30 --out bench/throughput.json",
        formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--topology", default="gaia",
                        help="topology name (gaia, nws, geant, exodus, ebone) or a .gml path (default %(default)s)")
    parser.add_argument("--design", default="ring",
                        help="overlay design: ring, mst, mbst, star or complete (default %(default)s)")
    parser.add_argument("--model", default="fadnet", help="model trained, dronet or fadnet (default %(default)s)")
    parser.add_argument("--norm", default="group", choices=("batch", "group", "local"),
                        help="normalisation layers of the model, in every runtime (default %(default)s, as "
                             "model.norm)")
    parser.add_argument("--rounds", type=int, default=30,
                        help="rounds of one local step, in the federation and the simulation (default %(default)s)")
    parser.add_argument("--warmup-rounds", type=int, default=1,
                        help="first rounds of the federation and the simulation left out of the timing, as the "
                             "limit's processes warm up before theirs (default %(default)s)")
    parser.add_argument("--input-size", type=int, default=64,
                        help="synthetic frames and model input are SIZE x SIZE pixels (default %(default)s)")
    parser.add_argument("--batch-size", type=int, default=32, help="minibatch size per silo (default %(default)s)")
    parser.add_argument("--frames", type=int, default=64,
                        help="synthetic training frames per silo (default %(default)s)")
    parser.add_argument("--cores", type=int, default=os.cpu_count(),
                        help="processes of the physical limit, one per core (default os.cpu_count(): %(default)s)")
    parser.add_argument("--limit-s", type=float, default=10.0,
                        help="seconds each limit process steps, after warming up (default %(default)s)")
    parser.add_argument("--no-per-silo-limit", action="store_true",
                        help="skip the limit's second form, one process per silo on the shared cores (it separates "
                             "the cost of many processes on few cores from dfl's own)")
    parser.add_argument("--no-malloc-tuning", action="store_true",
                        help="start every process, the federation's too, with glibc's default allocator settings "
                             "instead of the ones dfl's launcher gives silos (dfl.allocator: fewer page faults per "
                             "step)")
    parser.add_argument("--slice-ms", type=float, default=0.0,
                        help="time slice in ms that the scheduler gives every process of the run (Linux 6.12+; "
                             "0.1 to 100), so fewer switches between the many processes on few cores; 0 keeps the "
                             "kernel's (default %(default)s)")
    parser.add_argument("--no-slots", action="store_true",
                        help="skip the second federation with runtime.compute_slots auto (one slot per core)")
    parser.add_argument("--out", type=Path, help="also write the result row as JSON to this file")
    args = parser.parse_args(argv)
    if not 0 <= args.warmup_rounds < args.rounds:
        parser.error(f"--warmup-rounds must be in [0, --rounds), got {args.warmup_rounds}")
    if args.cores < 1 or args.limit_s <= 0:
        parser.error("--cores must be at least 1 and --limit-s positive")
    if args.slice_ms and not 0.1 <= args.slice_ms <= 100:
        parser.error(f"--slice-ms must be 0 or in [0.1, 100], got {args.slice_ms:g}")
    row = run(args)
    malloc = f"GLIBC_TUNABLES={row['glibc_tunables']}" if row["glibc_tunables"] else "glibc defaults"
    slice_ms = "(not shown)" if row["slice_ms"] is None else f"{row['slice_ms']:g}"
    print(f"{machine()}; {args.model} {args.input_size}x{args.input_size} ({args.norm} norm), batch "
          f"{args.batch_size}, {row['silos']} silos on {args.topology}/{args.design}, {args.rounds} rounds "
          f"({args.warmup_rounds} untimed), links off; allocator {malloc}, time slice {slice_ms} ms\n")
    print(format_report(row))
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(row, indent=2))
    return 0


def run(args: argparse.Namespace) -> dict:
    """Every measurement of one benchmark run, as the JSON row."""
    n = topology.load(args.topology).num_silos
    # before anything starts: the limit's processes, the silos and the simulation all run with it
    slice_ms = set_time_slice(args.slice_ms) if args.slice_ms else time_slice_ms()
    common = {"input_size": args.input_size, "batch_size": args.batch_size, "norm": args.norm}
    env = malloc_env(not args.no_malloc_tuning)
    with tempfile.TemporaryDirectory() as tmp, environ(**env):
        tunables = os.environ.get("GLIBC_TUNABLES")
        data = Path(tmp) / "synth"  # made here as the silos would make it; every measurement reads it
        prepare_data(load_config(BASE_CONFIG, [f"{k}={v}" for k, v in synth_sets(
            data, input_size=args.input_size, frames=args.frames, test_frames=TEST_FRAMES).items()]), n)
        before = physical_limit(args.model, data, processes=args.cores, silos=n, seconds=args.limit_s, **common)
        mp_rate, rows, probe = multiprocess(args.topology, args.design, args.model, data, rounds=args.rounds,
                                            frames=args.frames, run_dir=Path(tmp) / "run",
                                            warmup_rounds=args.warmup_rounds, **common)
        limit = bracket(before, physical_limit(args.model, data, processes=args.cores, silos=n, seconds=args.limit_s,
                                               **common))
        per_silo = None if args.no_per_silo_limit else physical_limit(args.model, data, processes=n, silos=n,
                                                                      seconds=args.limit_s, **common)
        slots_rate = None
        if not args.no_slots and slots.resolve("auto", n):  # the same federation taking turns for the cores
            slots_rate, _, _ = multiprocess(args.topology, args.design, args.model, data, rounds=args.rounds,
                                            frames=args.frames, run_dir=Path(tmp) / "run-slots",
                                            warmup_rounds=args.warmup_rounds, compute_slots="auto", **common)
        sim, threads = in_child(simulate, args.topology, args.design, args.model, data, rounds=args.rounds,
                                warmup_rounds=args.warmup_rounds, **common)
    split = time_split(rows, args.warmup_rounds)
    return {"topology": args.topology, "silos": n, "design": args.design, "model": args.model, "norm": args.norm,
            "input_size": args.input_size, "batch_size": args.batch_size, "rounds": args.rounds,
            "warmup_rounds": args.warmup_rounds, "cores": os.cpu_count(), "machine": machine(), "slice_ms": slice_ms,
            "glibc_tunables": tunables, "simulation_threads": threads, "simulation_samples_per_s": sim,
            "dfl_samples_per_s": mp_rate, "ratio": mp_rate / sim, "compute_slots": slots.resolve("auto", n),
            "dfl_slots_samples_per_s": slots_rate,
            "ratio_slots_to_limit": slots_rate / limit["samples_per_s"] if slots_rate else None,
            "limit_samples_per_s": limit["samples_per_s"], "ratio_to_limit": mp_rate / limit["samples_per_s"],
            "limit": limit, "limit_per_silo": per_silo, "split": split,
            "core_account": core_account(rows, probe, split, args.warmup_rounds, os.cpu_count())}


if __name__ == "__main__":
    run_cli(main)
