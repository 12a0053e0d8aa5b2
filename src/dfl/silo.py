"""One silo of a peer-to-peer federation: the ``torchrun`` entry point.

Every process is one silo; rank r is silo r of the topology. Eleven silos on
gaia on this machine::

    torchrun --standalone --nproc-per-node 11 -m dfl.silo --config launch/gaia.yaml
    launch/run.sh launch/gaia.yaml            # the same; reads the silo count from the topology
    dfl run launch/gaia.yaml --set train.rounds=50

(torchrun refuses the abbreviation ``--nproc``; spell out ``--nproc-per-node``.)
Two machines, 6 + 5 silos, rendezvous at the first one (gloo has no
authentication or encryption: use a private network)::

    host-a$ torchrun --nnodes 2 --nproc-per-node 6 --rdzv-backend c10d \\
                --rdzv-endpoint HOST_A:29400 --rdzv-id gaia1 -m dfl.silo --config launch/gaia.yaml
    host-b$ torchrun --nnodes 2 --nproc-per-node 5 --rdzv-backend c10d \\
                --rdzv-endpoint HOST_A:29400 --rdzv-id gaia1 -m dfl.silo --config launch/gaia.yaml

Options: ``--set key=value`` (any config key, repeatable), ``--resume RUN_DIR``
(continue from the last round every silo checkpointed). Under
``torchrun --max-restarts N`` a restarted group resumes by itself.
"""

from __future__ import annotations

import gc
import sys
import time

# Start-up clock for the process report: Unix time and this process's CPU seconds at each phase. It starts here,
# before the heavy imports, so what came before (interpreter start, runpy, the dfl package) shows apart from them.
_PHASES: dict[str, tuple[float, float]] = {"module_start": (time.time(), time.process_time())}
# While torch imports, the cyclic collector walks the growing heap of module objects over and over (a sixth of
# the import's CPU here) and finds next to nothing: it is off until the imports are done, and what they made
# is frozen then (kept out of every later collection), not left for the next one to walk.
_GC_WAS_ENABLED = gc.isenabled()
gc.disable()


def _mark(phase: str) -> None:
    """Record that start-up reached ``phase`` (the last record of a name wins)."""
    _PHASES[phase] = (time.time(), time.process_time())


class _ImportClock:
    """A meta-path finder that times the first import of a few heavy packages, whoever imports them and when.

    Times are inclusive (what the package imports counts), as ``python -X importtime`` shows cumulatively; a
    package never imported has no entry, which is how the report shows that a silo did without it.
    """

    dfl_import_clock = True  # found by this mark, not by class, when silo.py runs twice (as __main__ and imported)
    WATCH = ("torch", "cv2", "matplotlib", "torch._dynamo")

    def __init__(self) -> None:
        self.seconds: dict[str, float] = {}
        self.cpu_s: dict[str, float] = {}  # the same in this process's CPU time (wall time includes waiting for a core)
        self.done_at: dict[str, float] = {}  # Unix time each finished: before the first round or after

    def forget(self) -> None:
        """Drop what was timed so far (in a process forked after those imports, they were its parent's)."""
        for times in (self.seconds, self.cpu_s, self.done_at):
            times.clear()

    def find_spec(self, name, path=None, target=None):
        if name not in self.WATCH or name in self.seconds:
            return None
        for finder in sys.meta_path:
            spec = None if finder is self or not hasattr(finder, "find_spec") else finder.find_spec(name, path, target)
            if spec is not None:
                break
        else:
            return None
        if spec.loader is not None and hasattr(spec.loader, "exec_module"):  # loaders are made per spec
            exec_module = spec.loader.exec_module

            def timed(module) -> None:
                t0, c0 = time.perf_counter(), time.process_time()
                try:
                    exec_module(module)
                finally:  # an outer (re-entrant) import overwrites an inner one, as cv2's does
                    self.seconds[name], self.cpu_s[name] = time.perf_counter() - t0, time.process_time() - c0
                    self.done_at[name] = time.time()

            spec.loader.exec_module = timed
        return spec


def _import_clock() -> _ImportClock:
    for finder in sys.meta_path:
        if getattr(finder, "dfl_import_clock", False):
            return finder
    clock = _ImportClock()
    sys.meta_path.insert(0, clock)
    return clock


_IMPORTS = _import_clock()

