"""One-process simulation of a federation: every silo in turn, then ``X <- A X``.

    python -m dfl.simulate --config launch/demo.yaml [--set key=value ...] [--out runs/sim-demo]

The same silos as ``dfl run`` would start (topology, overlay, consensus
matrix, partition, seeds, :class:`dfl.dpasgd.LocalTrainer`, the same mixing
order as :class:`dfl.comm.Mixer`), stepped one after another in one process
with no links and no clocks. A 4-process federation equals it bit for bit
(``tests/test_dpasgd.py``). It is the quick way to compare learning settings
on one core: no process start-up, no exchange cost. The emulated time it
reports is the round count times the overlay's cycle time (Karp) with the
measured CPU time per local step, the steady state the runtime's emulated
clock reaches.

Writes ``metrics.jsonl`` (every evaluation, every protocol of
:mod:`dfl.protocols`) and ``summary.json`` to ``--out``. With ``data.validation``
the summary is the evaluation of the model best on those frames, as ``dfl run``
delivers it (``selected_by``, and the last round's under ``final``).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import os
import time
from pathlib import Path

import numpy as np
import torch

from dfl import config, mixing, multigraph, overlay, topology
from dfl.comm import build_overlay, delay_params, starting_model
from dfl.compress import PublicCopy, WireMessage, is_keyframe
from dfl.data import Frames
from dfl.dpasgd import LocalTrainer
from dfl.errors import run_cli
from dfl.evaluate import Selection
from dfl.flat import FlatMessage
from dfl.protocols import domain_indices, evaluate_local, sequence_names
from dfl.runlog import JsonlSink, setup_logging

log = logging.getLogger("dfl.simulate")


class Federation:
    """Every silo of a config in one process.

    Args:
        cfg: The run config (links are ignored).
        train_parts: Each silo's training frames, in rank order.
    """

    def __init__(self, cfg: config.Config, train_parts: list[Frames]) -> None:
        self.cfg = cfg
        topo = topology.load(cfg.topology.name)
        n = topo.num_silos
        assert len(train_parts) == n
        self.input_shape = (cfg.data.channels, cfg.data.input_size, cfg.data.input_size)
        self.models, self.messages, self.trainers = [], [], []
        for rank in range(n):
            model, msg = starting_model(cfg)  # every silo starts from the same model
            self.models.append(model)
            self.messages.append(msg)
            self.trainers.append(LocalTrainer.from_config(
                model, train_parts[rank], cfg.train, seed=cfg.train.seed * 1_000 + rank,
                total_steps=cfg.train.rounds * cfg.train.local_steps, message=msg))
        self.frames = train_parts
        numel = self.messages[0].payload.numel()
        self.topo, self.delay_params = topo, delay_params(cfg, numel, compute_ms=0.0)
        self.overlay = build_overlay(cfg, topo, numel)
        a = mixing.consensus_matrix(self.overlay)
        self.views = [mixing.OverlayView.for_rank(self.overlay, a, rank) for rank in range(n)]
        plain = cfg.comm.compression == "none" and not any(v.in_every for v in self.views)
        self.exchange = None if plain else Exchange(self.views, self.messages, cfg.train.rounds, cfg.comm.compression)
        self.cpu_s = 0.0
        self.steps = 0
        self.rounds_done = 0

    def round(self) -> float:
        """One round on every silo; returns the mean training loss."""
        s = self.cfg.train.local_steps
        losses = []
        t0 = time.process_time()
        for trainer in self.trainers:
            trainer.begin_round()
            losses += [trainer.step() for _ in range(s)]
        self.cpu_s += time.process_time() - t0
        self.steps += s * len(self.trainers)
        if self.exchange is None:
            mix_(self.views, self.messages)
        else:
            self.exchange.mix_(self.rounds_done)
        self.rounds_done += 1
        for trainer in self.trainers:
            trainer.end_round()
        return float(np.mean(losses))

    def emulated_s_per_round(self) -> float:
        """Karp's cycle time with the measured CPU time per local step (seconds per round)."""
        compute_ms = self.cfg.links.compute_ms
        if compute_ms is None:
            compute_ms = 1_000.0 * self.cpu_s / max(1, self.steps)
        if self.cfg.topology.overlay == "multigraph":  # the silos' multigraph, with this compute
            rounds = max(self.cfg.train.rounds, multigraph.DEFAULT_ROUNDS)
            return multigraph.mean_round_ms(self.overlay, rounds, self.cfg.train.local_steps * compute_ms) / 1_000.0
        params = dataclasses.replace(self.delay_params, compute_ms=compute_ms)
        return overlay.cycle_time(overlay.build(self.cfg.topology.overlay, self.topo, params)).ms / 1_000.0


