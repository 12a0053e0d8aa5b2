"""Server-based federated learning (FedAvg) on the same runtime, for comparison with DFL.

One server process plus one client process per silo: rank 0 is the server,
rank k (k >= 1) is silo k-1 of the topology. Gaia, 11 silos::

    torchrun --standalone --nproc-per-node 12 -m dfl.sfl --config launch/gaia_sfl.yaml
    dfl sfl launch/gaia_sfl.yaml                  # the same; counts the processes for you

Each round the server sends the global model to every client, each client
does s local steps from it and sends its parameters back, and the server
averages them (``sfl.weighting``: ``uniform`` or by ``samples``). The server
sits at the star overlay's centre silo: messages to and from the other silos
cross the emulated links with the star's delays (the centre's access link is
shared by all N-1 remote clients), and the centre silo's own client is on the
server's machine, so its messages are local. A round therefore takes the
star's round time, download + compute + upload, on both clocks.
"""

from __future__ import annotations

import argparse
import logging
import os
import time
from datetime import timedelta
from pathlib import Path

import networkx as nx
import numpy as np
import torch
import torch.distributed as dist

from dfl import audit, config, metrics, mixing, overlay, rundir, topology
from dfl.comm import PeerFailure, problem_with, wait_for
from dfl.delay import DelayParams
from dfl.dpasgd import LocalTrainer
from dfl.errors import DflError
from dfl.evaluate import Selection, federated_average, predict, recalibrate_batchnorm, score
from dfl.flat import FlatMessage, flatten_into, local_parameters
from dfl.links import LinkLayer
from dfl.models import build, count_parameters, save_model
from dfl.runlog import JsonlSink, name_process, setup_logging
from dfl.protocols import assemble, deployed_model, domain_indices, from_sums, residual_sums, sequence_names
from dfl.silo import init_process_group, resolve_config, set_exit_record, write_summary
from dfl.silodata import capped_test, prepare_data, silo_frames, validation_set

log = logging.getLogger("dfl.sfl")
SERVER = 0


def star_view(star: nx.DiGraph, rank: int, num_silos: int) -> mixing.OverlayView:
    """The link view of one SFL process: the server hears every client, a client hears the server.

    Transit times come from the star overlay; the centre silo's client shares
    the server's machine, so its transit is zero.
    """
    c = star.graph["centre"]
    labels = ("server",) + tuple(star.nodes[i]["label"] for i in range(num_silos))

    def transit(u: int, v: int) -> float:  # silo ids
        return 0.0 if u == v else star.edges[u, v]["delay"] - star.nodes[u]["compute_ms"]

    if rank == SERVER:
        clients = {k: 1.0 / num_silos for k in range(1, num_silos + 1)}
        return mixing.OverlayView(SERVER, labels, 0.0, clients, tuple(clients),
                                  {k: transit(k - 1, c) for k in clients})
    return mixing.OverlayView(rank, labels, 0.0, {SERVER: 1.0}, (SERVER,), {SERVER: transit(c, rank - 1)})