# The imports come after the clocks on purpose (E402 is meant here).
import argparse
import functools
import json
import logging
import os
import signal
from dataclasses import asdict
from datetime import timedelta
from pathlib import Path

import numpy as np
import psutil
import torch
import torch.distributed as dist

from dfl import audit, checkpoint, config, mixing, overlay, rundir, slots, tensorboard, topology
from dfl.comm import Mixer, PeerFailure, build_overlay, gloo_reason, starting_model
from dfl.dpasgd import LocalTrainer, RoundResult, run
from dfl.errors import DflError
from dfl import metrics
from dfl.evaluate import Selection, federated_average, predict, recalibrate_batchnorm, score
from dfl.flat import local_parameters
from dfl.links import LinkLayer
from dfl.models import count_parameters, save_model
from dfl.protocols import assemble, deployed_model, domain_indices, from_sums, residual_sums, sequence_names
from dfl.runlog import JsonlSink, exit_record_path, name_process, setup_logging, write_exit_record
from dfl.silodata import capped_test, is_local, own_test, prepare_data, silo_frames, validation_set

gc.freeze()
if _GC_WAS_ENABLED:
    gc.enable()
_mark("imports_done")
log = logging.getLogger("dfl.silo")

# Where this process records how it failed, once the run directory is known (see entry()).
_exit_record: Path | None = None


def set_exit_record(run_dir: Path, name: str) -> None:
    """Point failure records at ``run_dir`` for process ``name``, clearing one left by an earlier attempt."""
    global _exit_record
    _exit_record = exit_record_path(run_dir, name)
    _exit_record.unlink(missing_ok=True)


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(
        prog="python -m dfl.silo", description="One DPASGD silo (run under torchrun; `dfl run` starts them all).",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="examples:\n  torchrun --standalone --nproc-per-node 11 -m dfl.silo --config launch/gaia.yaml\n"
               "  torchrun --standalone --nproc-per-node 11 -m dfl.silo --resume runs/gaia")
    parser.add_argument("--config", type=Path, help="YAML run config (see launch/)")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                        help="override a config key, e.g. train.rounds=50 (repeatable)")
    parser.add_argument("--resume", type=Path, metavar="RUN_DIR",
                        help="continue the run in RUN_DIR (its config.yaml) from the last round every silo checkpointed")
    parser.add_argument("--overwrite", action="store_true",
                        help="start afresh in an output.dir that holds another run, removing that run's state")
    return parser.parse_args(argv)


def resolve_config(args: argparse.Namespace) -> config.Config:
    if args.resume is not None:
        saved = args.resume / "config.yaml"
        if not saved.is_file():
            raise DflError(f"{saved}: no config.yaml in the run directory to resume")
        overrides = [f"output.dir={args.resume}", *args.overrides]
        return config.load_config(saved, overrides)
    if args.config is None:
        raise DflError("give --config FILE (or --resume RUN_DIR)")
    return config.load_config(args.config, args.overrides)