@torch.no_grad()
def mix_(views: list[mixing.OverlayView], messages: list[FlatMessage]) -> None:
    """``X <- A X`` over the payloads, summing in the order each silo's mixer does."""
    mixed = []
    for view, msg in zip(views, messages):
        out = msg.payload.clone()
        mixing.average_into_(out, view.self_weight, [(w, messages[j].payload) for j, w in view.in_weights.items()])
        mixed.append(out)
    for msg, out in zip(messages, mixed):
        msg.payload.copy_(out)


class Exchange:
    """Every silo's :class:`dfl.comm.Mixer` in one process, where edges are pipelined (a multigraph) or
    messages compressed: the same messages, public copies and arithmetic, in the same order.

    Args:
        views: Every silo's overlay view, in rank order.
        messages: Every silo's flat message.
        rounds: Rounds of the run (no pipelined message is sent for a round beyond them).
        compression: ``comm.compression``.
    """

    def __init__(self, views: list[mixing.OverlayView], messages: list[FlatMessage], rounds: int,
                 compression: str) -> None:
        self.views, self.messages, self.rounds, self.compression = views, messages, rounds, compression
        numel = messages[0].payload.numel()
        self.groups = [sorted({view.every_out(o) for o in view.out_neighbours}) for view in views]
        lossy = compression != "none"
        # per (sender, group): the pipelined copy of float32 parameters, or the wire message and public copy
        self.ahead = {(j, n): torch.zeros(numel) for j, g in enumerate(self.groups) for n in g if n > 1 and not lossy}
        self.wire = {(j, n): WireMessage(numel, compression) for j, g in enumerate(self.groups) for n in g} \
            if lossy else {}
        self.public = {key: PublicCopy(numel) for key in self.wire}
        self.estimate = {(i, j): PublicCopy(numel) for i, v in enumerate(views) for j in v.in_weights} \
            if lossy else {}

    @torch.no_grad()
    def mix_(self, r: int) -> None:
        lossy = self.compression != "none"
        msgs = self.messages
        if lossy:  # this round's messages: groups used every round, and every group in round 0
            for (j, n), wire in self.wire.items():
                if not multigraph.pipelined(n, r):
                    self.public[(j, n)].send_(msgs[j].payload, wire, keyframe=is_keyframe(r))
        mixed = []
        for i, view in enumerate(self.views):
            due = [j for j in view.in_weights if multigraph.strong(view.every_in(j), r)]
            own = view.self_weight + sum(w for j, w in view.in_weights.items() if j not in due)
            terms = []
            for j in due:
                n = view.every_in(j)
                if lossy:
                    self.estimate[(i, j)].receive_(self.wire[(j, n)], keyframe=is_keyframe(r))
                    value = self.estimate[(i, j)].value
                else:
                    value = self.ahead[(j, n)] if multigraph.pipelined(n, r) else msgs[j].payload
                terms.append((view.in_weights[j], value))
            out = msgs[i].payload.clone()
            mixing.average_into_(out, own, terms)
            mixed.append(out)
        for msg, out in zip(msgs, mixed):
            msg.payload.copy_(out)
        for j, groups in enumerate(self.groups):  # pipelined groups post their freshly mixed parameters
            for n in groups:
                if not multigraph.sends_ahead(n, r, self.rounds):
                    continue
                if lossy:
                    self.public[(j, n)].send_(msgs[j].payload, self.wire[(j, n)], keyframe=is_keyframe(r + n))
                else:
                    self.ahead[(j, n)].copy_(msgs[j].payload)


