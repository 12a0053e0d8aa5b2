"""The exchange's fast path: the checksum a header names, allocation-free rounds, and its benchmark.

The sender's checksum algorithm travels in the header's checksum field (``kind * 2**32 + value``);
receivers verify with that algorithm or refuse the message naming it. ``Mixer.mix_`` allocates
nothing per round once warm (torch and numpy alike), and ``python -m dfl.bench.exchange`` runs end
to end at a tiny size.
"""

import json
import math
import tracemalloc
import zlib
from pathlib import Path

import numpy as np
import pytest
import torch

from dfl import flat
from dfl.bench import exchange
from dfl.bench.common import machine
from dfl.comm import Mixer, problem_with
from dfl.flat import CHECKSUMS, HEADER_FIELDS, KIND_SCALE, FlatMessage, available_checksums
from dfl.links import LinkLayer
from dfl.mixing import OverlayView

from procs import spawn

N = 6
ROUND, SENDER = 5, 1
FIELD = HEADER_FIELDS.index("crc32")
have_crc32c = pytest.mark.skipif("crc32c" not in available_checksums(), reason="google-crc32c not installed")
have_xxh3 = pytest.mark.skipif("xxh3" not in available_checksums(), reason="xxhash not installed")
NEEDS = {"crc32c": have_crc32c, "xxh3": have_xxh3}
EVERY = [pytest.param(name, marks=NEEDS.get(name, ())) for name in CHECKSUMS]


def sealed(checksum: str | None = None, values=None) -> FlatMessage:
    msg = FlatMessage(N, checksum=checksum)
    msg.payload.copy_(torch.arange(N, dtype=torch.float32) + 0.5 if values is None else torch.tensor(values))
    msg.seal(round=ROUND, sender=SENDER, virtual_s=2.0, wall_s=100.0)
    return msg


def check(msg: FlatMessage) -> str | None:
    return problem_with(msg, SENDER, ROUND, virtual_now=1.0, wall_now=100.5)


# ---------------------------------------------------------------------------------------- the checksum choice


@have_crc32c
def test_crc32c_sender_and_receiver_agree():
    import google_crc32c

    msg = sealed("crc32c")
    field = msg.read_header()["crc32"]
    assert field == CHECKSUMS["crc32c"] * KIND_SCALE + google_crc32c.value(msg.payload.numpy().tobytes())
    assert field // KIND_SCALE == 1
    assert check(msg) is None


@have_xxh3
def test_xxh3_is_kind_2_and_the_low_32_bits_of_xxh3_64():
    import xxhash

    msg = sealed("xxh3")
    field = msg.read_header()["crc32"]
    assert field == CHECKSUMS["xxh3"] * KIND_SCALE + (xxhash.xxh3_64_intdigest(msg.payload.numpy().tobytes())
                                                       & 0xFFFFFFFF)
    assert field // KIND_SCALE == 2
    assert check(msg) is None


def test_kind_zero_is_the_plain_zlib_crc32_as_before():
    msg = sealed("crc32")
    assert msg.read_header()["crc32"] == zlib.crc32(msg.payload.numpy().tobytes())
    assert check(msg) is None


def test_the_default_is_the_fastest_one_installed():
    fast = "crc32c" in available_checksums() and flat._fast_crc32c()
    expected = "xxh3" if "xxh3" in available_checksums() else "crc32c" if fast else "crc32"
    assert flat.DEFAULT_CHECKSUM == expected
    assert FlatMessage(N).checksum_name == flat.DEFAULT_CHECKSUM


class _Done:
    def wait(self, timeout=None):
        return True


@pytest.mark.parametrize("sender", EVERY)
@pytest.mark.parametrize("receiver", EVERY)
def test_a_mixer_verifies_with_the_senders_algorithm_whatever_its_own(sender, receiver, monkeypatch):
    """Over an in-process stand-in for gloo: the receiver's own checksum is only what it sends."""
    from dfl import comm

    neighbour = sealed(sender)
    monkeypatch.setattr(comm.dist, "irecv", lambda buffer, src: (buffer.copy_(neighbour.buffer), _Done())[1])
    monkeypatch.setattr(comm.dist, "isend", lambda buffer, dst: _Done())
    view = OverlayView(rank=0, labels=("A", "B"), self_weight=0.5, in_weights={1: 0.5}, out_neighbours=(1,),
                       transit_ms={1: 1.0})
    own = FlatMessage(N, checksum=receiver)
    mixer = Mixer(view, own, LinkLayer(view, emulate=False, compute_ms=1.0), timeout_s=5.0)
    neighbour.seal(round=0, sender=1, virtual_s=0.0, wall_s=1.0)
    assert mixer.mix_(0, last=True).rejected == 0
    assert torch.equal(own.payload, 0.5 * neighbour.payload)  # own payload was zeros
    assert own.read_header()["crc32"] // KIND_SCALE == CHECKSUMS[receiver]