class Silo:
    """Everything one rank builds from the config, then trains."""

    def __init__(self, cfg: config.Config, rank: int, world: int, resume: bool, overwrite: bool = False) -> None:
        self.cfg, self.rank, self.world = cfg, rank, world
        self.run_dir = Path(cfg.output.dir)
        topo = topology.load(cfg.topology.name)
        if world != topo.num_silos:
            raise DflError(f"topology '{topo.name}' has {topo.num_silos} silos but torchrun started {world} "
                           f"processes; use --nproc-per-node {topo.num_silos} (or launch/run.sh)")
        self.topo = topo
        input_shape = (cfg.data.channels, cfg.data.input_size, cfg.data.input_size)
        self.model, self.message = starting_model(cfg)  # every silo starts from the same model
        self.input_shape = input_shape

        self.overlay = build_overlay(cfg, topo, self.message.payload.numel())
        # DPASGD follows the max-plus recursion on every design (the star too): Karp's cycle time, or the
        # multigraph's mean round time (a 1,600-round recursion); only rank 0 reports it (log line, summary)
        self.cycle_ms = overlay.dpasgd_round_ms(self.overlay) if rank == 0 else None
        self.view = mixing.OverlayView.for_rank(self.overlay, mixing.consensus_matrix(self.overlay), rank)
        self.identity = {"model": cfg.model.name, "num_parameters": count_parameters(self.model),
                         "topology": topo.name, "overlay": cfg.topology.overlay, "num_silos": world,
                         "input_shape": list(input_shape), "norm": cfg.model.norm, "algorithm": cfg.train.algorithm,
                         **checkpoint.config_identity(cfg)}
        # No silo can be more rounds ahead of another than the overlay's diameter (each round needs every
        # in-neighbour's message of that round), so a checkpoint that old exists on every silo.
        self.max_skew = overlay.diameter(self.overlay)
        _mark("model_overlay")

        # Collectives (evaluation, barriers) get their own group, apart from the exchange.
        self.group = dist.new_group(backend="gloo", timeout=timedelta(seconds=max(120.0, cfg.comm.timeout_s)))
        _mark("second_group")
        # The host's compute slots (dfl.slots): its first silo makes the semaphore before the barrier below,
        # the others open it after, and the first removes its name once every silo holds it (in train()).
        n_slots, slot_name, self.first_on_host = slots.plan(cfg.runtime.compute_slots, cfg.output.dir, world)
        self.slots = None
        if n_slots and self.first_on_host:
            self.slots = slots.open_slots(slot_name, n_slots, create=True, timeout_s=cfg.comm.timeout_s)
        if rank == 0:
            self.run_dir.mkdir(parents=True, exist_ok=True)
            self.lock = rundir.claim(self.run_dir)
            if not resume:
                rundir.clear(self.run_dir) if overwrite else rundir.refuse_reuse(self.run_dir)
            prepare_data(cfg, world)
            if not resume:
                config.dump(cfg, self.run_dir / "config.yaml")
        dist.barrier(group=self.group)
        _mark("data_prepared")  # by rank 0; the others waited for it
        if n_slots and not self.first_on_host:
            self.slots = slots.open_slots(slot_name, n_slots, create=False, timeout_s=cfg.comm.timeout_s)
        if rank == 0 and n_slots:
            log.info("compute slots: %d silos of this host run their local steps at once (runtime.compute_slots)",
                     n_slots)
        self.frames, train_all, parts = silo_frames(cfg, rank, world, topo.labels)
        # Every silo scores its own model (local protocol) and its own domain (per-silo protocol).
        self.local_data = is_local(cfg)
        if self.local_data:  # its own test set is its domain; a shared one only the evaluator reads
            self.test = own_test(cfg, rank, topo.labels)
            self.domain = None if self.test is None else np.arange(len(self.test))
            self.shared_test = capped_test(cfg) if rank == cfg.eval.evaluator else None
        else:
            self.test = capped_test(cfg)
            domains = domain_indices(cfg, self.test, [sequence_names(train_all, p) for p in parts])
            self.domain = None if domains is None else domains[rank]
        self.selection = Selection(validation_set(cfg) if rank == 0 else None)  # rank 0 scores the federated model
        _mark("data_read")
        self.train_mean, self.constant_rmse = self._baseline()
        lam = cfg.eval.silos
        if lam is not None and any(not 0 <= s < world for s in lam):
            raise DflError(f"eval.silos lists {lam}; silos are 0..{world - 1}")  # also in preflight
        self.eval_weight = 1.0 if lam is None or rank in lam else 0.0

        self.trainer = LocalTrainer.from_config(self.model, self.frames, cfg.train, seed=cfg.train.seed * 1_000 + rank,
                                                total_steps=cfg.train.rounds * cfg.train.local_steps,
                                                message=self.message)
        self.links = LinkLayer(self.view, emulate=cfg.links.mode == "emulate", compute_ms=cfg.links.compute_ms)
        self.mixer = Mixer(self.view, self.message, self.links, timeout_s=cfg.comm.timeout_s,
                           max_bad_messages=cfg.comm.max_bad_messages, rounds=cfg.train.rounds,
                           compression=cfg.comm.compression)
        self.start_round = 0
        if resume:
            self._resume()
        keep = self.start_round - 1 if resume else None
        self.silo_log = JsonlSink(self.run_dir / "silos" / f"silo_{rank:02d}.jsonl", keep_through_round=keep)
        self.global_log = JsonlSink(self.run_dir / "metrics.jsonl", keep_through_round=keep) if rank == 0 else None
        # after the sinks: on resume the event files are rebuilt from the rows they kept
        self.tb = tensorboard.open_sinks(self.run_dir, rank, cfg.output.tensorboard, resume=resume)
        self.last_eval: dict | None = None

    def _baseline(self) -> tuple[float, float]:
        """The training mean and the constant predictor's test RMSE, from sums the silos all-reduce (no frames)."""
        angles = self.frames.angles.astype(np.float64)
        sums = torch.tensor([angles.sum(), len(angles)], dtype=torch.float64)
        dist.all_reduce(sums, group=self.group)
        mean = float(sums[0] / sums[1])
        if not self.local_data:  # every silo holds the one test set
            return mean, metrics.rmse(self.test.angles, np.full(len(self.test), mean))
        # the shared test set if there is one (its evaluator's sums only), else every silo's own test set pooled
        scored = self.shared_test if self.cfg.eval.shared_test is not None else self.test
        part = np.zeros(5) if scored is None else residual_sums(scored.angles, np.full(len(scored), mean))
        pooled = torch.from_numpy(part)
        dist.all_reduce(pooled, group=self.group)
        return mean, (from_sums(pooled.numpy())[0] if pooled[0] > 0 else float("nan"))

    def _resume(self) -> None:
        found = torch.tensor([-1], dtype=torch.int64)
        if self.rank == 0:
            r = checkpoint.last_complete_round(self.run_dir, self.identity)
            found[0] = -1 if r is None else r
        dist.broadcast(found, src=0, group=self.group)
        r = int(found[0])
        if r < 0:
            on_disk = {rank: checkpoint.rounds_on_disk(self.run_dir, rank) for rank in range(self.world)}
            if any(on_disk.values()):  # work exists but no round of it is on every silo: never drop it silently
                newest = ", ".join(f"silo {k}: {v[-1] if v else 'none'}" for k, v in on_disk.items())
                raise DflError(f"{self.run_dir}: no round is checkpointed on every silo (newest per silo: {newest}); "
                               "refusing to restart from round 0 over them (use --overwrite to start afresh)")
            if self.rank == 0:
                log.warning("no checkpoint in %s yet; starting from round 0", self.run_dir)
            return
        state = checkpoint.load(checkpoint.path_for(self.run_dir, self.rank, r), self.identity)
        with torch.no_grad():
            self.message.payload.copy_(state["params"])  # parameters, and the tracker with gt
        self.trainer.load_state_dict(state["trainer"])
        # (a checkpoint of an older dfl has no mixer state: it had nothing in flight and no public copies)
        self.mixer.load_state_dict(state.get("mixer", {"public": {}, "estimate": {}, "outbox": {}}), r + 1)
        self.links.virtual_s = float(state["virtual_s"])
        self.links.paused_s -= float(state["wall_s"])  # the wall clock continues where it stopped
        self.start_round = r + 1
        if self.rank == 0:
            log.info("resuming %s after round %d", self.run_dir, r)

    # ------------------------------------------------------------------ per round

    def after_round(self, res: RoundResult) -> None:
        cfg = self.cfg
        row = {"round": res.round, "time": time.time(), "wall_s": self.links.wall_s(), "emulated_s": self.links.virtual_s,
               **{k: v for k, v in asdict(res).items() if k != "round"}}
        if cfg.train.dp.enabled:
            row["epsilon"] = self.trainer.privacy_spent()
        self.silo_log.write(row)
        self.tb.silo_row(row)
        last = res.round == cfg.train.rounds - 1
        if (res.round + 1) % cfg.eval.every == 0 or last:
            self.evaluate(res.round, row)
        elif self.rank == 0 and cfg.output.log_every and (res.round + 1) % cfg.output.log_every == 0:
            log.info("round %d/%d  wall %.1f s  emulated %.2f s  loss %.4f", res.round + 1, cfg.train.rounds,
                     row["wall_s"], row["emulated_s"], res.loss)
        if cfg.checkpoint.every and ((res.round + 1) % cfg.checkpoint.every == 0 or last):
            state = {"params": self.message.payload.clone(), "trainer": self.trainer.state_dict(),
                     "mixer": self.mixer.state_dict(),
                     "virtual_s": self.links.virtual_s, "wall_s": self.links.wall_s()}
            checkpoint.save(self.run_dir, self.rank, res.round, self.identity, state, keep=cfg.checkpoint.keep,
                            reached_by_all=res.round - self.max_skew - 1)
        inject_fault(self.rank, res.round)

    def evaluate(self, round: int, row: dict) -> None:
        """Score every protocol of :mod:`dfl.protocols` over collectives; all off both clocks."""
        t0 = time.monotonic()
        cfg = self.cfg
        own_local = [p.detach() for p in local_parameters(self.model)]
        theta, local_avg, consensus = federated_average(self.message.params, own_local, self.eval_weight, self.group)
        self.last_theta = theta
        model = assemble(cfg, theta, local_avg)
        recalibrate_batchnorm(model, self.frames, weight=self.eval_weight, group=self.group)
        # per silo, summed over silos: [0:2] own-model RMSE on its test set and 1; [2:7] residual sums of the
        # deployed model on its domain; [7:12] with local data, those of the federated model on its own test
        # set, or the evaluator's on the shared one (the global protocol)
        sums = np.zeros(12)
        if self.test is not None and len(self.test):
            sums[0], sums[1] = metrics.rmse(self.test.angles, predict(self.model, self.test)), 1.0
            self.model.train()
        if self.domain is not None and len(self.domain):
            deployed = deployed_model(cfg, theta, own_local, self.frames)
            sums[2:7] = residual_sums(self.test.angles[self.domain], predict(deployed, self.test.subset(self.domain)))
        if self.local_data:
            scored = self.shared_test if cfg.eval.shared_test is not None else self.test
            if scored is not None and len(scored):
                sums[7:12] = residual_sums(scored.angles, predict(model, scored))
        packed = torch.from_numpy(sums)
        dist.all_reduce(packed, group=self.group)
        epsilons = self._epsilons() if cfg.train.dp.enabled else None
        if self.rank == 0:
            if self.local_data:
                rmse, eva = from_sums(packed[7:12].numpy())
                result = {"round": round, "rmse": rmse, "eva": eva}
            else:
                result = {"round": round, **score(model, self.test)}
            if self.domain is not None and packed[2] > 0:
                result["per_silo_rmse"], result["per_silo_eva"] = from_sums(packed[2:7].numpy())
            result.update({"local_rmse": float(packed[0] / packed[1]), "consensus": consensus,
                           "wall_s": row["wall_s"], "emulated_s": row["emulated_s"]})
            if epsilons is not None:  # DP-SGD: what each silo has spent so far, at train.dp.delta
                result.update({"epsilon": epsilons, "epsilon_max": max(epsilons), "delta": cfg.train.dp.delta})
            self.selection.offer(model, result)
            self.global_log.write(result)
            self.tb.evaluation(result)
            self.last_eval = result
            self.averaged = model
            per_silo = "" if "per_silo_rmse" not in result else f"  per-silo {result['per_silo_rmse']:.4f}"
            log.info("round %d/%d  wall %.1f s  emulated %.2f s  RMSE %.4f  EVA %.3f%s%s  local %.4f  consensus %.2e",
                     round + 1, cfg.train.rounds, row["wall_s"], row["emulated_s"], result["rmse"], result["eva"],
                     per_silo, Selection.note(result), result["local_rmse"], consensus)
        dist.barrier(group=self.group)
        self.links.pause(time.monotonic() - t0)

    def _epsilons(self) -> list[float]:
        """Every silo's spent epsilon (DP-SGD), gathered through one all-reduce of a vector with one slot per silo."""
        slots = torch.zeros(self.world, dtype=torch.float64)
        slots[self.rank] = self.trainer.privacy_spent()
        dist.all_reduce(slots, group=self.group)
        return [float(e) for e in slots]

    def train(self) -> None:
        if self.rank == 0:
            log.info("%s: %d silos, overlay %s (cycle time %.1f ms), %s %s, %d parameters (%d B per message), "
                     "rounds %d..%d", self.topo.name, self.world, self.cfg.topology.overlay, self.cycle_ms,
                     self.cfg.model.name, self.input_shape, self.identity["num_parameters"], self.message.nbytes,
                     self.start_round, self.cfg.train.rounds - 1)
        _mark("setup_done")
        self.memory_first = memory_mb()  # before the barrier, so reading it delays no clock
        dist.barrier(group=self.group)  # start both clocks together, after every silo's set-up
        self.links.wall_origin = time.monotonic()
        if self.slots is not None and self.first_on_host:
            self.slots.unlink()  # every silo of the host holds it now
        _mark("first_round")
        self.startup_s = time.time() - psutil.Process().create_time()
        if self.start_round < self.cfg.train.rounds:
            run(self.trainer, self.mixer, self.links, local_steps=self.cfg.train.local_steps,
                start_round=self.start_round, rounds=self.cfg.train.rounds, after_round=self.after_round,
                slots=self.slots)
        else:  # resumed after the final round: evaluate what the checkpoints hold
            self.evaluate(self.cfg.train.rounds - 1, {"wall_s": self.links.wall_s(), "emulated_s": self.links.virtual_s})
        if self.slots is not None:
            self.slots.close()
        if self.cfg.model.norm == "local":
            self.save_deployed()
        self.tb.close()
        dist.barrier(group=self.group)
        write_process_report(self.run_dir / "silos" / f"silo_{self.rank:02d}.process.json", self.startup_s,
                             self.memory_first)
        if self.rank == 0:
            self.finish()

    def save_deployed(self) -> None:
        """``models/silo_NN.pt``: what this silo deploys, the averaged shared weights with its own normalisation."""
        deployed = deployed_model(self.cfg, self.last_theta, [p.detach() for p in local_parameters(self.model)],
                                  self.frames)
        save_model(self.run_dir / "models" / f"silo_{self.rank:02d}.pt", deployed, name=self.cfg.model.name,
                   input_shape=self.input_shape, extra={"round": self.cfg.train.rounds - 1, "silo": self.rank,
                                                        "topology": self.topo.name, "overlay": self.cfg.topology.overlay})

    def finish(self) -> None:
        """Write the averaged model (the last evaluated, or the best on data.validation) and a summary beside the metrics."""
        result, model, how = self.selection.chosen(self.last_eval, self.averaged)
        save_model(self.run_dir / "model.pt", model, name=self.cfg.model.name, input_shape=self.input_shape,
                   extra={"round": result["round"], "topology": self.topo.name, "overlay": self.cfg.topology.overlay})
        write_summary(self.run_dir, result, self.constant_rmse, cycle_ms=self.cycle_ms, num_silos=self.world,
                      cfg=self.cfg, num_parameters=self.identity["num_parameters"], selection=how)
        self.lock.release()


