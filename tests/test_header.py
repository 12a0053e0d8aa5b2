"""Every field of a message header is checked before use; the link layer's hold is bounded.

Unit tests of :func:`dfl.comm.problem_with` field by field, of :class:`dfl.links.LinkLayer`'s
bounded hold, of :class:`dfl.comm.Mixer` over an in-process stand-in for gloo, and one run of
real gloo processes on loopback where a silo sends a wrong round, a corrupted payload and a
stamp from the future.
"""

import logging
import math
import time
from pathlib import Path

import numpy as np
import pytest
import torch

from dfl import comm
from dfl.comm import Mixer, PeerFailure, problem_with
from dfl.flat import HEADER_FIELDS, FlatMessage
from dfl.links import LinkLayer
from dfl.mixing import OverlayView

from procs import spawn

N = 6  # parameters per message: the checks do not depend on the size
ROUND, SENDER, VIRTUAL_S, WALL_S = 5, 1, 2.0, 100.0
NAN, INF = float("nan"), float("inf")


def sealed(**header) -> FlatMessage:
    """A healthy message from ``SENDER`` for ``ROUND``, then header fields overwritten as given."""
    msg = FlatMessage(N)
    msg.payload.copy_(torch.arange(N, dtype=torch.float32) + 0.5)
    msg.seal(round=ROUND, sender=SENDER, virtual_s=VIRTUAL_S, wall_s=WALL_S)
    for field, value in header.items():
        msg.header[HEADER_FIELDS.index(field)] = value
    return msg


def check(msg: FlatMessage, *, virtual_now: float | None = 1.0, wall_now: float | None = WALL_S + 0.5):
    return problem_with(msg, SENDER, ROUND, virtual_now=virtual_now, wall_now=wall_now)


# ---------------------------------------------------------------------------------------- problem_with


def test_healthy_message_is_accepted():
    assert check(sealed()) is None
    assert problem_with(sealed(), SENDER, ROUND) is None  # without the receiver's clocks too (sfl's call)


BAD_FIELDS = [
    ("round", NAN, "has round nan, not an integer"),
    ("round", INF, "has round inf, not an integer"),
    ("round", 5.5, "has round 5.5, not an integer"),
    ("round", 4.0, "has round 4, expected 5"),
    ("round", 1e20, "has round 1e+20, expected 5"),
    ("round", 1234567.0, "has round 1234567, expected 5"),
    ("sender", NAN, "has sender nan, not an integer"),
    ("sender", 1.25, "has sender 1.25, not an integer"),
    ("sender", 2.0, "has sender 2, expected 1"),
    ("sender", -1.0, "has sender -1, expected 1"),
    ("wall_s", NAN, "has wall_s nan, not a time"),
    ("wall_s", INF, "has wall_s inf, not a time"),
    ("wall_s", -INF, "has wall_s -inf, not a time"),
    ("wall_s", -1.0, "has wall_s -1, not a time"),
    ("wall_s", 1e12, "has wall_s 1e+12, not a time"),
    ("wall_s", WALL_S + 3.0, "has wall_s 103, 2.5 s ahead of this host's monotonic clock"),
    ("virtual_s", NAN, "has virtual_s nan, not a time"),
    ("virtual_s", INF, "has virtual_s inf, not a time"),
    ("virtual_s", -1.0, "has virtual_s -1, not a time"),
    ("virtual_s", 1e12, "has virtual_s 1e+12, not a time"),
    ("virtual_s", 1.0 + 2e6, "has virtual_s 2e+06, 2e+06 s ahead of this silo's emulated clock"),
    ("crc32", NAN, "fails its crc32 checksum (header nan"),
    ("crc32", 0.5, "fails its crc32 checksum (header 0.5"),
]


@pytest.mark.parametrize("field, value, reason", BAD_FIELDS)
def test_bad_header_field_is_refused_naming_it(field, value, reason):
    got = check(sealed(**{field: value}))
    assert got is not None and reason in got, got
    assert field in got


