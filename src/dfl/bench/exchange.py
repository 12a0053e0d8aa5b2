"""The exchange's own cost: ``Mixer.mix_`` against a bare gloo send/receive of the same buffer.

    python -m dfl.bench.exchange [--topology gaia] [--designs ring] [--rounds 100] [--repeats 1]
                                 [--checksums crc32,crc32c,xxh3]

Starts one process per silo of the topology on this machine (gloo on loopback,
one torch thread each, links off, no compute between rounds) and, in those same
processes, times rounds of

* a bare exchange: ``irecv`` from every in-neighbour into a buffer of the
  message's size, ``isend`` the message to every out-neighbour, wait for all
  (posted as the Mixer posts them, on the process group's own send and recv:
  :class:`dfl.comm.PointToPoint`, so the reference is as cheap as the Mixer's);
  and the same with the next round's receives posted as soon as this round's
  have arrived, as the Mixer posts them;
* once per checksum, that pre-posted exchange plus the passes over the data
  that ``mix_`` makes and nothing else (seal, then per received message its
  checksum, finiteness and the mix, through the same functions): what the
  checks and the mix cost by themselves, apart from the Mixer's bookkeeping;
* ``Mixer.mix_`` once per checksum: seal the header, the same sends and
  receives, every header check, the payload checksum and finiteness of each
  received message, the weighted mix.

Where dfl's one-pass receive check is built (``dfl._xxh3``), XXH3 is timed
twice: with it, and as ``xxh3, two passes`` (the xxhash package, then a float
sum), the check every install without a C compiler makes.

The variants run in alternating blocks of rounds (bare, pre-posted, bare +
passes and mix_ with each checksum, bare, ...) with a barrier between blocks,
so machine noise falls on all of them alike; a first block of each is left out
as warm-up (gloo's connections, caches). Reported per design and checksum: the
median over rounds of the slowest silo's wall time per round and of its CPU
time per round (the process's, gloo's threads included), for every variant,
and mix_ / bare.

On a shared machine that ratio moves from one federation to the next by more
than the rounds within one show, so ``--repeats K`` runs K federations, one
after the other, and reports for each checksum the run whose mix_ / bare is
the median of the K (every figure of the row from that run), with the K ratios
beside it.
"""

from __future__ import annotations

import argparse
import os
import socket
import tempfile
import time
from dataclasses import dataclass
from datetime import timedelta
from pathlib import Path

import numpy as np
import torch
import torch.distributed as dist
import torch.multiprocessing as mp

from dfl import allocator, delay, flat, mixing, overlay, topology
from dfl.bench.common import report
from dfl.comm import Mixer, PointToPoint, ReceivedAverage
from dfl.errors import DflError, run_cli
from dfl.flat import DEFAULT_CHECKSUM, FlatMessage, available_checksums, message_numel, shared_parameters
from dfl.links import LinkLayer

BARE, PREPOSTED = "bare", "bare, receives pre-posted"
PASSES = "bare + passes, "  # + the checksum's name
#: XXH3 checked in two passes (the xxhash package, then a float sum) where dfl's one-pass kernel is built:
#: timed as one more checksum, so both ways of checking are measured in the same run.
TWO_PASS = "xxh3, two passes"


def checking(label: str) -> tuple[str, bool]:
    """A checksum row's algorithm, and whether the receive check may use the one-pass kernel."""
    return ("xxh3", False) if label == TWO_PASS else (label, True)


