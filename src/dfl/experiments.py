"""The comparison table: {DroNet, FADNet} x {CLL, SFL, DFL} plus Constant and Random.

    python -m dfl.experiments table --data ROOT --format dronet|npz|sim|synth --out results/
        [--models dronet,fadnet] [--methods cll,sfl,dfl] [--topologies gaia,nws] [--rounds 200] [--input-size 64]
        [--config launch/demo.yaml] [--set key=value ...]

Every cell trains under one budget: DFL and SFL run ``--rounds`` communication
rounds of s local steps on every silo; CLL gets the same number of
sample-gradient evaluations (``rounds * s * silos`` minibatches of the same
size). All cells share data, partition, input pipeline, optimiser and test set.
Each cell runs in ``OUT/runs/<model>-<method>-<topology>/``; a cell whose
summary exists for the same resolved config is skipped, so an interrupted
table resumes where it stopped. Writes ``OUT/table.md`` and ``OUT/table.json``
(rows: method; columns: RMSE on the dataset, parameter count), and, with more
than one topology, the per-topology DFL comparison.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import subprocess
import sys
import time
from pathlib import Path

import yaml

from dfl import config, metrics, topology
from dfl.errors import DflError, run_cli
from dfl.runlog import setup_logging

log = logging.getLogger("dfl.experiments")
REPO = Path(__file__).resolve().parents[2]
METHODS = ("cll", "sfl", "dfl")


def cell_config(base: config.Config, *, model: str, method: str, topo: str, out: Path) -> config.Config:
    run_dir = out / "runs" / f"{model}-{method}-{Path(topo).stem}"
    data = config.to_dict(base)
    data["model"]["name"] = model
    data["topology"]["name"] = topo
    data["topology"]["overlay"] = "star" if method == "sfl" else base.topology.overlay
    data["output"]["dir"] = str(run_dir)
    data["checkpoint"]["every"] = 0
    return config.from_dict(data)


def is_done(cfg: config.Config) -> bool:
    run_dir = Path(cfg.output.dir)
    saved = run_dir / "config.yaml"
    if not (run_dir / "summary.json").is_file() or not saved.is_file():
        return False
    return yaml.safe_load(saved.read_text()) == config.to_dict(cfg)


def run_cell(cfg: config.Config, method: str) -> dict:
    run_dir = Path(cfg.output.dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    (run_dir / "summary.json").unlink(missing_ok=True)
    cfg_path = run_dir / "cell.yaml"
    config.dump(cfg, cfg_path)
    t0 = time.monotonic()
    if method == "cll":
        cmd = [sys.executable, "-m", "dfl.cll", "--config", str(cfg_path)]
    else:
        n = topology.load(cfg.topology.name).num_silos + (1 if method == "sfl" else 0)
        module = "dfl.sfl" if method == "sfl" else "dfl.silo"
        cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc-per-node", str(n),
               "-m", module, "--config", str(cfg_path)]
    with open(run_dir / "log.txt", "w") as logf:
        code = subprocess.call(cmd, stdout=logf, stderr=subprocess.STDOUT, env={**os.environ, "OMP_NUM_THREADS": "1"})
    if code != 0:
        tail = [line for line in (run_dir / "log.txt").read_text().splitlines() if "error:" in line]
        raise DflError(f"cell {run_dir.name} failed (exit {code}): {tail[0] if tail else 'see ' + str(run_dir / 'log.txt')}")
    summary = json.loads((run_dir / "summary.json").read_text())
    summary["seconds"] = time.monotonic() - t0
    (run_dir / "summary.json").write_text(json.dumps(summary, indent=2))
    return summary


def baselines(cfg: config.Config) -> dict[str, float]:
    from dfl.silo import prepare_data, read_split

    prepare_data(cfg, topology.load(cfg.topology.name).num_silos)
    train, test = read_split(cfg, cfg.data.train), read_split(cfg, cfg.data.test)
    return {"random": metrics.random_baseline(train.angles, test.angles, seed=cfg.train.seed),
            "constant": metrics.constant_baseline(train.angles, test.angles)}


def render(rows: list[dict], topo_rows: list[dict], dataset: str, budget: str) -> str:
    lines = [f"Dataset: {dataset}. Budget: {budget}.", "", f"| method | {dataset} RMSE | EVA | parameters | time (s) |",
             "|---|---:|---:|---:|---:|"]
    for r in rows:
        eva = "" if r.get("eva") is None else f"{r['eva']:.3f}"
        params = "" if r.get("parameters") is None else f"{r['parameters']:,}"
        secs = "" if r.get("seconds") is None else f"{r['seconds']:.0f}"
        lines.append(f"| {r['method']} | {r['rmse']:.4f} | {eva} | {params} | {secs} |")
    if len(topo_rows) > 1:
        lines += ["", f"| DFL topology | silos | {dataset} RMSE | emulated time (s) | cycle time (ms) |",
                  "|---|---:|---:|---:|---:|"]
        for r in topo_rows:
            lines.append(f"| {r['model']} on {r['topology']} | {r['silos']} | {r['rmse']:.4f} | "
                         f"{r['emulated_s']:.2f} | {r['cycle_time_ms']:.1f} |")
    return "\n".join(lines) + "\n"


def table(args: argparse.Namespace) -> int:
    overrides = [f"data.root={args.data}", f"data.format={args.format}", f"train.rounds={args.rounds}",
                 f"data.input_size={args.input_size}", f"eval.every={args.rounds}", *args.overrides]
    base = config.load_config(args.config, overrides)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    models = args.models.split(",")
    topologies = args.topologies.split(",")
    main_topo = topologies[0]
    t0 = time.monotonic()
    base_rmse = baselines(cell_config(base, model=models[0], method="dfl", topo=main_topo, out=out))
    rows = [{"method": "Random", "rmse": base_rmse["random"]}, {"method": "Constant", "rmse": base_rmse["constant"]}]
    names = {"dronet": "DroNet", "fadnet": "FADNet"}
    methods = args.methods.split(",")
    cells = [(m, meth, main_topo) for m in models for meth in methods]
    cells += [(m, "dfl", t) for m in models for t in topologies[1:] if "dfl" in methods]
    results = {}
    for model, method, topo in cells:
        cfg = cell_config(base, model=model, method=method, topo=topo, out=out)
        if is_done(cfg):
            log.info("%s %s %s: done before, skipped", model, method, topo)
            summary = json.loads((Path(cfg.output.dir) / "summary.json").read_text())
        else:
            log.info("%s %s %s: training ...", model, method, topo)
            summary = run_cell(cfg, method)
            log.info("%s %s %s: RMSE %.4f in %.0f s", model, method, topo, summary["rmse"], summary["seconds"])
        results[(model, method, topo)] = summary
    for model in models:
        for method in methods:
            s = results[(model, method, main_topo)]
            rows.append({"method": f"{names[model]} {method.upper()}", "rmse": s["rmse"], "eva": s.get("eva"),
                         "parameters": s["num_parameters"], "seconds": s.get("seconds")})
    topo_rows = [{"model": names[m], "topology": Path(t).stem, "silos": results[(m, "dfl", t)]["num_silos"],
                  "rmse": results[(m, "dfl", t)]["rmse"], "emulated_s": results[(m, "dfl", t)]["emulated_s"],
                  "cycle_time_ms": results[(m, "dfl", t)]["cycle_time_ms"]}
                 for m in models for t in topologies if "dfl" in methods]
    dataset = f"{Path(args.data).name} ({args.format})"
    budget = (f"{args.rounds} rounds x {base.train.local_steps} local steps x batch {base.train.batch_size} "
              f"(CLL: the same sample-gradient count), input {args.input_size}x{args.input_size}, {Path(main_topo).stem}")
    text = render(rows, topo_rows, dataset, budget)
    for name, content in (("table.md", text), ("table.json", json.dumps(
            {"dataset": dataset, "budget": budget, "rows": rows, "topologies": topo_rows,
             "seconds": time.monotonic() - t0}, indent=2))):
        tmp = out / f".{name}.tmp"
        tmp.write_text(content)
        os.replace(tmp, out / name)
    print(text)
    print(f"wrote {out / 'table.md'} and {out / 'table.json'} in {time.monotonic() - t0:.0f} s")
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m dfl.experiments", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="cmd", required=True)
    t = sub.add_parser("table", help="train the comparison grid and write the table")
    t.add_argument("--data", required=True, help="data root (with training/ and testing/)")
    t.add_argument("--format", default="dronet", choices=("dronet", "npz", "sim", "synth"))
    t.add_argument("--out", default="results")
    t.add_argument("--models", default="dronet,fadnet")
    t.add_argument("--methods", default="cll,sfl,dfl")
    t.add_argument("--topologies", default="gaia", help="first one for the main table; more add a DFL comparison")
    t.add_argument("--rounds", type=int, default=200)
    t.add_argument("--input-size", type=int, default=64)
    t.add_argument("--config", type=Path, default=REPO / "launch" / "demo.yaml")
    t.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    args = parser.parse_args(argv)
    setup_logging()
    for m in args.models.split(","):
        if m not in ("dronet", "fadnet"):
            raise DflError(f"--models: unknown model '{m}'")
    for m in args.methods.split(","):
        if m not in METHODS:
            raise DflError(f"--methods: unknown method '{m}'; choose from {', '.join(METHODS)}")
    return table(args)


if __name__ == "__main__":
    run_cli(main)