def write_summary(run_dir: Path, last_eval: dict, constant_rmse: float, *, cycle_ms: float,
                  num_silos: int, cfg: config.Config, num_parameters: int, selection: dict) -> dict:
    """Write ``summary.json`` (the delivered model's metrics beside the constant baseline) and log it.

    Args:
        last_eval: The evaluation of the model the run delivers (the last, or the best on data.validation).
        selection: How it was chosen (:meth:`dfl.evaluate.Selection.chosen`): ``selected_by`` and, for a
            validation choice, the ``final`` evaluation.
    """
    summary = {**last_eval, "constant_rmse": constant_rmse,
               "cycle_time_ms": cycle_ms, "num_silos": num_silos, "rounds": cfg.train.rounds,
               "model": cfg.model.name, "num_parameters": num_parameters, **selection}
    tmp = run_dir / ".summary.json.tmp"
    tmp.write_text(json.dumps(summary, indent=2))
    os.replace(tmp, run_dir / "summary.json")
    per_silo = "" if summary.get("per_silo_rmse") is None else f", per-silo {summary['per_silo_rmse']:.4f}"
    log.info("done: RMSE %.4f%s%s (constant baseline %.4f) after %d rounds, wall %.1f s, emulated %.2f s; run in %s",
             summary["rmse"], per_silo, Selection.round_note(summary), summary["constant_rmse"], cfg.train.rounds,
             summary.get("final", summary)["wall_s"], summary.get("final", summary)["emulated_s"], run_dir)
    return summary


