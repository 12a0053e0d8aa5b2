"""Point-to-point exchange of flat parameter messages with in- and out-neighbours.

The training loop sees one call, :meth:`Mixer.mix_`; this module is the only
one that touches ``torch.distributed`` send/recv.

Order of operations, chosen so no overlay can deadlock and a fast sender is
never held up by a slow receiver:

1. the receives for round r are posted as soon as round r-1's have arrived
   (two buffer sets per in-neighbour, alternating); gloo's I/O thread fills a
   posted receive without anyone waiting on it;
2. in round r a silo posts its sends, then waits on its receives, then on its
   sends. A send waits only for a receive its peer posted a round earlier, and
   that depends only on round r-1 messages, so by induction on r nothing
   waits in a cycle.

A multigraph's pipelined edge (used every n-th round, :mod:`dfl.multigraph`)
keeps the same shape: its receiver posts the receive for round k0 + n as soon
as round k0's message arrived, the sender posts that message right after it
mixes in round k0 and waits on it in round k0 + 1, which needs only the
receiver's round k0, so the induction holds.

At most one receive and one send are outstanding per ordered pair, the shape
gloo handles reliably. Each wait has a deadline; a silent or dead neighbour
becomes a :class:`PeerFailure` that names it and the round.
"""

from __future__ import annotations

import logging
import math
import re
import time
from dataclasses import dataclass
from datetime import timedelta
from typing import TYPE_CHECKING

import networkx as nx
import torch
import torch.distributed as dist
from torch import nn
from torch.distributed import distributed_c10d

from dfl import multigraph, overlay
from dfl.compress import PublicCopy, WireMessage, is_keyframe, wire_nbytes
from dfl.delay import DelayParams
from dfl.flat import CHECKSUM_PACKAGES, CHECKSUMS, IMPLEMENTATIONS, KIND_SCALE, FlatMessage, checksum_name, flatten_into
from dfl.links import LinkLayer
from dfl.mixing import OverlayView, average_into_

if TYPE_CHECKING:
    from dfl.config import Config
    from dfl.topology import Topology

log = logging.getLogger(__name__)


class PeerFailure(RuntimeError):
    """A neighbour went silent, died, or kept sending unusable messages."""


def gloo_reason(exc: BaseException) -> str:
    """The useful part of a gloo error: no source location, no boilerplate advice."""
    text = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
    text = re.sub(r"\[[^\]]*\.(cc|cpp|h):\d+\]\s*", "", text)
    return text.split(". This is typically")[0].strip()


def wait_for(work: dist.Work, deadline: float, *, me: str, peer: str, round: int, what: str,
             timeout_s: float) -> None:
    """Wait for one send or receive until ``deadline``; failures name the peer and round."""
    remaining = max(0.001, deadline - time.monotonic())
    try:
        work.wait(timeout=timedelta(seconds=remaining))
    except RuntimeError as exc:
        reason = gloo_reason(exc)
        if "timed out" in reason.lower() or "timeout" in reason.lower():
            raise PeerFailure(f"{me}: {what} {peer} in round {round} within {timeout_s:g} s "
                              "(the peer is silent)") from exc
        raise PeerFailure(f"{me}: lost {peer} in round {round} ({reason})") from exc


#: No emulated or monotonic time reaches this (about 32 years): a larger stamp is garbage whoever reads it.
MAX_TIME_S = 1e9
#: How far a neighbour's emulated clock may lead this silo's. In lockstep rounds the lead is bounded by a few
#: rounds' compute and transit along the overlay (seconds, at worst hours of CPU per round); 1e6 s (11.6 days)
#: is orders of magnitude beyond that and still stops a garbage stamp from poisoning the max-plus clock for good.
VIRTUAL_AHEAD_S = 1e6
#: How far a sender's monotonic stamp may lead the receiver's clock. On one host it never does (it is taken
#: before the send and compared after the receive completes); the slack only absorbs clock-read jitter.
WALL_AHEAD_S = 1.0


def _show(value: float) -> str:
    """A header value for a reason: integers (rounds, ranks, CRCs) in full, anything else short."""
    return f"{value:.0f}" if value.is_integer() and abs(value) < 2**53 else f"{value:g}"


