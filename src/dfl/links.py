"""The emulated link layer and the two clocks every silo keeps.

A message from j to i is delivered no earlier than its wall send time plus
``transit(j, i) = l(j,i) + transfer(j,i)`` (the ``d_o`` model without the
compute term, access-link sharing included). The receiver does the holding:
gloo hands the bytes over at loopback speed, then the receiver sleeps until the
latest due time among its in-neighbours, never longer than ``comm.timeout_s``
whatever a stamp says. The sender never waits out the latency of its own
sends. Monotonic time is one clock for every process on a host (Linux
``CLOCK_MONOTONIC``), so a sender's stamp is comparable with the receiver's
clock; across hosts only the emulated clock is meaningful.

Clocks, both in seconds since training started:

* ``wall``: real monotonic time, injected delays included, evaluation excluded;
* ``emulated``: a per-silo virtual time advanced by the max-plus recursion
  ``v_i <- max(v_i + s*Tc_i, max_j (v_j + s*Tc_j) + transit(j, i))`` where
  messages carry the sender's ``v_j + s*Tc_j``. ``Tc`` is configured
  (``links.compute_ms``) or measured as the CPU time of this silo's own local
  steps, so eleven silos sharing two cores do not slow the emulated clock.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field

from dfl.mixing import OverlayView

log = logging.getLogger(__name__)


@dataclass
class LinkLayer:
    """Per-silo link emulation and clocks.

    Args:
        view: The silo's overlay view (its in-neighbours' transit times).
        emulate: Hold messages for their transit time (``links.mode: emulate``)
            or deliver at once (``none``; the emulated clock then counts compute only).
        compute_ms: Configured ``Tc`` per local step, or None to measure it.
        max_hold_s: The longest :meth:`deliver` holds a round's messages, whatever their
            stamps say, unless the call gives its own bound (``comm.timeout_s``; the
            default is that key's default).
    """

    view: OverlayView
    emulate: bool = True
    compute_ms: float | None = None
    max_hold_s: float = 30.0
    virtual_s: float = 0.0
    wall_origin: float = field(default_factory=time.monotonic)
    paused_s: float = 0.0
    _compute_cpu0: float = 0.0
    _compute_wall0: float = 0.0

    def transit_s(self, sender: int) -> float:
        return self.view.transit_ms[sender] / 1e3 if self.emulate else 0.0

    def wall_s(self) -> float:
        """Wall-clock seconds of training so far (evaluation pauses excluded)."""
        return time.monotonic() - self.wall_origin - self.paused_s

    def pause(self, seconds: float) -> None:
        """Take ``seconds`` (spent evaluating) off the wall clock."""
        self.paused_s += seconds

    def begin_compute(self) -> None:
        self._compute_cpu0 = time.thread_time()
        self._compute_wall0 = time.monotonic()

    def end_compute(self, local_steps: int) -> tuple[float, float]:
        """Advance the emulated clock by this round's compute.

        Returns:
            ``(cpu_s, wall_s)`` of the local steps just done.
        """
        cpu = time.thread_time() - self._compute_cpu0
        wall = time.monotonic() - self._compute_wall0
        self.virtual_s += local_steps * self.compute_ms / 1e3 if self.compute_ms is not None else cpu
        return cpu, wall

    def send_stamp(self) -> tuple[float, float]:
        """``(virtual, monotonic)`` send times to put in the outgoing header."""
        return self.virtual_s, time.monotonic()

    def hold_s(self, due: float, limit_s: float) -> float:
        """Seconds to sleep until monotonic time ``due``: never negative, never beyond ``limit_s``.

        A hold past ``comm.timeout_s`` would make this silo's next message late enough for
        its out-neighbours to call it silent, and a stamp that asks for one is odd (a clock
        on another host, a header that slipped through), so it is cut short and logged.
        """
        wanted = due - time.monotonic()
        if not wanted > 0:  # also catches NaN
            return 0.0
        if wanted > limit_s:
            log.warning("%s: messages due in %.3g s; holding them only %.3g s (comm.timeout_s)",
                        self.view.name(self.view.rank), wanted, limit_s)
            return limit_s
        return wanted

    def deliver(self, stamps: dict[int, tuple[float, float]], *, max_hold_s: float | None = None) -> float:
        """Hold until every in-neighbour's message is due; advance the emulated clock.

        Args:
            stamps: ``{sender: (virtual_send_s, monotonic_send_s)}`` of the
                messages mixed this round.
            max_hold_s: This call's bound on the hold instead of the attribute's (the
                Mixer passes its ``timeout_s``).

        Returns:
            Seconds slept to emulate the links.
        """
        if not stamps:
            return 0.0
        slept = 0.0
        if self.emulate:
            limit_s = self.max_hold_s if max_hold_s is None else max_hold_s
            slept = self.hold_s(max(sent + self.transit_s(j) for j, (_, sent) in stamps.items()), limit_s)
            if slept > 0:
                time.sleep(slept)
        arrival = max(v + self.transit_s(j) for j, (v, _) in stamps.items())
        self.virtual_s = max(self.virtual_s, arrival)
        return slept