def memory_mb() -> dict[str, float]:
    """This process's memory in MB: ``uss`` (pages only it holds: what one more silo costs), ``pss`` (shared pages
    split among their sharers: summed over processes, what the machine holds) and ``rss`` (shared pages counted
    whole in every process, so torch's libraries once per silo)."""
    info = psutil.Process().memory_full_info()
    return {k: getattr(info, k) / 2**20 for k in ("uss", "pss", "rss")}


def preloaded() -> dict[str, float] | None:
    """``{"wall_s", "cpu_s"}`` of the launcher's imports if :mod:`dfl.torchrun` forked this process, else None.

    The launcher sets ``DFL_PRELOAD_S`` for the processes it forks, and only for them.
    """
    value = os.environ.get("DFL_PRELOAD_S")
    if value is None:
        return None
    wall, cpu = (float(v) for v in value.split(","))
    return {"wall_s": wall, "cpu_s": cpu}


def write_process_report(path: Path, startup_s: float, memory_first: dict | None = None) -> None:
    """Start-up time (process start to first round) and its phases, import times, and memory of this process.

    ``phases`` are Unix times, ``cpu_s`` this process's CPU seconds at each (``process_start`` is psutil's
    create time, CPU 0); ``imports_s`` the inclusive import time of torch, cv2, matplotlib and torch._dynamo where
    imported at all, ``imports_cpu_s`` the same in CPU seconds, ``imports_at`` when each finished; ``memory_mb``
    USS/PSS/RSS at the first round and now, at the end; ``preloaded`` (forked by :mod:`dfl.torchrun`): the wall and
    CPU seconds the launcher spent importing, once for every silo (its imports are then not this process's);
    ``glibc_tunables`` the allocator settings it started with (:mod:`dfl.allocator`) and ``minor_faults`` the page
    faults it took, start-up included.
    """
    import resource

    phases = {"process_start": (psutil.Process().create_time(), 0.0), **_PHASES}
    report = {"startup_s": startup_s, "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
              "pid": os.getpid(), "host": os.uname().nodename,
              "phases": {k: t for k, (t, _) in phases.items()}, "cpu_s": {k: c for k, (_, c) in phases.items()},
              "imports_s": dict(_IMPORTS.seconds), "imports_cpu_s": dict(_IMPORTS.cpu_s),
              "imports_at": dict(_IMPORTS.done_at),
              "memory_mb": {"first_round": memory_first, "end": memory_mb()}, "preloaded": preloaded(),
              "glibc_tunables": os.environ.get("GLIBC_TUNABLES"),
              "minor_faults": resource.getrusage(resource.RUSAGE_SELF).ru_minflt}
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(json.dumps(report))
    os.replace(tmp, path)