def _integer_problem(field: str, value: float, expected: int) -> str | None:
    """Why a header field that must equal ``expected`` does not, or None."""
    if not value.is_integer():  # False for NaN and infinities too, so int() never sees them
        return f"has {field} {value:g}, not an integer"
    if value != expected:
        return f"has {field} {_show(value)}, expected {expected}"
    return None


def _time_problem(field: str, value: float, now: float | None, ahead_s: float, clock: str,
                  note: str = "") -> str | None:
    """Why a header time stamp is unusable, or None.

    Args:
        field: The header field, for the reason.
        value: Its value (seconds).
        now: The receiver's reading of the same clock, or None to skip the comparison.
        ahead_s: How far ``value`` may lead ``now``.
        clock: The clock's name, for the reason.
        note: A hint added to a reason about ``now``.
    """
    if not (math.isfinite(value) and 0.0 <= value <= MAX_TIME_S):
        return f"has {field} {value:g}, not a time in [0, {MAX_TIME_S:g}] s"
    if now is not None and value - now > ahead_s:
        return f"has {field} {value:g}, {value - now:g} s ahead of {clock} (at most {ahead_s:g} s{note})"
    return None


def _checksum_problem(value: float) -> str | None:
    """Why a header checksum field cannot be verified on this silo, or None.

    The field is ``kind * 2**32 + value`` (:mod:`dfl.flat`). A field that is no such integer can
    match no payload; a kind this silo has no algorithm for is refused by name rather than
    compared under another algorithm.
    """
    if not (value.is_integer() and 0 <= value < 2**53):  # False for NaN and infinities too
        return f"fails its crc32 checksum (header {_show(value)}, not a checksum)"
    kind = int(value) // KIND_SCALE
    name = checksum_name(kind)
    if name is None:
        return f"has crc32 field of checksum kind {kind}, which no algorithm of this dfl has (known: " \
               + ", ".join(f"{k} {n}" for n, k in CHECKSUMS.items()) + ")"
    if IMPLEMENTATIONS[name] is None:
        return f"uses checksum {name}, which this silo cannot compute: it needs {CHECKSUM_PACKAGES[name]}"
    return None