@pytest.mark.parametrize("name", EVERY)
@pytest.mark.parametrize("byte", [0, 5, 4 * N - 1])
def test_a_corrupted_payload_fails_under_either_checksum(name, byte):
    msg = sealed(name)
    before = msg.checksum()
    msg.payload.numpy().view(np.uint8)[byte] ^= 0x01  # one bit flipped after sealing
    assert check(msg) == f"fails its crc32 checksum (header {before}, payload {msg.checksum()})"


@pytest.mark.parametrize("name", EVERY)
def test_non_finite_values_are_refused_under_either_checksum(name):
    for bad in (float("nan"), float("inf"), -float("inf")):
        assert check(sealed(name, [1.0, bad, 2.0, 3.0, 4.0, 5.0])) == "holds non-finite values"


def test_an_unknown_checksum_kind_is_refused_naming_it():
    msg = sealed("crc32")
    msg.header[FIELD] = 7 * KIND_SCALE + zlib.crc32(msg.payload.numpy().tobytes())
    got = check(msg)
    assert got.startswith("has crc32 field of checksum kind 7, which no algorithm of this dfl has"), got
    assert "0 crc32" in got and "1 crc32c" in got and "2 xxh3" in got


def test_a_checksum_this_silo_cannot_compute_is_refused_not_miscompared(monkeypatch):
    msg = sealed("crc32")
    msg.header[FIELD] = CHECKSUMS["crc32c"] * KIND_SCALE + 12345
    monkeypatch.setitem(flat.IMPLEMENTATIONS, "crc32c", None)  # as on an install without google-crc32c
    got = check(msg)
    assert got == "uses checksum crc32c, which this silo cannot compute: it needs google-crc32c " \
                  "(pip install 'dfl[fast]')", got
    with pytest.raises(ValueError, match="checksum 'crc32c': needs google-crc32c"):
        FlatMessage(N, checksum="crc32c")
    with pytest.raises(ValueError, match="checksum 'md5': unknown"):
        FlatMessage(N, checksum="md5")
    msg.header[FIELD] = CHECKSUMS["xxh3"] * KIND_SCALE + 12345
    monkeypatch.setitem(flat.IMPLEMENTATIONS, "xxh3", None)  # as on an install without xxhash
    assert check(msg) == "uses checksum xxh3, which this silo cannot compute: it needs xxhash (pip install 'dfl[fast]')"


@pytest.mark.parametrize("value", [-1.0, 2.0**53, float("nan"), 1.5])
def test_a_checksum_field_that_is_no_checksum_is_refused(value):
    msg = sealed()
    msg.header[FIELD] = value
    assert check(msg).startswith("fails its crc32 checksum (header ")


def test_finiteness_is_exact_when_the_sum_overflows():
    big = float(np.finfo(np.float32).max)
    msg = sealed(values=[big, big, big, -big, 1.0, 2.0])  # finite, but the float32 sum overflows
    assert not math.isfinite(float(msg.payload.sum())) and msg.all_finite()
    assert check(msg) is None
    assert not sealed(values=[big, big, float("nan"), 0.0, 0.0, 0.0]).all_finite()
    assert not sealed(values=[float("inf"), -float("inf"), 0.0, 0.0, 0.0, 0.0]).all_finite()


# ---------------------------------------------------------------------------------------- no per-round allocation

ROUNDS = 6
PARAMS = 20_000


def pair_view(rank: int) -> OverlayView:
    other = 1 - rank
    return OverlayView(rank=rank, labels=("A", "B"), self_weight=0.5, in_weights={other: 0.5},
                       out_neighbours=(other,), transit_ms={other: 1.0})


def buffer_pointers(mixer: Mixer) -> list[int]:
    return [mixer.message.buffer.data_ptr()] + [m.buffer.data_ptr() for pair in mixer._inbox.values() for m in pair]