class Federation:
    """What every SFL process builds from the config."""

    def __init__(self, cfg: config.Config, rank: int, world: int, overwrite: bool = False) -> None:
        self.cfg, self.rank = cfg, rank
        topo = topology.load(cfg.topology.name)
        if world != topo.num_silos + 1:
            raise DflError(f"SFL on '{topo.name}' needs {topo.num_silos + 1} processes (a server and "
                           f"{topo.num_silos} clients) but torchrun started {world}; use --nproc-per-node "
                           f"{topo.num_silos + 1}")
        if cfg.data.partition == "local":
            raise DflError("dfl sfl does not take data.partition local yet (its server would need a share of the "
                           "silos' data); use dfl run, or one data folder with by_sequence")
        refuse_dfl_only(cfg)
        self.topo, self.num_silos = topo, topo.num_silos
        self.run_dir = Path(cfg.output.dir)
        self.input_shape = (cfg.data.channels, cfg.data.input_size, cfg.data.input_size)
        torch.manual_seed(cfg.train.seed)
        self.model = build(cfg.model.name, self.input_shape, cfg.model.norm)
        self.message = flatten_into(self.model)
        params = DelayParams(model_bits=self.message.nbytes * 8, compute_ms=cfg.links.compute_ms or 0.0,
                             local_steps=cfg.train.local_steps, access_up_gbps=cfg.links.access_up_gbps,
                             access_dn_gbps=cfg.links.access_dn_gbps, core_gbps=cfg.links.core_gbps)
        self.star = overlay.star(topo, params)
        self.round_ms = overlay.star_round_ms(self.star)
        self.view = star_view(self.star, rank, self.num_silos)
        self.links = LinkLayer(self.view, emulate=cfg.links.mode == "emulate", compute_ms=cfg.links.compute_ms,
                               max_hold_s=cfg.comm.timeout_s)
        self.group = dist.new_group(backend="gloo", timeout=timedelta(seconds=max(120.0, cfg.comm.timeout_s)))
        if rank == SERVER:
            self.run_dir.mkdir(parents=True, exist_ok=True)
            self.lock = rundir.claim(self.run_dir)
            rundir.clear(self.run_dir) if overwrite else rundir.refuse_reuse(self.run_dir)
            prepare_data(cfg, self.num_silos)
            config.dump(cfg, self.run_dir / "config.yaml")
        dist.barrier(group=self.group)
        frames, train_all, parts = silo_frames(cfg, max(rank - 1, 0), self.num_silos)
        sizes = torch.zeros(world, dtype=torch.float64)
        if rank != SERVER:
            sizes[rank] = len(frames)
        dist.all_reduce(sizes, group=self.group)
        if cfg.sfl.weighting == "samples":
            total = float(sizes.sum())
            self.weights = {k: float(sizes[k]) / total for k in range(1, world)}
        else:
            self.weights = {k: 1.0 / self.num_silos for k in range(1, world)}
        self.test = capped_test(cfg)
        self.selection = Selection(validation_set(cfg) if self.rank == SERVER else None)  # the server scores
        domains = domain_indices(cfg, self.test, [sequence_names(train_all, p) for p in parts])
        self.domain = None if domains is None or rank == SERVER else domains[rank - 1]
        self.has_domains = domains is not None
        if rank == SERVER:
            self.train_mean = float(np.mean(train_all.angles))
            self.inbox = {k: FlatMessage(self.message.num_params) for k in range(1, world)}
            self.log = JsonlSink(self.run_dir / "metrics.jsonl")
            self.server_log = JsonlSink(self.run_dir / "server.jsonl")
        else:
            self.trainer_frames = frames
            self.trainer = LocalTrainer.from_config(self.model, frames, cfg.train, seed=cfg.train.seed * 1_000 + rank - 1,
                                                    total_steps=cfg.train.rounds * cfg.train.local_steps,
                                                    federated=False)
            self.log = JsonlSink(self.run_dir / "silos" / f"silo_{rank - 1:02d}.jsonl")
        self.last_eval: dict | None = None

    def name(self, rank: int) -> str:
        return "the server" if rank == SERVER else f"client {rank} ({self.view.labels[rank]})"

    def _wait(self, work, deadline, peer, round, what):
        wait_for(work, deadline, me=self.name(self.rank), peer=self.name(peer), round=round, what=what,
                 timeout_s=self.cfg.comm.timeout_s)

    # ------------------------------------------------------------------ server

    def _clocks(self) -> dict:
        """This process's clocks, for the header checks that compare a stamp with them."""
        return {"virtual_now": self.links.virtual_s, "wall_now": time.monotonic() if self.links.emulate else None}

    def serve_round(self, r: int) -> dict:
        msg, links = self.message, self.links
        t0 = time.monotonic()
        recvs = {k: dist.irecv(self.inbox[k].buffer, src=k) for k in self.inbox}
        virtual_s, wall_s = links.send_stamp()
        msg.seal(round=r, sender=SERVER, virtual_s=virtual_s, wall_s=wall_s)
        sends = {k: dist.isend(msg.buffer, dst=k) for k in self.inbox}
        deadline = t0 + self.cfg.comm.timeout_s
        for k, work in sends.items():
            self._wait(work, deadline, k, r, "no delivery to")
        deadline = time.monotonic() + self.cfg.comm.timeout_s + self.round_ms / 1e3 * 4
        for k, work in recvs.items():
            self._wait(work, deadline, k, r, "no update from")
        accepted, stamps = {}, {}
        for k, box in self.inbox.items():
            problem = problem_with(box, k, r, **self._clocks())
            if problem is not None:
                log.warning("server: update from %s in round %d %s; left out", self.name(k), r, problem)
                continue
            head = box.read_header()
            accepted[k], stamps[k] = self.weights[k], (head["virtual_s"], head["wall_s"])
        if not accepted:
            raise PeerFailure(f"server: no usable update in round {r}")
        link_s = links.deliver(stamps)
        total = sum(accepted.values())
        with torch.no_grad():
            msg.params.zero_()
            for k, w in accepted.items():
                msg.params.add_(self.inbox[k].params, alpha=w / total)
        return {"round": r, "wall_s": links.wall_s(), "emulated_s": links.virtual_s, "link_s": link_s,
                "wait_s": time.monotonic() - t0, "rejected": len(self.inbox) - len(accepted)}

    # ------------------------------------------------------------------ client

    def client_round(self, r: int, pending) -> tuple[dict, object]:
        msg, links, cfg = self.message, self.links, self.cfg
        t0 = time.monotonic()
        self._wait(pending, t0 + cfg.comm.timeout_s + self.round_ms / 1e3 * 4, SERVER, r, "no model from")
        problem = problem_with(msg, SERVER, r, **self._clocks())
        if problem is not None:
            raise PeerFailure(f"{self.name(self.rank)}: the global model of round {r} {problem}")
        head = msg.read_header()
        link_s = links.deliver({SERVER: (head["virtual_s"], head["wall_s"])})
        wait_s = time.monotonic() - t0
        links.begin_compute()
        losses = [self.trainer.step() for _ in range(cfg.train.local_steps)]
        compute_s, compute_wall_s = links.end_compute(cfg.train.local_steps)
        virtual_s, wall_s = links.send_stamp()
        msg.seal(round=r, sender=self.rank, virtual_s=virtual_s, wall_s=wall_s)
        send = dist.isend(msg.buffer, dst=SERVER)
        self._wait(send, time.monotonic() + cfg.comm.timeout_s, SERVER, r, "no delivery to")
        nxt = dist.irecv(msg.buffer, src=SERVER) if r + 1 < cfg.train.rounds else None
        row = {"round": r, "wall_s": links.wall_s(), "emulated_s": links.virtual_s, "loss": float(np.mean(losses)),
               "compute_s": compute_s, "compute_wall_s": compute_wall_s, "wait_s": wait_s, "link_s": link_s,
               "bytes_sent": msg.nbytes, "bytes_received": msg.nbytes, "rejected": 0}
        return row, nxt

    # ------------------------------------------------------------------ loop

    def evaluate(self, r: int, row: dict) -> None:
        """Score the global model (global protocol) and each client's deployed model (per-silo protocol).

        The global model's silo-local parameters (``model.norm: local``) are the
        clients' mean and its BatchNorm statistics are recalibrated on the
        clients' data; a client deploys the global parameters with its own.
        """
        t0 = time.monotonic()
        cfg = self.cfg
        theta = self.message.params.clone()
        dist.broadcast(theta, src=SERVER, group=self.group)
        weight = 0.0 if self.rank == SERVER else 1.0
        own_local = [p.detach() for p in local_parameters(self.model)]
        _, local_avg, _ = federated_average(theta, own_local, weight, self.group)
        model = assemble(cfg, theta, local_avg)
        frames = None if self.rank == SERVER else self.trainer_frames
        recalibrate_batchnorm(model, frames, weight=1.0, group=self.group)
        sums = np.zeros(5)
        if self.domain is not None and len(self.domain):
            deployed = deployed_model(cfg, theta, own_local, self.trainer_frames)
            sums = residual_sums(self.test.angles[self.domain], predict(deployed, self.test.subset(self.domain)))
        packed = torch.from_numpy(sums)
        dist.all_reduce(packed, group=self.group)
        if self.rank == SERVER:
            result = {"round": r, **score(model, self.test)}
            if self.has_domains:
                result["per_silo_rmse"], result["per_silo_eva"] = from_sums(packed.numpy())
            result.update({"consensus": 0.0, "wall_s": row["wall_s"], "emulated_s": row["emulated_s"]})
            self.selection.offer(model, result)
            self.log.write(result)
            self.last_eval = result
            self.averaged = model
            per_silo = f"  per-silo {result['per_silo_rmse']:.4f}" if self.has_domains else ""
            log.info("round %d/%d  wall %.1f s  emulated %.2f s  RMSE %.4f  EVA %.3f%s%s", r + 1, cfg.train.rounds,
                     row["wall_s"], row["emulated_s"], result["rmse"], result["eva"], per_silo, Selection.note(result))
        dist.barrier(group=self.group)
        self.links.pause(time.monotonic() - t0)

    def train(self) -> None:
        cfg = self.cfg
        if self.rank == SERVER:
            log.info("SFL on %s: server at %s, %d clients, star round %.1f ms, %s with %d parameters",
                     self.topo.name, self.topo.labels[self.star.graph["centre"]], self.num_silos, self.round_ms,
                     cfg.model.name, count_parameters(self.model))
        pending = dist.irecv(self.message.buffer, src=SERVER) if self.rank != SERVER else None
        dist.barrier(group=self.group)  # start both clocks together, after every process's set-up
        self.links.wall_origin = time.monotonic()
        for r in range(cfg.train.rounds):
            if self.rank == SERVER:
                row = self.serve_round(r)
                self.server_log.write({**row, "time": time.time()})
            else:
                row, pending = self.client_round(r, pending)
                if cfg.train.dp.enabled:  # DP-SGD on the client: what it has spent so far, at train.dp.delta
                    row = {**row, "epsilon": self.trainer.privacy_spent()}
                self.log.write({**row, "time": time.time()})
            if (r + 1) % cfg.eval.every == 0 or r == cfg.train.rounds - 1:
                self.evaluate(r, row)
        dist.barrier(group=self.group)
        if self.rank == SERVER:
            result, model, how = self.selection.chosen(self.last_eval, self.averaged)
            save_model(self.run_dir / "model.pt", model, name=cfg.model.name, input_shape=self.input_shape,
                       extra={"round": result["round"], "topology": self.topo.name, "overlay": "star"})
            constant = metrics.rmse(self.test.angles, np.full(len(self.test), self.train_mean))
            write_summary(self.run_dir, result, constant, cycle_ms=self.round_ms, num_silos=self.num_silos, cfg=cfg,
                          num_parameters=count_parameters(self.model), selection=how)