@dataclass(frozen=True)
class Plan:
    """What every silo process runs (picklable: it travels to the spawned processes)."""

    views: tuple[mixing.OverlayView, ...]
    num_params: int
    checksums: tuple[str, ...]
    rounds: int  # timed rounds per variant
    block: int  # rounds per block
    port: int
    out_dir: str
    timeout_s: float = 120.0

    @property
    def variants(self) -> tuple[str, ...]:
        return (BARE, PREPOSTED, *(PASSES + name for name in self.checksums), *self.checksums)

    @property
    def blocks(self) -> int:
        """Blocks per variant, the warm-up block included."""
        return 1 + -(-self.rounds // self.block)


class BareExchange:
    """The reference: the same buffer to the same neighbours, with nothing around the sends and receives.

    Args:
        view: The silo's overlay view (whom it hears and tells).
        buffer: The message buffer sent as it is.
        prepost: Post the next round's receives as soon as this round's have arrived, into a second
            buffer set, as the Mixer does; otherwise each round posts its receives, then its sends.
    """

    def __init__(self, view: mixing.OverlayView, buffer: torch.Tensor, *, prepost: bool = False) -> None:
        self.view, self.buffer, self.prepost = view, buffer, prepost
        self.p2p = PointToPoint()
        self.inbox = [{j: torch.zeros_like(buffer) for j in view.in_weights} for _ in range(2)]  # made once
        self._pending: list[dist.Work] | None = None
        self._round = 0

    def _post_receives(self) -> list[dist.Work]:
        box = self.inbox[self._round % 2]
        return [self.p2p.irecv(box[j], j) for j in sorted(box)]

    def run(self, *, last: bool = False) -> None:
        """One round; ``last`` posts no receives for a next one."""
        recvs = self._pending if self._pending is not None else self._post_receives()
        sends = [self.p2p.isend(self.buffer, j) for j in self.view.out_neighbours]
        for work in recvs:
            work.wait()
        self._round += 1
        self._pending = self._post_receives() if self.prepost and not last else None
        for work in sends:
            work.wait()


class PassesExchange(BareExchange):
    """The bare exchange plus the work ``Mixer.mix_`` does on the data, through the same functions.

    The outgoing message is sealed (its checksum computed) before the sends; once they are done each
    received message is checksummed and finiteness-tested and mixed in with the silo's weights.
    No header field is checked and nothing is counted or logged: that is the Mixer's own cost.

    Args:
        view: The silo's overlay view.
        message: The silo's message; its payload is mixed into as ``mix_`` mixes it.
    """

    def __init__(self, view: mixing.OverlayView, message: FlatMessage) -> None:
        super().__init__(view, message.buffer, prepost=True)
        self.message = message
        self.boxes = [{j: FlatMessage(message.num_params, copies=message.copies, buffer=buffer)
                       for j, buffer in box.items()} for box in self.inbox]
        for box in self.boxes:
            for b in box.values():
                b.share_layout(message)

    def _post_receives(self) -> list[dist.Work]:
        box = self.boxes[self._round % 2]  # a box's buffer may have traded places with the model's
        return [self.p2p.irecv(box[j].buffer, j) for j in sorted(box)]

    def run(self, *, last: bool = False) -> None:
        msg = self.message
        self.buffer = msg.buffer  # the model's buffer: with one-pass mixing it moves between rounds
        msg.seal(round=self._round, sender=self.view.rank, virtual_s=0.0, wall_s=0.0)
        recvs = self._pending if self._pending is not None else self._post_receives()
        sends = [self.p2p.isend(self.buffer, j) for j in self.view.out_neighbours]
        for work in recvs:
            work.wait()
        boxes = self.boxes[self._round % 2]
        self._round += 1
        self._pending = self._post_receives() if not last else None
        for work in sends:
            work.wait()
        with torch.no_grad():
            if msg.can_mix_received():  # as Mixer._check_and_fold: mixed into the received buffer, which moves in
                average = ReceivedAverage(msg, self.view.self_weight)
                for j, weight in self.view.in_weights.items():
                    w = average.step(weight)
                    crc, finite = average.mix(boxes[j], w, msg.checksum_name)
                    if crc == boxes[j].read_header()["crc32"] and finite:
                        average.accept(boxes[j])
                    else:
                        average.keep_own(w)
                average.finish()
                return
            own, terms = self.view.self_weight, []
            for j, weight in self.view.in_weights.items():
                box = boxes[j]
                crc, finite = box.verify(msg.checksum_name)
                if crc == box.read_header()["crc32"] and finite:
                    terms.append((weight, box.payload))
                else:  # as the Mixer does: a message not mixed in leaves its weight with this silo
                    own += weight
            mixing.average_into_(msg.payload, own, terms)


def silo(rank: int, plan: Plan) -> None:
    """One silo: time every variant's rounds, block by block; save ``(variant, round, [wall, cpu])`` seconds."""
    torch.set_num_threads(1)  # as in every dfl silo
    os.environ.update(MASTER_ADDR="127.0.0.1", MASTER_PORT=str(plan.port))
    world = len(plan.views)
    dist.init_process_group("gloo", rank=rank, world_size=world, timeout=timedelta(seconds=plan.timeout_s))
    try:
        group = dist.new_group(backend="gloo")  # barriers apart from the exchange, as dfl.silo keeps them
        view = plan.views[rank]
        msg = FlatMessage(plan.num_params)
        rng = np.random.default_rng(rank)
        msg.payload.copy_(torch.from_numpy(rng.standard_normal(msg.payload.numel(), dtype=np.float32)))
        links = LinkLayer(view, emulate=False, compute_ms=0.0)
        mixers = {one_pass: Mixer(view, msg, links, timeout_s=plan.timeout_s, one_pass=one_pass)
                  for one_pass in (True, False)}
        # the bare exchanges send a copy: the model's own buffer moves between rounds with one-pass mixing
        bare = {BARE: BareExchange(view, msg.buffer.clone()),
                PREPOSTED: BareExchange(view, msg.buffer.clone(), prepost=True),
                **{PASSES + name: PassesExchange(view, msg) for name in plan.checksums}}
        times = np.zeros((len(plan.variants), plan.blocks * plan.block, 2))
        checksum_of = {name: name for name in plan.checksums} | {PASSES + name: name for name in plan.checksums}
        kernel = flat.KERNEL
        round = 0  # the mixer's rounds run on across blocks and checksums, as a run's would
        for b in range(plan.blocks):
            for v, variant in enumerate(plan.variants):
                if variant in checksum_of:
                    msg.checksum_name, one_pass = checking(checksum_of[variant])
                    flat.KERNEL = kernel if one_pass else None
                dist.barrier(group=group)
                for k in range(plan.block):
                    # A block's last round posts no receives, so no block meets another's.
                    last = k == plan.block - 1
                    wall0, cpu0 = time.perf_counter(), time.process_time()
                    if variant in bare:
                        bare[variant].run(last=last)
                    else:
                        mixers[one_pass].mix_(round, last=last)
                        round += 1
                    times[v, b * plan.block + k] = time.perf_counter() - wall0, time.process_time() - cpu0
        np.save(Path(plan.out_dir) / f"times_{rank:02d}.npy", times[:, plan.block : plan.block + plan.rounds])
        dist.barrier(group=group)
    finally:
        dist.destroy_process_group()


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def overlay_views(topo_name: str, design: str, message_bytes: int) -> tuple[mixing.OverlayView, ...]:
    """Every silo's view of ``design`` on the topology, built as ``dfl.silo`` builds it."""
    topo = topology.load(topo_name)
    g = overlay.build(design, topo, delay.DelayParams(model_bits=message_bytes * 8))
    a = mixing.consensus_matrix(g)
    return tuple(mixing.OverlayView.for_rank(g, a, r) for r in range(topo.num_silos))


def model_params(model: str, input_size: int) -> int:
    """Shared parameters of ``model`` at ``input_size`` x ``input_size`` (what its message carries)."""
    from dfl.models import build

    return sum(p.numel() for p in shared_parameters(build(model, (1, input_size, input_size))))


def measure(topo_name: str, design: str, *, num_params: int, checksums: tuple[str, ...], rounds: int,
            block: int) -> list[dict]:
    """One federation of bare and mix_ rounds on ``design``; one result row per checksum."""
    message_bytes = message_numel(num_params) * 4
    views = overlay_views(topo_name, design, message_bytes)
    with tempfile.TemporaryDirectory() as tmp:
        plan = Plan(views=views, num_params=num_params, checksums=checksums, rounds=rounds, block=block,
                    port=free_port(), out_dir=tmp)
        mp.spawn(silo, args=(plan,), nprocs=len(views), join=True)
        times = np.stack([np.load(Path(tmp) / f"times_{r:02d}.npy") for r in range(len(views))])
    slowest = np.median(times.max(axis=0), axis=1) * 1e3  # (variant, [wall, cpu]) ms: per round the slowest silo
    (bare_wall, bare_cpu), (pre_wall, pre_cpu) = slowest[0], slowest[1]
    passes = slowest[2 : 2 + len(checksums)]
    rows = []
    for (wall, cpu), (passes_wall, passes_cpu), name in zip(slowest[2 + len(checksums) :], passes, checksums):
        rows.append({"topology": topo_name, "silos": len(views), "design": design, "message_bytes": message_bytes,
                     "checksum": name, "rounds": rounds,
                     "bare_wall_ms": float(bare_wall), "bare_cpu_ms": float(bare_cpu),
                     "preposted_wall_ms": float(pre_wall), "preposted_cpu_ms": float(pre_cpu),
                     "passes_wall_ms": float(passes_wall), "passes_cpu_ms": float(passes_cpu),
                     "passes_wall_ratio": float(passes_wall / bare_wall),
                     "mix_wall_ms": float(wall), "mix_cpu_ms": float(cpu), "wall_ratio": float(wall / bare_wall),
                     "cpu_ratio": float(cpu / bare_cpu), "preposted_wall_ratio": float(wall / pre_wall)})
    return rows


def median_run(runs: list[list[dict]]) -> list[dict]:
    """One row per checksum from repeated federations (``runs[k][i]``: run k's row i): the run whose ``wall_ratio``
    is the median (the lower one of an even count), with every run's ratio under ``wall_ratio_runs``."""
    rows = []
    for same in zip(*runs):
        ratios = [r["wall_ratio"] for r in same]
        middle = sorted(range(len(same)), key=ratios.__getitem__)[(len(same) - 1) // 2]
        rows.append({**same[middle], "repeats": len(same), "median_of_run": middle + 1, "wall_ratio_runs": ratios})
    return rows


def _ratio_cell(row: dict) -> str:
    runs = row.get("wall_ratio_runs", [])
    spread = f" ({min(runs):.2f}-{max(runs):.2f} in {len(runs)} runs)" if len(runs) > 1 else ""
    return f"**{row['wall_ratio']:.2f}**{spread}"


def format_rows(rows: list[dict]) -> str:
    lines = ["| topology | silos | design | checksum | bare ms (wall / CPU) | bare, pre-posted ms (wall / CPU) "
             "| bare + passes ms (wall / CPU) | mix_ ms (wall / CPU) | bare + passes / bare (wall) "
             "| mix_ / bare (wall) | mix_ / bare (CPU) | mix_ / pre-posted (wall) |",
             "|---|---:|---|---|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for r in rows:
        lines.append(f"| {r['topology']} | {r['silos']} | {r['design']} | {r['checksum']} | "
                     f"{r['bare_wall_ms']:.1f} / {r['bare_cpu_ms']:.2f} | "
                     f"{r['preposted_wall_ms']:.1f} / {r['preposted_cpu_ms']:.2f} | "
                     f"{r['passes_wall_ms']:.1f} / {r['passes_cpu_ms']:.2f} | "
                     f"{r['mix_wall_ms']:.1f} / {r['mix_cpu_ms']:.2f} | {r['passes_wall_ratio']:.2f} | "
                     f"{_ratio_cell(r)} | "
                     f"{r['cpu_ratio']:.2f} | {r['preposted_wall_ratio']:.2f} |")
    return "\n".join(lines)


def parse_checksums(text: str) -> tuple[str, ...]:
    """The ``--checksums`` list, each one this install can compute."""
    names = tuple(dict.fromkeys(n.strip() for n in text.split(",") if n.strip()))
    missing = [n for n in names if n not in available_checksums()]
    if not names or missing:
        raise DflError(f"--checksums {text!r}: this install computes {', '.join(available_checksums())} "
                       "(crc32c and xxh3 need pip install 'dfl[fast]')")
    return names


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m dfl.bench.exchange", description=__doc__.splitlines()[0],
        epilog="example:\n"
               "  python -m dfl.bench.exchange --topology gaia --designs ring --rounds 100 --out bench/exchange.json",
        formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--topology", default="gaia",
                        help="topology name (gaia, nws, geant, exodus, ebone) or a .gml path; one process per silo "
                             "(default %(default)s)")
    parser.add_argument("--designs", default="ring",
                        help="comma-separated overlay designs: ring, mst, mbst, star, complete; one federation each "
                             "(default %(default)s)")
    parser.add_argument("--model", default="fadnet",
                        help="the message is this model's shared parameters, dronet or fadnet (default %(default)s)")
    parser.add_argument("--input-size", type=int, default=200,
                        help="the model's input is SIZE x SIZE pixels; FADNet at 200 is a 1,259,200-byte message "
                             "(default %(default)s)")
    parser.add_argument("--params", type=int,
                        help="message of this many float32 parameters instead of the model's (small runs, tests)")
    parser.add_argument("--checksums", default=",".join(available_checksums()),
                        help="comma-separated checksums mix_ is timed with, each in its own blocks: crc32 (zlib, "
                             "the fallback), crc32c (google-crc32c) and xxh3 (xxhash), both in the 'fast' extra "
                             "(default: all this install "
                             f"computes, %(default)s; senders default to {DEFAULT_CHECKSUM} here)")
    parser.add_argument("--rounds", type=int, default=100,
                        help="timed rounds per variant, after one warm-up block (default %(default)s)")
    parser.add_argument("--block", type=int, default=10,
                        help="rounds per block; blocks of bare and mix_ rounds alternate (default %(default)s)")
    parser.add_argument("--repeats", type=int, default=1,
                        help="federations per design, one after the other; each checksum's row is the run with the "
                             "median mix_ / bare, the other runs' ratios beside it (default %(default)s)")
    parser.add_argument("--out", type=Path, help="also write the result rows as JSON to this file")
    args = parser.parse_args(argv)
    if args.rounds < 1 or args.block < 1 or args.repeats < 1:
        raise DflError("--rounds, --block and --repeats must be at least 1")
    checksums = parse_checksums(args.checksums)
    if "xxh3" in checksums and flat.KERNEL is not None:
        checksums += (TWO_PASS,)
    num_params = args.params if args.params is not None else model_params(args.model, args.input_size)
    os.environ.setdefault("GLOO_SOCKET_IFNAME", "lo")  # loopback only, as dfl run sets it
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    os.environ.update(allocator.tuned(os.environ))  # the silos it spawns start as dfl run starts them
    rows = []
    for design in args.designs.split(","):
        runs = []
        for k in range(args.repeats):
            runs.append(measure(args.topology, design, num_params=num_params, checksums=checksums,
                                rounds=args.rounds, block=args.block))
            if args.repeats > 1:
                print(f"{design}, run {k + 1} of {args.repeats}:", flush=True)
            print("\n".join(format_rows(runs[-1]).splitlines()[2:]), flush=True)
        rows += median_run(runs) if args.repeats > 1 else runs[0]
    size = f"{args.input_size}x{args.input_size}"
    what = f"{num_params} parameters" if args.params is not None else f"{args.model} {size}"
    repeats = f"; of {args.repeats} federations, the one with the median mix_ / bare" if args.repeats > 1 else ""
    report(rows, format_rows, f"{what} ({rows[0]['message_bytes']:,} B), links off, no compute, {args.rounds} rounds "
           f"per variant; median over rounds of the slowest silo{repeats}", args.out)
    return 0


if __name__ == "__main__":
    run_cli(main)