def allocation_worker(rank, world, out_dir):
    from torch.profiler import ProfilerActivity, profile

    view = pair_view(rank)
    msg = FlatMessage(PARAMS)
    msg.payload.copy_(torch.linspace(-1, 1, PARAMS) * (rank + 1))
    mixer = Mixer(view, msg, LinkLayer(view, emulate=False, compute_ms=1.0), timeout_s=30)
    r, result = 0, {name: {"rejected": 0} for name in available_checksums()}

    def rounds(name: str, count: int, *, last: bool = False) -> None:
        nonlocal r
        msg.checksum_name = name
        for k in range(count):
            result[name]["rejected"] += mixer.mix_(r, last=last and k == count - 1).rejected
            r += 1

    for name in result:
        rounds(name, 3)  # warm-up: gloo's pairs, lazy imports, first calls
    pointers = buffer_pointers(mixer)
    for name in result:  # Python and numpy objects (tracemalloc sees numpy's arrays)
        tracemalloc.start()
        base = tracemalloc.get_traced_memory()[0]
        rounds(name, ROUNDS)
        result[name]["python_peak"] = tracemalloc.get_traced_memory()[1] - base
        tracemalloc.stop()
    # Tensors: the profiler's allocation records. No receive may be outstanding when it stops (gloo would
    # report the finished work to a profiler that is gone: a crash at exit), hence one session, ending on
    # a last round.
    names = list(result)
    with profile(activities=[ProfilerActivity.CPU], profile_memory=True) as prof:
        for name in names:
            rounds(name, ROUNDS, last=name == names[-1])
    result["torch_allocs"] = [(e.name, e.cpu_memory_usage) for e in prof.events() if e.cpu_memory_usage > 0]
    # the same buffers (one-pass mixing trades the model's buffer with received ones, never makes a new one)
    result["same_buffers"] = sorted(buffer_pointers(mixer)) == sorted(pointers)
    (Path(out_dir) / f"alloc_{rank}.json").write_text(json.dumps(result))


def test_mix_allocates_nothing_per_round(tmp_path):
    spawn(allocation_worker, 2, str(tmp_path))
    payload_bytes = PARAMS * 4
    for rank in range(2):
        result = json.loads((tmp_path / f"alloc_{rank}.json").read_text())
        assert result.pop("torch_allocs") == [], rank  # no tensor at all, not even a scalar
        assert result.pop("same_buffers"), rank  # the message and both inbox sets stay where they were
        assert set(result) == set(available_checksums())
        for name, got in result.items():
            assert got["rejected"] == 0, (rank, name)
            # a few small objects per round (the gloo work handles, the stats), nothing payload-sized
            assert got["python_peak"] < payload_bytes / 8, (rank, name, got["python_peak"])


def point_to_point_worker(rank, world, out_dir):
    import torch.distributed as dist

    from dfl.comm import PointToPoint

    p2p, calls = PointToPoint(), []

    class Counted:  # in front of the process group: what reaches its own send and recv
        def __init__(self, group):
            self.group = group

        def send(self, tensors, dst, tag):
            calls.append("group.send")
            return self.group.send(tensors, dst, tag)

        def recv(self, tensors, src, tag):
            calls.append("group.recv")
            return self.group.recv(tensors, src, tag)

    p2p.world = Counted(p2p.world)
    peer = 1 - rank

    def swap(value: float) -> float:
        got = torch.zeros(4)
        recv, send = p2p.irecv(got, peer), p2p.isend(torch.full((4,), value), peer)
        recv.wait()
        send.wait()
        return got[0].item()

    direct = swap(float(rank))
    isend, irecv = dist.isend, dist.irecv
    dist.isend = lambda tensor, dst: (calls.append("dist.isend"), isend(tensor, dst=dst))[1]  # as dfl.audit does
    dist.irecv = lambda tensor, src: (calls.append("dist.irecv"), irecv(tensor, src=src))[1]
    try:
        through = swap(10.0 + rank)
    finally:
        dist.isend, dist.irecv = isend, irecv
    (Path(out_dir) / f"p2p_{rank}.json").write_text(json.dumps({"calls": calls, "got": [direct, through]}))


def test_point_to_point_posts_on_the_group_unless_torch_functions_were_replaced(tmp_path):
    spawn(point_to_point_worker, 2, str(tmp_path))
    for rank in range(2):
        result = json.loads((tmp_path / f"p2p_{rank}.json").read_text())
        assert result["got"] == [1 - rank, 11 - rank]
        # torch's own functions: straight to the group; replaced ones (an audit, a stand-in): through them
        assert result["calls"] == ["group.recv", "group.send", "dist.irecv", "dist.isend"], rank