def keep_dynamo_unimported() -> None:
    """Keep torch.optim from importing torch._dynamo in a silo: about 1 s of CPU and 55 MB of memory per process.

    torch imports torch._dynamo (and sympy with it) when an optimiser is first built and stepped, only to tell a
    torch.compile that might be tracing not to: ``torch._disable_dynamo`` wraps Optimizer.add_param_group,
    zero_grad, state_dict and load_state_dict, and ``_use_grad_for_differentiable`` each optimiser's step (grad
    mode off, graph breaks). Nothing can be compiling while torch._dynamo is not imported, so until it is, calling
    the wrapped function itself (in the same grad mode) does the same; this arranges that, and hands back to torch's
    own wrappers once anything imports torch._dynamo. Wrappers are recognised by their code; any other (another
    torch version) is left alone, which loses only the saving.
    """
    from torch.optim import optimizer as torch_optimizer

    disabled = torch._disable_dynamo(lambda: None).__code__
    for wrapper in vars(torch_optimizer.Optimizer).values():
        fn = getattr(wrapper, "__wrapped__", None)  # the method itself; torch caches its disabled form on it
        if getattr(wrapper, "__code__", None) is disabled and fn is not None and not hasattr(fn, "__dynamo_disable"):
            setattr(fn, "__dynamo_disable", _until_dynamo(fn, wrapper))
    use_grad = torch_optimizer._use_grad_for_differentiable(lambda self: None).__code__
    for cls in (torch.optim.Adam, torch.optim.SGD):  # dfl.optim's TorchRule; before any is built (and hooked)
        step = vars(cls).get("step")
        if getattr(step, "__code__", None) is use_grad and hasattr(step, "__wrapped__"):
            cls.step = _step_until_dynamo(step)