def test_wrong_crc_value_is_refused():
    msg = sealed()
    msg.header[HEADER_FIELDS.index("crc32")] = msg.checksum() ^ 1
    assert check(msg).startswith("fails its crc32 checksum")


@pytest.mark.parametrize("byte", [0, 3, 4 * N - 1])
def test_flipped_payload_byte_fails_the_crc(byte):
    msg = sealed()
    before = msg.checksum()
    msg.payload.numpy().view(np.uint8)[byte] ^= 0x10  # a bit flipped in transit, after sealing
    assert msg.checksum() != before
    got = check(msg)
    assert got == f"fails its crc32 checksum (header {before}, payload {msg.checksum()})"


def test_corruption_to_nan_is_reported_as_crc_not_divergence():
    msg = sealed()
    msg.payload.numpy().view(np.uint32)[2] = 0x7FC00000  # a NaN pattern that the sender never sealed
    assert "crc32" in check(msg)


def test_non_finite_values_sealed_by_the_sender_are_refused():
    msg = FlatMessage(N)
    msg.payload[1] = float("inf")
    msg.seal(round=ROUND, sender=SENDER, virtual_s=VIRTUAL_S, wall_s=WALL_S)
    assert check(msg) == "holds non-finite values"


EDGE_VALUES = {
    "round": [ROUND, ROUND - 1, ROUND + 0.5, NAN, INF, -0.0],
    "sender": [SENDER, 0.0, SENDER + 1e-9, NAN],
    "virtual_s": [VIRTUAL_S, 0.0, -0.0, -1e-300, comm.MAX_TIME_S, comm.MAX_TIME_S * (1 + 1e-15), 1.0 + comm.VIRTUAL_AHEAD_S,
                  NAN, INF],
    "wall_s": [WALL_S, 0.0, comm.MAX_TIME_S, WALL_S + 0.5 + comm.WALL_AHEAD_S, WALL_S + 0.5 + 1.5, NAN, -INF],
    "crc32": [None, 0.0, 2.0**53 - 1, 2.0**53, 2 * 2.0**32 + 0.5, 3 * 2.0**32, -1.0, NAN],  # None: as sealed
}


@pytest.mark.parametrize("field", list(EDGE_VALUES))
@pytest.mark.parametrize("clocks", [{}, {"virtual_now": 1.0, "wall_now": WALL_S + 0.5}, {"virtual_now": NAN}])
def test_the_quick_accept_agrees_with_the_field_by_field_checks(field, clocks):
    # header_problem passes a usual header in a few comparisons and sends every other one through
    # field_problem: for each edge value of each field, both must give the same answer.
    for value in EDGE_VALUES[field]:
        msg = sealed() if value is None else sealed(**{field: value})
        quick, head = comm.header_problem(msg, SENDER, ROUND, **clocks)
        assert quick == comm.field_problem(head, SENDER, ROUND, **clocks), (field, value)


def test_the_quick_accept_refuses_a_kind_this_silo_cannot_compute(monkeypatch):
    from dfl import flat

    msg = sealed()
    monkeypatch.setitem(flat.IMPLEMENTATIONS, msg.checksum_name, None)  # as on an install without its package
    assert check(msg).startswith(f"uses checksum {msg.checksum_name}, which this silo cannot compute")


def test_first_bad_field_is_the_one_named():
    got = check(sealed(round=NAN, sender=NAN, wall_s=NAN, crc32=NAN))
    assert got == "has round nan, not an integer"


def test_bounds_are_where_the_comments_say():
    assert check(sealed(wall_s=WALL_S + 0.5 + comm.WALL_AHEAD_S * 0.9)) is None  # clock-read slack
    assert "wall_s" in check(sealed(wall_s=WALL_S + 0.5 + comm.WALL_AHEAD_S * 1.1))
    assert check(sealed(wall_s=0.5)) is None  # an old stamp is harmless (no hold)
    assert check(sealed(virtual_s=1.0 + comm.VIRTUAL_AHEAD_S * 0.9)) is None
    assert "virtual_s" in check(sealed(virtual_s=1.0 + comm.VIRTUAL_AHEAD_S * 1.1))
    assert check(sealed(virtual_s=0.0, wall_s=0.0), virtual_now=50.0) is None  # a lagging neighbour is fine