def simulate(cfg: config.Config, out: Path | None = None) -> dict:
    """Train ``cfg``'s federation in one process; returns the evaluation of the model it delivers: the last,
    or with ``data.validation`` the one best on those frames (as ``dfl run`` chooses, :class:`Selection`)."""
    from dfl.silodata import load_split_for_silos, validation_set

    torch.set_num_threads(1)
    n = topology.load(cfg.topology.name).num_silos
    parts, test, train_mean = load_split_for_silos(cfg, n)
    domains = domain_indices(cfg, test, [sequence_names(p) for p in parts])
    selection = Selection(validation_set(cfg))
    fed = Federation(cfg, parts)
    sink = JsonlSink(out / "metrics.jsonl") if out is not None else None
    if out is not None:
        config.dump(cfg, out / "config.yaml")
    last: dict = {}
    model = None
    t0 = time.monotonic()
    losses = []
    for r in range(cfg.train.rounds):
        losses.append(fed.round())
        if (r + 1) % cfg.eval.every == 0 or r == cfg.train.rounds - 1:
            scores, averaged = evaluate_local(fed.models, fed.frames, test, domains, cfg)
            result = {"round": r, **scores,
                      "loss": float(np.mean(losses)), "emulated_s": (r + 1) * fed.emulated_s_per_round(),
                      "wall_s": time.monotonic() - t0}
            losses = []
            selection.offer(averaged, result)
            if sink is not None:
                sink.write(result)
            log.info("round %d/%d  RMSE %.4f%s  per-silo %s  local %.4f  consensus %.2e  loss %.4f  (%.0f s)",
                     r + 1, cfg.train.rounds, result["rmse"], Selection.note(result),
                     "-" if result.get("per_silo_rmse") is None else f"{result['per_silo_rmse']:.4f}",
                     result["local_rmse"], result["consensus"], result["loss"], result["wall_s"])
            last, model = result, averaged
    from dfl import metrics

    result, _, how = selection.chosen(last, model)
    result = {**result, **how, "constant_rmse": metrics.rmse(test.angles, np.full(len(test), train_mean))}
    if sink is not None:
        sink.close()
        tmp = out / ".summary.json.tmp"
        tmp.write_text(json.dumps(result, indent=2))
        os.replace(tmp, out / "summary.json")
    return result


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m dfl.simulate", description=__doc__.splitlines()[0],
        epilog="examples:\n"
               "  python -m dfl.simulate --config launch/demo.yaml --set train.rounds=100 --out runs/sim\n"
               "  python -m dfl.simulate --config launch/demo.yaml --set model.norm=batch --out runs/sim-batch",
        formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--config", type=Path, required=True, help="YAML run config (see launch/)")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                        help="override a config key, value parsed as YAML, e.g. train.algorithm=gt (repeatable)")
    parser.add_argument("--out", type=Path, help="write metrics.jsonl, summary.json and config.yaml to this folder "
                             "(default: results are only logged)")
    args = parser.parse_args(argv)
    setup_logging()
    cfg = config.load_config(args.config, args.overrides)
    if args.out is not None:
        args.out.mkdir(parents=True, exist_ok=True)
    result = simulate(cfg, args.out)
    log.info("done: RMSE %.4f%s (constant %.4f)", result["rmse"], Selection.round_note(result), result["constant_rmse"])
    return 0


if __name__ == "__main__":
    run_cli(main)