def _until_dynamo(fn, wrapper):
    """What ``torch._disable_dynamo`` caches for ``fn`` while torch._dynamo is not imported."""
    def call(*args, **kwargs):
        if "torch._dynamo" in sys.modules:  # from now on torch.compile may run: torch's own disabled form
            delattr(fn, "__dynamo_disable")
            return wrapper(*args, **kwargs)
        return fn(*args, **kwargs)
    return call


def _step_until_dynamo(use_grad_step):
    """An optimiser's step as ``_use_grad_for_differentiable`` runs it, less its graph breaks (which import dynamo)."""
    raw = use_grad_step.__wrapped__

    def step(self, *args, **kwargs):
        if "torch._dynamo" in sys.modules:
            return use_grad_step(self, *args, **kwargs)
        with torch.set_grad_enabled(self.defaults["differentiable"]):
            return raw(self, *args, **kwargs)
    return functools.wraps(raw)(step)


def inject_fault(rank: int, round: int) -> None:
    """Fault injection for tests and drills: ``DFL_FAULT=ACTION:RANK:ROUND[:always]``.

    After ``ROUND`` completes, silo ``RANK`` sends itself SIGKILL (``kill``) or
    SIGSTOP (``stop``), on the first attempt only, so a group restarted by
    ``torchrun --max-restarts`` runs clean; with ``:always``, on every attempt
    (restarts that cannot help).
    """
    spec = os.environ.get("DFL_FAULT")
    if not spec:
        return
    action, at_rank, at_round, *always = spec.split(":")
    if always != ["always"] and int(os.environ.get("TORCHELASTIC_RESTART_COUNT", "0")) > 0:
        return
    if int(at_rank) == rank and int(at_round) == round:
        log.warning("DFL_FAULT: %s after round %d", action, round)
        logging.shutdown()
        os.kill(os.getpid(), {"kill": signal.SIGKILL, "stop": signal.SIGSTOP}[action])