def header_problem(msg: FlatMessage, sender: int, round: int, *, virtual_now: float | None = None,
                   wall_now: float | None = None) -> tuple[str | None, dict[str, float]]:
    """Why a received message's header must not be trusted, or None; with the header it read (once).

    The usual header passes in a few comparisons, each of which implies its field's check in
    :func:`field_problem`; a header they do not pass (NaN included) gets those checks, which name the field. On a
    core that ten other silos share a round's Python runs with cold caches, so the calls saved show in the round.
    """
    head = msg.read_header()
    v, w, c = head["virtual_s"], head["wall_s"], head["crc32"]
    if (head["round"] == round and head["sender"] == sender
            and 0.0 <= v <= MAX_TIME_S and (virtual_now is None or v - virtual_now <= VIRTUAL_AHEAD_S)
            and 0.0 <= w <= MAX_TIME_S and (wall_now is None or w - wall_now <= WALL_AHEAD_S)
            and c.is_integer()  # and of a kind this silo computes, which bounds it to [0, 2**53)
            and IMPLEMENTATIONS.get(checksum_name(int(c) // KIND_SCALE)) is not None):
        return None, head
    return field_problem(head, sender, round, virtual_now=virtual_now, wall_now=wall_now), head


def field_problem(head: dict[str, float], sender: int, round: int, *, virtual_now: float | None = None,
                  wall_now: float | None = None) -> str | None:
    """:func:`header_problem`'s answer for a header already read, field by field in header order."""
    return (_integer_problem("round", head["round"], round)
            or _integer_problem("sender", head["sender"], sender)
            or _time_problem("virtual_s", head["virtual_s"], virtual_now, VIRTUAL_AHEAD_S, "this silo's emulated clock")
            or _time_problem("wall_s", head["wall_s"], wall_now, WALL_AHEAD_S, "this host's monotonic clock",
                             "; wall-clock link emulation needs all silos on one host")
            or _checksum_problem(head["crc32"]))


def payload_problem(head: dict[str, float], crc: int, finite: bool) -> str | None:
    """Why a payload with this checksum field and finiteness must not be used under a sound ``head``, or None."""
    if head["crc32"] != crc:
        return f"fails its crc32 checksum (header {_show(head['crc32'])}, payload {crc})"
    if not finite:
        return "holds non-finite values"
    return None


def header_checksum(head: dict[str, float]) -> str:
    """The algorithm a sound header's checksum field names."""
    return checksum_name(int(head["crc32"]) // KIND_SCALE)


def check_message(msg: FlatMessage, sender: int, round: int, *, virtual_now: float | None = None,
                  wall_now: float | None = None) -> tuple[str | None, dict[str, float]]:
    """:func:`problem_with`'s reason, with the header it read (for the caller's stamps, so it is read once)."""
    problem, head = header_problem(msg, sender, round, virtual_now=virtual_now, wall_now=wall_now)
    if problem is not None:
        return problem, head
    # The payload only now, under the algorithm the sender named: its checksum and finiteness (one pass with XXH3).
    return payload_problem(head, *msg.verify(header_checksum(head))), head


def problem_with(msg: FlatMessage, sender: int, round: int, *, virtual_now: float | None = None,
                 wall_now: float | None = None) -> str | None:
    """Why a received message must not be used, or None if it is fine.

    Every header field is checked before anything uses it, the O(1) ones first; the
    payload is read only for a sound header. Nothing here raises: a malformed value
    becomes the reason, which names the field. The payload checksum is verified with the
    algorithm the header names; one this silo cannot compute is a reason, never a guess.

    Args:
        msg: The received message.
        sender: The rank it must come from.
        round: The round it must be for.
        virtual_now: The receiver's emulated clock, to refuse a stamp absurdly far ahead of it; None skips that.
        wall_now: The receiver's ``time.monotonic()`` where the wall stamp is used (links emulated), to refuse
            a stamp from the future; None skips that, as a clock on another host is not comparable.
    """
    return check_message(msg, sender, round, virtual_now=virtual_now, wall_now=wall_now)[0]


@dataclass
class MixStats:
    """What one round of mixing cost and what it received."""

    wait_s: float = 0.0  # sends posted to messages delivered: gloo, link emulation, the checks (and the one-pass mix)
    link_s: float = 0.0  # of which: sleeping out emulated transit
    bytes_sent: int = 0
    bytes_received: int = 0
    rejected: int = 0  # messages not mixed in (a bad header field, bad checksum, non-finite)


def delay_params(cfg: Config, payload_numel: int, *, compute_ms: float | None = None) -> DelayParams:
    """The run's delay-model parameters: M is the message as it goes on the wire (``comm.compression``),
    Tc ``compute_ms`` where given, else the configured one or 0."""
    return DelayParams(model_bits=8 * wire_nbytes(payload_numel, cfg.comm.compression),
                       compute_ms=(cfg.links.compute_ms or 0.0) if compute_ms is None else compute_ms,
                       local_steps=cfg.train.local_steps, access_up_gbps=cfg.links.access_up_gbps,
                       access_dn_gbps=cfg.links.access_dn_gbps, core_gbps=cfg.links.core_gbps)


def build_overlay(cfg: Config, topo: Topology, payload_numel: int) -> nx.DiGraph:
    """The run's overlay, as every silo and the one-process simulation build it (:func:`delay_params`)."""
    return overlay.build(cfg.topology.overlay, topo, delay_params(cfg, payload_numel), t_max=cfg.topology.t_max)


def starting_model(cfg: Config) -> tuple[nn.Module, FlatMessage]:
    """The model every silo of ``cfg`` starts from (seeded by ``train.seed``, so all alike), flattened into its
    message: the shared parameters, and with gradient tracking (``train.algorithm: gt``) the tracker beside them.

    The message's size sets the delays the overlay is built on (:func:`build_overlay`), so whatever rebuilds a
    run's overlay (the silos, the one-process simulation, ``dfl.plot``) starts here.
    """
    from dfl.models import build

    torch.manual_seed(cfg.train.seed)
    model = build(cfg.model.name, (cfg.data.channels, cfg.data.input_size, cfg.data.input_size), cfg.model.norm)
    return model, flatten_into(model, copies=2 if cfg.train.algorithm == "gt" else 1)


def next_due(every: int, round: int) -> int:
    """The first round after ``round`` in which an edge used every ``every``-th round delivers."""
    return (round // every + 1) * every


def first_due(every: int, round: int) -> int:
    """The first round from ``round`` on in which such an edge delivers."""
    return -(-round // every) * every


class ReceivedAverage:
    """``average_into_``'s running ``lerp`` over a silo's own message and the received ones, built in the received
    buffers: each step is written into the message being mixed in, in the pass that checks it
    (:meth:`FlatMessage.mix_received`), so the model is never written by a message that then fails.

    Per in-neighbour, in ``in_weights`` order: ``w = step(weight)``, then ``mix(box, w, name)`` and
    ``accept(box)`` or ``keep_own(w)`` (a refused message's weight stays with this silo, folded back to its own
    parameters as it comes: the same sum, rounded a little differently). :meth:`finish` makes the result the
    model's. Without a refusal the arithmetic is ``average_into_``'s, bit for bit.

    Args:
        own: This silo's message (the model's buffer).
        own_weight: Its weight, plus that of every in-neighbour with no message this round.
    """

    def __init__(self, own: FlatMessage, own_weight: float) -> None:
        self.own = own
        self.running = own  # the message whose buffer holds the average so far
        self.folded = own_weight

    def step(self, weight: float) -> float:
        """Count one more term of ``weight``: the lerp weight that takes it into the average so far."""
        self.folded += weight
        return weight / self.folded

    def mix(self, box: FlatMessage, w: float, name: str) -> tuple[int, bool]:
        """Check ``box`` under the checksum ``name`` and leave the average so far lerped with it (``w``) in it."""
        return box.mix_received(self.running, w, name)

    def accept(self, box: FlatMessage) -> None:
        self.running = box

    def keep_own(self, w: float) -> None:
        """The term just counted is not mixed in: this silo's own parameters take its place."""
        if self.running is not self.own:
            self.running.payload.lerp_(self.own.payload, w)

    def finish(self) -> None:
        """The average becomes the model's (:meth:`FlatMessage.take_storage`: nothing copied); call once no send
        or receive is posted on either buffer."""
        if self.running is not self.own:
            self.own.take_storage(self.running)


class PointToPoint:
    """Posts the Mixer's sends and receives on the default process group.

    ``dist.isend``/``dist.irecv`` check their arguments and look the group up again on every call (some fifteen
    Python calls each); the Mixer's buffers are made once and are float32 or bytes, so it posts through the group's
    own ``send``/``recv`` instead. Wherever ``dist.isend``/``dist.irecv`` are not torch's own functions any more
    (:mod:`dfl.audit` records through them; tests put an in-process stand-in for gloo there), every message goes
    through them, so nothing is posted past whoever replaced them.
    """

    def __init__(self) -> None:
        self.world = dist.group.WORLD if dist.is_available() and dist.is_initialized() else None

    def isend(self, buffer: torch.Tensor, dst: int) -> dist.Work:
        if dist.isend is distributed_c10d.isend and self.world is not None:
            return self.world.send([buffer], dst, 0)
        return dist.isend(buffer, dst=dst)

    def irecv(self, buffer: torch.Tensor, src: int) -> dist.Work:
        if dist.irecv is distributed_c10d.irecv and self.world is not None:
            return self.world.recv([buffer], src, 0)
        return dist.irecv(buffer, src=src)


#: dfl.audit attributes a call made through these to their caller (Mixer._post, Mixer._send_now, ...).
__audit_relays__ = frozenset({PointToPoint.isend.__code__, PointToPoint.irecv.__code__})


class Mixer:
    """DPASGD's averaging step for one silo: ``theta_i <- sum_j A[i][j] theta_j``.

    The whole payload is averaged: the parameters and, for gradient tracking,
    the tracker that follows them.

    On a multigraph overlay (:mod:`dfl.multigraph`) an edge used every n-th round
    (n > 1) is pipelined: the sender posts its freshly mixed parameters right after
    a strong round of the edge, and the receiver mixes them n rounds later. With a
    lossy ``compression`` (:mod:`dfl.compress`) messages carry encoded differences
    against public copies, and a silo mixes its copies of its in-neighbours.

    Args:
        view: This silo's overlay view (weights, neighbours, how often each edge is used).
        message: The flat buffer whose parameter part is the model.
        links: The link layer (delays and clocks).
        timeout_s: Deadline for any one neighbour's message, and the longest the link layer holds
            the messages of a round.
        max_bad_messages: Consecutive unusable messages from one peer before giving up.
        rounds: Rounds of the whole run: no message is sent or awaited for a round beyond them.
            None: only ``mix_(..., last=True)`` says so (enough where every edge is used every round).
        compression: ``comm.compression``, one of :data:`dfl.compress.ENCODINGS`.
        one_pass: Check and mix each received float32 message in one pass where the compiled kernel
            allows (:meth:`FlatMessage.can_mix_received`, the default); False checks, then mixes.
    """

    def __init__(self, view: OverlayView, message: FlatMessage, links: LinkLayer, *, timeout_s: float = 30.0,
                 max_bad_messages: int = 3, rounds: int | None = None, compression: str = "none",
                 one_pass: bool = True) -> None:
        self.view = view
        self.message = message
        self.links = links
        self.timeout_s = timeout_s
        self.max_bad_messages = max_bad_messages
        self.rounds = rounds
        self.compression = compression
        self.p2p = PointToPoint()
        numel = message.payload.numel()
        if compression == "none":
            def make():
                return FlatMessage(message.num_params, copies=message.copies)
        else:
            def make():
                return WireMessage(numel, compression)
        self._inbox = {j: (make(), make()) for j in view.in_weights}  # two per in-neighbour, alternating
        # Float32 messages checked and mixed in one pass: the mix lands in a received buffer, which then trades
        # places with the model's (FlatMessage.take_storage), so every inbox buffer can hold the model.
        self._fold_in_boxes = one_pass and compression == "none" and message.can_mix_received()
        if self._fold_in_boxes:
            for pair in self._inbox.values():
                for box in pair:
                    box.share_layout(message)
        self._slot = {j: 0 for j in view.in_weights}
        self._pending: dict[int, tuple[int, FlatMessage | WireMessage, dist.Work]] = {}  # j: (due round, box, work)
        self._bad_streak = {j: 0 for j in view.in_weights}
        # Out-neighbours served in the same rounds share one message: grouped by how often their edge is used.
        self._groups: dict[int, list[int]] = {}
        for o in view.out_neighbours:
            self._groups.setdefault(view.every_out(o), []).append(o)
        # What goes out: a lossy encoding has one wire message and one public copy per group; float32 sends the
        # live buffer in-round, and a pipelined group (n > 1) needs its own copy, in flight for n rounds.
        self._outbox: dict[int, FlatMessage | WireMessage] = {}
        self._public: dict[int, PublicCopy] = {}
        for every in self._groups:
            if compression != "none":
                self._outbox[every], self._public[every] = make(), PublicCopy(numel)
            elif every > 1:
                self._outbox[every] = make()
        self._estimate = {j: PublicCopy(numel) for j in view.in_weights} if compression != "none" else {}
        self._in_flight: list[tuple[int, dist.Work]] = []  # pipelined sends not yet waited on
        self._resend: list[int] = []  # groups whose message a checkpoint had in flight
        # What every round would otherwise look up again. On a core shared with ten other silos a round's Python
        # runs with cold caches, so each call saved shows in the round time (python -m dfl.bench.exchange).
        self._me = view.name(view.rank)
        self._peer = {j: view.name(j) for j in (*view.in_weights, *view.out_neighbours)}
        self._out_nbytes = {o: self._outbox.get(view.every_out(o), message).nbytes for o in view.out_neighbours}
        self._in_nbytes = {j: pair[0].nbytes for j, pair in self._inbox.items()}
        self._pipelined_groups = [every for every in self._groups if every > 1]

    def _within(self, round: int) -> bool:
        return self.rounds is None or round < self.rounds

    def _post(self, j: int, due: int) -> None:
        box = self._inbox[j][self._slot[j]]
        self._slot[j] ^= 1
        self._pending[j] = (due, box, self.p2p.irecv(box.buffer, j))

    def _ensure_posted(self, round: int) -> None:
        """Post a receive on every in-edge that has none (the first round, or after ``last``), and resend
        once what a checkpoint says was in flight."""
        for j in sorted(self.view.in_weights):
            if j not in self._pending:
                due = first_due(self.view.every_in(j), round)
                if self._within(due):
                    self._post(j, due)
        for every in self._resend:
            self._in_flight += [(o, self.p2p.isend(self._outbox[every].buffer, o)) for o in self._groups[every]]
        self._resend = []

    def _send_now(self, round: int) -> dict[int, dist.Work]:
        """This round's messages: every out-edge used every round, and every out-edge in round 0."""
        virtual_s, wall_s = self.links.send_stamp()
        if not self._pipelined_groups:  # every group, every round
            now = self._groups
        else:
            now = {every: group for every, group in self._groups.items() if not multigraph.pipelined(every, round)}
        if self.compression == "none":  # the live buffer, sealed once for every group
            if now:
                self.message.seal(round=round, sender=self.view.rank, virtual_s=virtual_s, wall_s=wall_s)
            return {o: self.p2p.isend(self.message.buffer, o) for group in now.values() for o in group}
        sends: dict[int, dist.Work] = {}
        for every, group in now.items():
            box = self._outbox[every]
            self._public[every].send_(self.message.payload, box, keyframe=is_keyframe(round))
            box.seal(round=round, sender=self.view.rank, virtual_s=virtual_s, wall_s=wall_s)
            sends.update({o: self.p2p.isend(box.buffer, o) for o in group})
        return sends

    def _send_ahead(self, round: int) -> None:
        """After mixing in a strong round of a pipelined group: post the mixed parameters for its next strong round."""
        for every in self._pipelined_groups:
            if not multigraph.sends_ahead(every, round, self.rounds):
                continue
            group = self._groups[every]
            due = round + every
            box = self._outbox[every]
            if self.compression == "none":
                box.payload.copy_(self.message.payload)
            else:
                self._public[every].send_(self.message.payload, box, keyframe=is_keyframe(due))
            virtual_s, wall_s = self.links.send_stamp()
            box.seal(round=due, sender=self.view.rank, virtual_s=virtual_s, wall_s=wall_s)
            self._in_flight += [(o, self.p2p.isend(box.buffer, o)) for o in group]

    def mix_(self, round: int, *, last: bool = False) -> MixStats:
        """Send this silo's parameters, receive its in-neighbours', and average in place.

        Args:
            round: The round being completed (0-based); messages carry it.
            last: No receives are posted for a next round.
        """
        stats = MixStats()
        view, msg = self.view, self.message
        if len(self._pending) < len(view.in_weights) or self._resend:
            self._ensure_posted(round)
        t0 = time.monotonic()
        sends = self._send_now(round)
        deadline = t0 + self.timeout_s
        me, names = self._me, self._peer
        due = {j: (box, work) for j, (r, box, work) in self._pending.items() if r == round}
        for j, (_, work) in due.items():
            wait_for(work, deadline, me=me, peer=names[j], round=round, what="no message from",
                     timeout_s=self.timeout_s)
        # The next receives go up as soon as this round's have arrived (step 1 above), before this silo waits on
        # its own sends; they go into the other buffer of each pair, so the due boxes stay as received.
        for j in due:  # into the other buffer of the pair
            following = next_due(view.every_in(j), round)
            del self._pending[j]
            if not last and self._within(following):
                self._post(j, following)
        # Every message has arrived by now, so a same-host wall stamp is behind this reading. Without link
        # emulation the wall stamp is never used (and across hosts not comparable), so it then only has to be a time.
        wall_now = time.monotonic() if self.links.emulate else None
        if self._fold_in_boxes:  # writes only received buffers, so it need not wait for gloo to finish sending
            average, accepted, stamps = self._check_and_fold(round, due, wall_now, stats)
        for j, work in [*sends.items(), *self._in_flight] if self._in_flight else sends.items():
            wait_for(work, deadline, me=me, peer=names[j], round=round, what="no delivery to",
                     timeout_s=self.timeout_s)
        out_nbytes = self._out_nbytes
        stats.bytes_sent = sum(out_nbytes[o] for o in sends)
        if self._in_flight:
            stats.bytes_sent += sum(out_nbytes[o] for o, _ in self._in_flight)
            self._in_flight = []
        stats.bytes_received = sum(self._in_nbytes[j] for j in due)

        if not self._fold_in_boxes:
            accepted, stamps = self._check(round, due, wall_now, stats)

        stats.link_s = self.links.deliver(stamps, max_hold_s=self.timeout_s)
        stats.wait_s = time.monotonic() - t0

        if self._fold_in_boxes:
            average.finish()  # now that no send reads the model's buffer
        else:
            # A neighbour not mixed in (a weak edge this round, a rejected message) leaves its weight with this
            # silo, so rows still sum to 1. dfl.simulate mixes through the same function with the terms in the
            # same (in_weights) order, so processes and the one-process simulation agree bit for bit.
            own = view.self_weight + sum(w for j, w in view.in_weights.items() if j not in accepted)
            lossy = self.compression != "none"
            with torch.no_grad():
                average_into_(msg.payload, own, [(w, self._estimate[j].value if lossy else due[j][0].payload)
                                                 for j, w in accepted.items()])
        if self._pipelined_groups:
            self._send_ahead(round)
        return stats

    def _refused(self, j: int, round: int, problem: str, stats: MixStats) -> None:
        """Count and log a message not mixed in; the third in a row from one peer aborts."""
        view = self.view
        stats.rejected += 1
        self._bad_streak[j] += 1
        log.warning("%s: message from %s in round %d %s; keeping own weight for it",
                    view.name(view.rank), view.name(j), round, problem)
        if self._bad_streak[j] >= self.max_bad_messages:
            raise PeerFailure(f"{view.name(view.rank)}: {self._bad_streak[j]} bad messages in a row "
                              f"from {view.name(j)} (last in round {round}: {problem})")

    def _check(self, round: int, due: dict, wall_now: float | None,
               stats: MixStats) -> tuple[dict[int, float], dict[int, tuple[float, float]]]:
        """Check every due message: ``({sender: weight} accepted, {sender: (virtual, wall) stamps})``."""
        accepted: dict[int, float] = {}
        stamps: dict[int, tuple[float, float]] = {}
        for j, weight in self.view.in_weights.items():
            if j not in due:
                continue
            box = due[j][0]
            problem, head = check_message(box, j, round, virtual_now=self.links.virtual_s, wall_now=wall_now)
            if problem is not None:
                self._refused(j, round, problem, stats)
                continue
            self._bad_streak[j] = 0
            accepted[j] = weight
            stamps[j] = (head["virtual_s"], head["wall_s"])
            if self.compression != "none":
                self._estimate[j].receive_(box, keyframe=is_keyframe(round))
        return accepted, stamps

    def _check_and_fold(self, round: int, due: dict, wall_now: float | None,
                        stats: MixStats) -> tuple[ReceivedAverage, dict[int, float], dict[int, tuple[float, float]]]:
        """:meth:`_check` and the weighted mix in one pass per received message (:class:`ReceivedAverage`).

        Returns the average (for :meth:`ReceivedAverage.finish`), the accepted weights and their stamps.
        """
        view = self.view
        accepted: dict[int, float] = {}
        stamps: dict[int, tuple[float, float]] = {}
        own = view.self_weight
        if len(due) < len(view.in_weights):
            own += sum(w for j, w in view.in_weights.items() if j not in due)
        average = ReceivedAverage(self.message, own)
        virtual_now = self.links.virtual_s
        for j, weight in view.in_weights.items():  # plain buffers, no autograd: no need for torch.no_grad
            if j not in due:
                continue
            box = due[j][0]
            w = average.step(weight)
            problem, head = header_problem(box, j, round, virtual_now=virtual_now, wall_now=wall_now)
            if problem is None:
                problem = payload_problem(head, *average.mix(box, w, header_checksum(head)))
            if problem is None:
                self._bad_streak[j] = 0
                accepted[j] = weight
                stamps[j] = (head["virtual_s"], head["wall_s"])
                average.accept(box)
                continue
            average.keep_own(w)
            self._refused(j, round, problem, stats)
        return average, accepted, stamps

    # ------------------------------------------------------------ checkpoints

    def state_dict(self) -> dict:
        """What a resumed silo needs besides its parameters: public copies, and the pipelined messages in flight."""
        return {
            "public": {every: c.state_dict() for every, c in self._public.items()},
            "estimate": {j: c.state_dict() for j, c in self._estimate.items()},
            "outbox": {every: box.buffer.clone() for every, box in self._outbox.items() if every > 1},
        }

    def load_state_dict(self, state: dict, round: int) -> None:
        """Restore :meth:`state_dict` taken after ``round - 1``; the in-flight messages are resent at the first mix_."""
        for every, value in state["public"].items():
            self._public[every].load_state_dict(value)
        for j, value in state["estimate"].items():
            self._estimate[j].load_state_dict(value)
        self._resend = []
        for every, buffer in state["outbox"].items():
            self._outbox[every].buffer.copy_(buffer)
            due = first_due(every, round)
            if due > 0 and self._within(due):  # sent after the checkpoint's round, not yet delivered
                self._resend.append(every)