# ---------------------------------------------------------------------------------------- the benchmark

TRIANGLE = """graph [
  name "triangle"
  distance_unit "km"
  node [ id 0 label "A" ]
  node [ id 1 label "B" ]
  node [ id 2 label "C" ]
  edge [ source 0 target 1 distance 100.0 ]
  edge [ source 1 target 2 distance 250.0 ]
  edge [ source 2 target 0 distance 400.0 ]
]
"""


def test_the_benchmark_runs_end_to_end_at_a_tiny_size(tmp_path, capsys):
    gml = tmp_path / "triangle.gml"
    gml.write_text(TRIANGLE)
    out = tmp_path / "exchange.json"
    assert exchange.main(["--topology", str(gml), "--params", "2000", "--rounds", "4", "--block", "2",
                          "--repeats", "2", "--out", str(out)]) == 0
    rows = json.loads(out.read_text())
    # with dfl's one-pass check built, XXH3 is timed a second time as the two passes an install without it makes
    assert [r["checksum"] for r in rows] == available_checksums() + [exchange.TWO_PASS] * (flat.KERNEL is not None)
    for r in rows:
        assert r["silos"] == 3 and r["design"] == "ring" and r["message_bytes"] == flat.message_numel(2000) * 4
        assert r["machine"] == machine()  # the figures keep the machine they were measured on
        for key in ("wall_ratio", "cpu_ratio", "preposted_wall_ratio", "bare_wall_ms", "mix_wall_ms", "passes_wall_ms",
                    "passes_wall_ratio"):
            assert math.isfinite(r[key]) and r[key] > 0, (key, r)
        # two federations: the row is the lower-median run's, and both runs' ratios travel with it
        assert r["repeats"] == 2 and len(r["wall_ratio_runs"]) == 2
        assert r["wall_ratio"] == min(r["wall_ratio_runs"]) == r["wall_ratio_runs"][r["median_of_run"] - 1]
    printed = capsys.readouterr().out
    assert "run 1 of 2:" in printed and "run 2 of 2:" in printed
    low, high = min(rows[0]["wall_ratio_runs"]), max(rows[0]["wall_ratio_runs"])
    assert "mix_ / bare (wall)" in printed and f"**{rows[0]['wall_ratio']:.2f}** ({low:.2f}-{high:.2f} in 2 runs)" in printed
    assert "bare + passes / bare (wall)" in printed


def test_repeated_federations_report_the_median_run_whole():
    def run(*ratios):
        return [{"checksum": name, "wall_ratio": x, "mix_wall_ms": 10.0 * x} for name, x in zip(("crc32", "xxh3"), ratios)]

    rows = exchange.median_run([run(1.9, 1.6), run(2.1, 1.4), run(1.7, 1.5)])
    # per checksum the run whose ratio is the median, every figure from that run; not a blend of runs
    assert [(r["checksum"], r["wall_ratio"], r["mix_wall_ms"], r["median_of_run"]) for r in rows] == \
        [("crc32", 1.9, 19.0, 1), ("xxh3", 1.5, 15.0, 3)]
    assert rows[1]["wall_ratio_runs"] == [1.6, 1.4, 1.5] and rows[1]["repeats"] == 3
    assert exchange._ratio_cell(rows[1]) == "**1.50** (1.40-1.60 in 3 runs)"
    assert exchange._ratio_cell(run(1.25, 1.0)[0]) == "**1.25**"  # one federation: no spread to show


def test_the_benchmark_refuses_zero_repeats():
    with pytest.raises(exchange.DflError, match="--repeats"):
        exchange.main(["--repeats", "0"])


def passes_worker(rank, world, out_dir):
    """Two rounds from the same start: the benchmark's bare + passes exchange, then Mixer.mix_."""
    view = pair_view(rank)
    msg = FlatMessage(PARAMS)
    passes, mixer = exchange.PassesExchange(view, msg), Mixer(view, msg, LinkLayer(view, emulate=False))
    rounds = {"passes": lambda r: passes.run(last=r == 1), "mix_": lambda r: mixer.mix_(r, last=r == 1)}
    out = {"start": torch.linspace(-1, 1, PARAMS) * (rank + 1) + rank}
    for name, step in rounds.items():
        msg.payload.copy_(out["start"])
        for r in range(2):
            step(r)
        out[name] = msg.payload.clone()
    torch.save(out, Path(out_dir) / f"passes_{rank}.pt")