def init_process_group(timeout: timedelta) -> None:
    """Join the gloo group, with store keys kept apart per torchrun attempt.

    A group restarted by ``--max-restarts`` may meet the previous attempt's
    store, whose stale gloo addresses would make the new mesh connect to dead
    ports; a per-attempt prefix keeps each attempt to its own keys.
    """
    store, rank, world = next(dist.rendezvous("env://", timeout=timeout))
    attempt = os.environ.get("TORCHELASTIC_RESTART_COUNT", "0")
    dist.init_process_group("gloo", store=dist.PrefixStore(f"dfl/attempt_{attempt}", store), rank=rank,
                            world_size=world, timeout=timeout)


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    if "RANK" not in os.environ or "WORLD_SIZE" not in os.environ:
        raise DflError("dfl.silo runs under torchrun: torchrun --standalone --nproc-per-node N -m dfl.silo --config F")
    rank, world = int(os.environ["RANK"]), int(os.environ["WORLD_SIZE"])
    setup_logging(rank)
    name_process(f"silo_{rank:02d}")
    if preloaded() is not None:  # forked after the launcher's imports: those (and its marks) are not this process's
        _IMPORTS.forget()
        _PHASES["module_start"] = _PHASES["imports_done"] = (time.time(), time.process_time())
    audit.install_from_env(f"silo_{rank:02d}")  # DFL_AUDIT=DIR: every file opened and every byte sent, recorded
    torch.set_num_threads(1)  # many silos share few cores
    keep_dynamo_unimported()
    cfg = resolve_config(args)
    set_exit_record(Path(cfg.output.dir), f"silo_{rank:02d}")
    resume = args.resume is not None or int(os.environ.get("TORCHELASTIC_RESTART_COUNT", "0")) > 0
    _mark("config")
    init_process_group(timedelta(seconds=max(120.0, cfg.comm.timeout_s)))
    _mark("rendezvous")
    try:
        silo = Silo(cfg, rank, world, resume, overwrite=args.overwrite)
        silo.train()
    finally:
        dist.destroy_process_group()
    return 0


def _record(kind: str, message: str) -> None:
    if _exit_record is not None:
        write_exit_record(_exit_record, rank=int(os.environ.get("RANK", "-1")), kind=kind, message=message)


def entry(main_fn=None, argv: list[str] | None = None) -> None:
    """Run ``main_fn``; user errors and failed peers become one line, an exit record and a non-zero exit."""
    try:
        sys.exit((main_fn or main)(argv))
    except DflError as exc:
        _record("error", str(exc))
        print(f"error: silo {os.environ.get('RANK', '?')}: {exc}", file=sys.stderr)
        os._exit(2)  # skip gloo teardown, which can hang on a half-built group
    except PeerFailure as exc:
        _record("peer", str(exc))
        print(f"error: {exc}", file=sys.stderr)
        os._exit(1)
    except RuntimeError as exc:
        if "gloo" not in str(exc).lower() and "connection" not in str(exc).lower():
            _record("crash", f"{type(exc).__name__}: {exc}")
            raise
        # A collective (setup, evaluation) lost a peer: the peer's own log says why.
        _record("group", f"lost the group ({gloo_reason(exc)})")
        print(f"error: silo {os.environ.get('RANK', '?')}: lost the group ({gloo_reason(exc)})", file=sys.stderr)
        os._exit(1)
    except Exception as exc:
        _record("crash", f"{type(exc).__name__}: {exc}")
        raise


if __name__ == "__main__":
    entry()