def test_without_receiver_clocks_only_absolute_bounds_apply():
    # Without link emulation (or across hosts) the wall stamp is not compared with this host's clock.
    far = sealed(wall_s=WALL_S + 5e5, virtual_s=1.0 + 5e6)
    assert "virtual_s" in check(far, wall_now=None)
    assert check(far, virtual_now=None, wall_now=None) is None
    assert "wall_s" in check(far, virtual_now=None)
    assert "not a time" in check(sealed(wall_s=1e12), virtual_now=None, wall_now=None)


def test_no_header_bit_pattern_raises():
    rng = np.random.default_rng(0)
    reasons = set()
    for _ in range(2000):
        msg = sealed()
        bits = rng.integers(0, 2**64, size=len(HEADER_FIELDS), dtype=np.uint64, endpoint=False)
        msg.header.copy_(torch.from_numpy(bits.view(np.float64)))
        got = check(msg)  # must return, never raise (int() of NaN once did)
        assert got is not None
        reasons.add(got.split(",")[0].split(" ")[1])
    assert reasons == {"round"}  # random bits are almost never an integer


# ---------------------------------------------------------------------------------------- LinkLayer


def view_of(rank: int, world: int, transit_ms: float = 1.0) -> OverlayView:
    """Silo ``rank`` of a complete overlay of ``world`` silos with equal weights."""
    others = tuple(j for j in range(world) if j != rank)
    return OverlayView(rank=rank, labels=tuple("ABCD"[:world]), self_weight=1.0 / world,
                       in_weights={j: 1.0 / world for j in others}, out_neighbours=others,
                       transit_ms={j: transit_ms for j in others})


def test_hold_for_a_far_future_stamp_is_bounded(caplog):
    links = LinkLayer(view_of(0, 2), emulate=True, compute_ms=1.0, max_hold_s=0.2)
    t0 = time.monotonic()
    with caplog.at_level(logging.WARNING, logger="dfl.links"):
        slept = links.deliver({1: (0.0, time.monotonic() + 1e12)})
    took = time.monotonic() - t0
    assert slept == pytest.approx(0.2)
    assert 0.19 <= took < 2.0
    assert "holding them only 0.2 s" in caplog.text


def test_call_bound_replaces_the_default():
    links = LinkLayer(view_of(0, 2), emulate=True, compute_ms=1.0)
    assert links.max_hold_s == 30.0  # comm.timeout_s's default
    t0 = time.monotonic()
    assert links.deliver({1: (0.0, time.monotonic() + 1e6)}, max_hold_s=0.05) == pytest.approx(0.05)
    assert time.monotonic() - t0 < 2.0


def test_hold_for_a_normal_stamp_is_the_transit():
    links = LinkLayer(view_of(0, 2, transit_ms=80.0), emulate=True, compute_ms=1.0, max_hold_s=5.0)
    slept = links.deliver({1: (3.0, time.monotonic())})
    assert 0.04 < slept <= 0.08
    assert links.virtual_s == pytest.approx(3.08)


def test_emulated_links_really_hold_messages_on_the_wall_clock():
    """The time passes for real (measured around deliver), and not at all with links off."""
    transit_s = 0.25
    on = LinkLayer(view_of(0, 2, transit_ms=transit_s * 1e3), emulate=True, compute_ms=1.0, max_hold_s=5.0)
    t0 = time.monotonic()
    on.deliver({1: (0.0, t0)})
    assert time.monotonic() - t0 >= transit_s
    off = LinkLayer(view_of(0, 2, transit_ms=transit_s * 1e3), emulate=False, compute_ms=1.0, max_hold_s=5.0)
    t0 = time.monotonic()
    assert off.deliver({1: (0.0, t0)}) == 0.0
    assert time.monotonic() - t0 < 0.05