def refuse_dfl_only(cfg) -> None:
    """SFL has a star of float32 messages: refuse the peer-to-peer settings instead of ignoring them."""
    if cfg.comm.compression != "none":
        raise DflError(f"comm.compression {cfg.comm.compression} applies to dfl run's peer-to-peer messages; "
                       "dfl sfl sends float32 (set comm.compression: none)")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m dfl.sfl", description="Server-based FL: rank 0 is the server, rank r silo r-1 "
                                              "(run under torchrun; `dfl sfl` starts them all).",
        epilog="example: torchrun --standalone --nproc-per-node 12 -m dfl.sfl --config launch/gaia_sfl.yaml")
    parser.add_argument("--config", type=Path, help="YAML run config (see launch/gaia_sfl.yaml)")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                        help="override a config key, e.g. train.rounds=50 (repeatable)")
    parser.add_argument("--overwrite", action="store_true",
                        help="start afresh in an output.dir that holds another run, removing that run's state")
    args = parser.parse_args(argv)
    args.resume = None
    if "RANK" not in os.environ or "WORLD_SIZE" not in os.environ:
        raise DflError("dfl.sfl runs under torchrun: torchrun --standalone --nproc-per-node N+1 -m dfl.sfl --config F")
    rank, world = int(os.environ["RANK"]), int(os.environ["WORLD_SIZE"])
    setup_logging(rank)
    name_process("server" if rank == 0 else f"silo_{rank - 1:02d}")
    audit.install_from_env("server" if rank == 0 else f"silo_{rank - 1:02d}")
    torch.set_num_threads(1)
    cfg = resolve_config(args)
    set_exit_record(Path(cfg.output.dir), "server" if rank == 0 else f"silo_{rank - 1:02d}")
    init_process_group(timedelta(seconds=max(120.0, cfg.comm.timeout_s)))
    try:
        Federation(cfg, rank, world, overwrite=args.overwrite).train()
    finally:
        dist.destroy_process_group()
    return 0


def entry() -> None:
    """The server's and clients' process entry: :func:`main` with dfl.silo's one-line errors and exit records."""
    from dfl.silo import entry as run

    run(main)


if __name__ == "__main__":
    entry()
