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

import torch
import torch.distributed as dist

from dfl.flat import CHECKSUM_PACKAGES, CHECKSUMS, IMPLEMENTATIONS, KIND_SCALE, FlatMessage, checksum_name
from dfl.links import LinkLayer
from dfl.mixing import OverlayView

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


def check_message(msg: FlatMessage, sender: int, round: int, *, virtual_now: float | None = None,
                  wall_now: float | None = None) -> tuple[str | None, dict[str, float]]:
    """:func:`problem_with`'s reason, with the header it read (for the caller's stamps, so it is read once)."""
    head = msg.read_header()
    problem = (_integer_problem("round", head["round"], round)
               or _integer_problem("sender", head["sender"], sender)
               or _time_problem("virtual_s", head["virtual_s"], virtual_now, VIRTUAL_AHEAD_S,
                                "this silo's emulated clock")
               or _time_problem("wall_s", head["wall_s"], wall_now, WALL_AHEAD_S, "this host's monotonic clock",
                                "; wall-clock link emulation needs all silos on one host")
               or _checksum_problem(head["crc32"]))
    if problem is not None:
        return problem, head
    # The payload only now, and under the algorithm the sender named: one pass for the checksum, one for finiteness.
    crc = msg.checksum(checksum_name(int(head["crc32"]) // KIND_SCALE))
    if head["crc32"] != crc:
        return f"fails its crc32 checksum (header {_show(head['crc32'])}, payload {crc})", head
    if not msg.all_finite():
        return "holds non-finite values", head
    return None, head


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

    wait_s: float = 0.0  # blocked on neighbours (gloo) plus link emulation
    link_s: float = 0.0  # of which: sleeping out emulated transit
    bytes_sent: int = 0
    bytes_received: int = 0
    rejected: int = 0  # messages not mixed in (a bad header field, bad checksum, non-finite)


class Mixer:
    """DPASGD's averaging step for one silo: ``theta_i <- sum_j A[i][j] theta_j``.

    The whole payload is averaged: the parameters and, for gradient tracking,
    the tracker that follows them.

    Args:
        view: This silo's overlay view (weights and neighbours).
        message: The flat buffer whose parameter part is the model.
        links: The link layer (delays and clocks).
        timeout_s: Deadline for any one neighbour's message, and the longest the link layer holds
            the messages of a round.
        max_bad_messages: Consecutive unusable messages from one peer before giving up.
    """

    def __init__(self, view: OverlayView, message: FlatMessage, links: LinkLayer, *, timeout_s: float = 30.0,
                 max_bad_messages: int = 3) -> None:
        self.view = view
        self.message = message
        self.links = links
        self.timeout_s = timeout_s
        self.max_bad_messages = max_bad_messages
        n = message.num_params
        self._inbox = [{j: FlatMessage(n, copies=message.copies) for j in view.in_weights} for _ in range(2)]
        self._pending: dict[int, dist.Work] = {}
        self._pending_round: int | None = None
        self._bad_streak = {j: 0 for j in view.in_weights}
        # The own weight as a float32 scalar tensor made once: mul_ by a Python float would convert it to a
        # fresh tensor every round; the product is the same (the float is rounded to float32 either way).
        self._own_weight = torch.zeros((), dtype=message.buffer.dtype)

    def _post_receives(self, round: int) -> None:
        box = self._inbox[round % 2]
        self._pending = {j: dist.irecv(box[j].buffer, src=j) for j in sorted(box)}
        self._pending_round = round

    def mix_(self, round: int, *, last: bool = False) -> MixStats:
        """Send this silo's parameters, receive its in-neighbours', and average in place.

        Args:
            round: The round being completed (0-based); messages carry it.
            last: No receives are posted for a next round.
        """
        stats = MixStats()
        view, msg = self.view, self.message
        if self._pending_round != round:
            self._post_receives(round)
        virtual_s, wall_s = self.links.send_stamp()
        msg.seal(round=round, sender=view.rank, virtual_s=virtual_s, wall_s=wall_s)
        t0 = time.monotonic()
        sends = {j: dist.isend(msg.buffer, dst=j) for j in view.out_neighbours}
        deadline = t0 + self.timeout_s
        me = view.name(view.rank)
        for j, work in self._pending.items():
            wait_for(work, deadline, me=me, peer=view.name(j), round=round, what="no message from",
                     timeout_s=self.timeout_s)
        for j, work in sends.items():
            wait_for(work, deadline, me=me, peer=view.name(j), round=round, what="no delivery to",
                     timeout_s=self.timeout_s)
        stats.bytes_sent = msg.nbytes * len(sends)
        stats.bytes_received = msg.nbytes * len(self._pending)

        box = self._inbox[round % 2]
        if not last:
            self._post_receives(round + 1)  # into the other buffer set

        accepted: dict[int, float] = {}
        stamps: dict[int, tuple[float, float]] = {}
        # Every message has arrived by now, so a same-host wall stamp is behind this reading. Without link
        # emulation the wall stamp is never used (and across hosts not comparable), so it then only has to be a time.
        wall_now = time.monotonic() if self.links.emulate else None
        for j, weight in view.in_weights.items():
            problem, head = check_message(box[j], j, round, virtual_now=self.links.virtual_s, wall_now=wall_now)
            if problem is None:
                self._bad_streak[j] = 0
                accepted[j] = weight
                stamps[j] = (head["virtual_s"], head["wall_s"])
                continue
            stats.rejected += 1
            self._bad_streak[j] += 1
            log.warning("%s: message from %s in round %d %s; keeping own weight for it",
                        view.name(view.rank), view.name(j), round, problem)
            if self._bad_streak[j] >= self.max_bad_messages:
                raise PeerFailure(f"{view.name(view.rank)}: {self._bad_streak[j]} bad messages in a row "
                                  f"from {view.name(j)} (last in round {round}: {problem})")

        stats.link_s = self.links.deliver(stamps, max_hold_s=self.timeout_s)
        stats.wait_s = time.monotonic() - t0

        # A rejected neighbour's weight stays with this silo, so rows still sum to 1.
        own = view.self_weight + sum(w for j, w in view.in_weights.items() if j not in accepted)
        # The arithmetic and its order are dfl.simulate.mix_'s (own weight first, then in-neighbours in
        # in_weights order), so processes and the one-process simulation agree bit for bit. All in place.
        with torch.no_grad():
            self._own_weight.fill_(own)
            msg.payload.mul_(self._own_weight)
            for j, weight in accepted.items():
                msg.payload.add_(box[j].payload, alpha=weight)
        return stats