def test_nan_stamp_means_no_hold():
    links = LinkLayer(view_of(0, 2), emulate=True, compute_ms=1.0, max_hold_s=5.0)
    assert links.deliver({1: (0.0, NAN)}) == 0.0
    assert links.hold_s(NAN, 5.0) == 0.0 and links.hold_s(-math.inf, 5.0) == 0.0


# ---------------------------------------------------------------------------------------- Mixer, in process


class _Done:
    def wait(self, timeout=None):
        return True


@pytest.fixture
def outbox(monkeypatch):
    """An in-process stand-in for gloo: a receive from j is filled at once from ``outbox[j]``."""
    sent: dict[int, FlatMessage] = {}

    def irecv(buffer, src):
        buffer.copy_(sent[src].buffer)
        return _Done()

    monkeypatch.setattr(comm.dist, "irecv", irecv)
    monkeypatch.setattr(comm.dist, "isend", lambda buffer, dst: _Done())
    return sent


def own_message(value: float) -> FlatMessage:
    msg = FlatMessage(N)
    msg.payload.fill_(value)
    return msg


def neighbour_message(r: int, value: float, **header) -> FlatMessage:
    """Silo 1's message for round ``r``, stamped now, then header fields overwritten as given."""
    msg = own_message(value)
    msg.seal(round=r, sender=1, virtual_s=0.0, wall_s=time.monotonic())
    for field, v in header.items():
        msg.header[HEADER_FIELDS.index(field)] = v
    return msg


def test_mixer_bounds_the_hold_by_its_timeout(outbox):
    # A 60 s transit with a 0.2 s timeout: the hold stops at the timeout, the emulated clock still counts 60 s.
    links = LinkLayer(view_of(0, 2, transit_ms=60_000.0), emulate=True, compute_ms=1.0)
    mixer = Mixer(links.view, own_message(1.0), links, timeout_s=0.2)
    outbox[1] = neighbour_message(0, 3.0)
    t0 = time.monotonic()
    stats = mixer.mix_(0, last=True)
    assert time.monotonic() - t0 < 5.0
    assert stats.rejected == 0 and stats.link_s == pytest.approx(0.2)
    assert torch.allclose(mixer.message.payload, torch.full((N,), 2.0))
    assert links.virtual_s == pytest.approx(60.0)


def test_mixer_refuses_a_nan_round_then_aborts_naming_the_peer(outbox, caplog):
    links = LinkLayer(view_of(0, 2), emulate=True, compute_ms=1.0)
    mixer = Mixer(links.view, own_message(1.0), links, timeout_s=5.0, max_bad_messages=2)
    outbox[1] = neighbour_message(0, 3.0, round=NAN)
    with caplog.at_level(logging.WARNING, logger="dfl.comm"):
        stats = mixer.mix_(0, last=True)
    assert stats.rejected == 1
    assert torch.equal(mixer.message.payload, torch.ones(N))  # the neighbour's weight stayed with silo 0
    assert "message from silo 1 (B) in round 0 has round nan, not an integer" in caplog.text
    outbox[1] = neighbour_message(1, 3.0, wall_s=1e12)
    with pytest.raises(PeerFailure, match=r"2 bad messages in a row from silo 1 \(B\) .*has wall_s 1e\+12"):
        mixer.mix_(1, last=True)


def test_mixer_accepts_after_a_bad_message_and_resets_the_streak(outbox):
    links = LinkLayer(view_of(0, 2), emulate=False, compute_ms=1.0)
    mixer = Mixer(links.view, own_message(1.0), links, timeout_s=5.0, max_bad_messages=2)
    for r, header, rejected, want in [(0, {"sender": 0.0}, 1, 1.0), (1, {}, 0, 2.0), (2, {"round": 1.0}, 1, 2.0)]:
        outbox[1] = neighbour_message(r, 3.0, **header)
        stats = mixer.mix_(r, last=True)
        assert stats.rejected == rejected
        assert torch.allclose(mixer.message.payload, torch.full((N,), want))


