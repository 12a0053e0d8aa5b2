"""Centralised learning (CLL): one process trains on every silo's frames pooled together.

The reference point without privacy: the same model, optimiser, batch size and
input pipeline as a silo, on the union of all silos' training data, scored on
the same test set. By default it gets the same number of sample-gradient
evaluations as the federation it is compared with (``rounds * local_steps *
num_silos`` minibatches)::

    python -m dfl.cll --config launch/demo.yaml [--steps N] [--eval-every K] [--set key=value]

Writes ``metrics.jsonl`` (step, epoch, RMSE, EVA, wall time, and as emulated
time the CPU time of the steps so far, the clock federations are compared on),
``model.pt`` and
``summary.json`` to ``output.dir`` (``runs/NAME-cll`` style paths are up to you).
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import time
from pathlib import Path

import numpy as np
import torch

from dfl import config, metrics, topology
from dfl.dpasgd import LocalTrainer
from dfl.errors import DflError, run_cli
from dfl.evaluate import Selection, score
from dfl.models import build, count_parameters, save_model
from dfl.runlog import JsonlSink, setup_logging
from dfl.silodata import capped_test, load_split_for_silos, pooled_train, prepare_data, validation_set

log = logging.getLogger("dfl.cll")


def train_cll(cfg: config.Config, *, steps: int | None = None, eval_every: int | None = None) -> dict:
    """Train centrally and return the summary (also written to ``output.dir``)."""
    torch.set_num_threads(1)
    num_silos = topology.load(cfg.topology.name).num_silos
    steps = steps or cfg.train.rounds * cfg.train.local_steps * num_silos
    if steps < 1:
        raise DflError(f"--steps must be >= 1, got {steps}")
    if eval_every is not None and eval_every < 0:
        raise DflError(f"--eval-every must be >= 1, got {eval_every}")
    run_dir = Path(cfg.output.dir)
    if run_dir.exists() and not run_dir.is_dir():
        raise DflError(f"output.dir {run_dir} is a file, not a folder")
    # Everything that can refuse the run (data, model, trainer) comes before output.dir is made, so a
    # refused run leaves no empty or half-written run folder behind.
    prepare_data(cfg, num_silos)
    train, test = pooled_train(cfg, num_silos), capped_test(cfg)
    selection = Selection(validation_set(cfg))
    if test is None:  # local data without a shared test set: every silo's own test set, pooled
        test = load_split_for_silos(cfg, num_silos)[1]
    input_shape = (cfg.data.channels, cfg.data.input_size, cfg.data.input_size)
    torch.manual_seed(cfg.train.seed)
    model = build(cfg.model.name, input_shape, cfg.model.norm)
    trainer = LocalTrainer.from_config(model, train, cfg.train, seed=cfg.train.seed, total_steps=steps, federated=False)
    steps_per_epoch = max(1, len(train) // trainer.sampler.batch_size)
    eval_every = eval_every or max(1, steps // 10)

    try:
        run_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise DflError(f"output.dir {run_dir}: cannot create it ({exc.strerror or exc})") from None
    config.dump(cfg, run_dir / "config.yaml")
    sink = JsonlSink(run_dir / "metrics.jsonl")
    log.info("CLL: %s on %d pooled frames from %d silos, %d steps (%.1f epochs), eval every %d", cfg.model.name,
             len(train), num_silos, steps, steps / steps_per_epoch, eval_every)
    t0, paused, losses, result, cpu_s = time.monotonic(), 0.0, [], {}, 0.0
    for step in range(1, steps + 1):
        c0 = time.process_time()
        losses.append(trainer.step())
        cpu_s += time.process_time() - c0
        if step % eval_every == 0 or step == steps:
            e0 = time.monotonic()
            # emulated: one central machine computing every step in turn (the silos' clock, no links)
            result = {"step": step, "epoch": step / steps_per_epoch, **score(model, test),
                      "loss": float(np.mean(losses)), "wall_s": e0 - t0 - paused, "emulated_s": cpu_s}
            selection.offer(model, result)
            sink.write(result)
            losses = []
            log.info("step %d/%d  epoch %.2f  wall %.1f s  RMSE %.4f  EVA %.3f%s", step, steps, result["epoch"],
                     result["wall_s"], result["rmse"], result["eva"], Selection.note(result))
            paused += time.monotonic() - e0
    sink.close()
    result, delivered, how = selection.chosen(result, model)
    save_model(run_dir / "model.pt", delivered, name=cfg.model.name, input_shape=input_shape,
               extra={"round": result["step"], "topology": "cll", "overlay": "none"})
    summary = {**result, **how, "constant_rmse": metrics.constant_baseline(train.angles, test.angles),
               "random_rmse": metrics.random_baseline(train.angles, test.angles, seed=cfg.train.seed),
               "steps": steps, "model": cfg.model.name, "num_parameters": count_parameters(model),
               "num_frames": len(train)}
    tmp = run_dir / ".summary.json.tmp"
    tmp.write_text(json.dumps(summary, indent=2))
    os.replace(tmp, run_dir / "summary.json")
    chosen = f" at step {summary['step']}, the best of validation RMSE {summary['val_rmse']:.4f}" \
        if summary["selected_by"] == "validation" else ""
    log.info("done: RMSE %.4f%s (constant baseline %.4f) after %d steps; run in %s", summary["rmse"], chosen,
             summary["constant_rmse"], steps, run_dir)
    return summary


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m dfl.cll", description="Centralised training on pooled data.",
        epilog="examples:\n"
               "  python -m dfl.cll --config launch/demo.yaml\n"
               "  python -m dfl.cll --config launch/demo.yaml --set model.name=dronet --steps 3300 --eval-every 550",
        formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--config", type=Path, required=True,
                        help="YAML run config (see launch/), the one the federation it is compared with uses")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                        help="override a config key, value parsed as YAML, e.g. train.lr=0.002 (repeatable)")
    parser.add_argument("--steps", type=int,
                        help="minibatch steps (default: train.rounds x train.local_steps x silos, the federation's "
                             "sample-gradient count)")
    parser.add_argument("--eval-every", type=int,
                        help="evaluate on the test set every K steps, and after the last (default: steps/10)")
    args = parser.parse_args(argv)
    setup_logging()
    train_cll(config.load_config(args.config, args.overrides), steps=args.steps, eval_every=args.eval_every)
    return 0


if __name__ == "__main__":
    run_cli(main)