def test_the_benchmarks_passes_variant_mixes_as_mix_does(tmp_path):
    spawn(passes_worker, 2, str(tmp_path))
    got = [torch.load(tmp_path / f"passes_{rank}.pt") for rank in range(2)]
    for rank in range(2):
        assert not torch.equal(got[rank]["passes"], got[rank]["start"])  # it did mix
        assert torch.equal(got[rank]["passes"], got[rank]["mix_"]), rank  # through the same arithmetic
    # two rounds of a 0.5/0.5 pair: both silos end at the pair's mean
    assert torch.allclose(got[0]["passes"], (got[0]["start"] + got[1]["start"]) / 2)


def trio_view(rank: int) -> OverlayView:
    others = [j for j in range(3) if j != rank]
    return OverlayView(rank=rank, labels=("A", "B", "C"), self_weight=1 / 3, in_weights={j: 1 / 3 for j in others},
                       out_neighbours=tuple(others), transit_ms={j: 1.0 for j in others})


def one_pass_worker(rank, world, out_dir):
    """Four rounds of SGD and mix_ on a real model, mixed in one pass and then in two, from the same start.

    In round 2 silo C sends a non-finite value, which A and B refuse (one of their two terms).
    """
    from dfl.flat import flatten_into

    torch.manual_seed(0)
    model = torch.nn.Sequential(torch.nn.Linear(30, 40), torch.nn.Tanh(), torch.nn.Linear(40, 1))
    msg = flatten_into(model)
    start = torch.linspace(-1, 1, msg.num_params) * (rank + 1)
    x, y = torch.linspace(-1, 1, 8 * 30).view(8, 30), torch.linspace(0, 1, 8).view(8, 1)
    view, out = trio_view(rank), {}
    for one_pass in (True, False):
        msg.payload.copy_(start)
        mixer = Mixer(view, msg, LinkLayer(view, emulate=False), one_pass=one_pass)
        opt = torch.optim.SGD(model.parameters(), lr=0.1)
        rows, rejected = [], 0
        for r in range(4):
            opt.zero_grad()
            torch.nn.functional.mse_loss(model(x), y).backward()
            opt.step()  # through the Parameters: they must live in the message's buffer, wherever it is now
            if rank == 2 and r == 2:
                msg.payload[5] = float("inf")
            rejected += mixer.mix_(r, last=r == 3).rejected
            if rank == 2 and r == 2:
                msg.payload[5] = 0.0
            lo, hi = msg.buffer.data_ptr(), msg.buffer.data_ptr() + msg.nbytes
            assert all(lo <= p.data_ptr() < hi for p in model.parameters()), (one_pass, r)
            rows.append(msg.payload.clone())
        out[one_pass] = {"rows": rows, "rejected": rejected, "folded": mixer._fold_in_boxes}
    torch.save(out, Path(out_dir) / f"one_pass_{rank}.pt")


def test_one_pass_mixing_equals_checking_then_mixing(tmp_path):
    spawn(one_pass_worker, 3, str(tmp_path))
    for rank in range(3):
        got = torch.load(tmp_path / f"one_pass_{rank}.pt")
        one, two = got[True], got[False]
        assert one["folded"] is (flat.MIX_IN_ONE_PASS and flat.KERNEL is not None) and two["folded"] is False
        assert one["folded"], "this install should check and mix in one pass (see test_flat_kernel.py)"
        assert one["rejected"] == two["rejected"] == (1 if rank < 2 else 0), rank
        for r in range(2):  # before the refusal: the same arithmetic, bit for bit
            assert torch.equal(one["rows"][r], two["rows"][r]), (rank, r)
        for r in range(2, 4):  # a refused weight is folded back to the silo's own as it comes: rounding only
            assert torch.allclose(one["rows"][r], two["rows"][r], rtol=1e-5, atol=1e-6), (rank, r)
        assert not torch.equal(one["rows"][0], one["rows"][1])


def test_the_benchmark_refuses_a_checksum_it_cannot_time():
    from dfl.errors import DflError

    with pytest.raises(DflError, match="--checksums 'md5': this install computes crc32"):
        exchange.parse_checksums("md5")