# ---------------------------------------------------------------------------------------- real gloo processes

BAD = 1  # the misbehaving silo
WORLD = 3
ROUNDS = 4
#: What BAD's message is in each round, and the reason its receivers must give.
PLAN = {0: "has round 7, expected 0", 1: "fails its crc32 checksum", 2: None, 3: "has wall_s"}


class MisbehavingMessage(FlatMessage):
    """A sender whose messages are for the wrong round, corrupted after sealing, healthy, then from the future."""

    def seal(self, *, round: int, sender: int, virtual_s: float, wall_s: float) -> None:
        super().seal(round=round + 7 if round == 0 else round, sender=sender, virtual_s=virtual_s,
                     wall_s=wall_s + 5.0 if round == 3 else wall_s)
        if round == 1:
            self.payload[0] += 1.0  # changed after the CRC was taken, as a flipped bit in transit would


class Reasons(logging.Handler):
    def __init__(self) -> None:
        super().__init__(logging.WARNING)
        self.messages: list[str] = []

    def emit(self, record: logging.LogRecord) -> None:
        self.messages.append(record.getMessage())


def header_worker(rank, world, out_dir):
    view = view_of(rank, world)
    msg = (MisbehavingMessage if rank == BAD else FlatMessage)(N)
    msg.payload.copy_(torch.arange(N, dtype=torch.float32) + 10.0 * (rank + 1))
    links = LinkLayer(view, emulate=True, compute_ms=1.0)
    mixer = Mixer(view, msg, links, timeout_s=20, max_bad_messages=3)
    reasons = Reasons()
    logging.getLogger("dfl.comm").addHandler(reasons)
    log = []
    try:
        for r in range(ROUNDS):
            msg.payload.add_(float(rank + r))  # a stand-in for local training
            before = msg.payload.clone()
            stats = mixer.mix_(r, last=r == ROUNDS - 1)
            log.append({"rejected": stats.rejected, "link_s": stats.link_s, "before": before,
                        "after": msg.payload.clone()})
    except Exception as exc:  # noqa: BLE001 - the test inspects what was raised
        log.append({"error": f"{type(exc).__name__}: {exc}"})
    torch.save({"log": log, "reasons": reasons.messages}, Path(out_dir) / f"log_{rank}.pt")


def test_wrong_round_bad_crc_and_future_stamp_are_refused_by_real_receivers(tmp_path):
    spawn(header_worker, WORLD, str(tmp_path))
    runs = [torch.load(tmp_path / f"log_{r}.pt", weights_only=False) for r in range(WORLD)]
    for run in runs:
        assert len(run["log"]) == ROUNDS and "error" not in run["log"][-1], run["log"][-1]
    assert [x["rejected"] for x in runs[BAD]["log"]] == [0] * ROUNDS and runs[BAD]["reasons"] == []
    healthy = [r for r in range(WORLD) if r != BAD]
    for i in healthy:
        (k,) = [j for j in healthy if j != i]
        log = runs[i]["log"]
        assert [x["rejected"] for x in log] == [0 if PLAN[r] is None else 1 for r in range(ROUNDS)]
        want_reasons = [why for why in PLAN.values() if why is not None]
        assert len(runs[i]["reasons"]) == len(want_reasons)
        for got, why in zip(runs[i]["reasons"], want_reasons):
            assert f"message from silo {BAD} (B)" in got and why in got, got
        assert all(x["link_s"] < 0.5 for x in log)  # the stamp 5 s ahead was refused, not slept on
        for r, x in enumerate(log):
            if PLAN[r] is None:  # mixed: the mean of all three (complete overlay, A = 1/3)
                want = sum(runs[j]["log"][r]["before"].double() for j in range(WORLD)) / 3
            else:  # refused: silo BAD's weight stays with the receiver
                want = (2 * x["before"].double() + runs[k]["log"][r]["before"].double()) / 3
            assert torch.allclose(x["after"].double(), want, atol=1e-4), (i, r)
