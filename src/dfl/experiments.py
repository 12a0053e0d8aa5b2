"""The comparison table: {DroNet, FADNet} x {CLL, SFL, DFL} plus Constant and Random.

    python -m dfl.experiments table [--data ROOT] [--format dronet|npz|sim|synth] [--out results/]
        [--models dronet,fadnet] [--methods cll,sfl,dfl] [--topologies gaia,nws] [--rounds 600]
        [--cll-steps 3300] [--norms batch,group,local] [--input-size 64] [--config launch/demo.yaml]
        [--set key=value ...]

Each method trains to a stated budget, long enough for its test RMSE to level
off: DFL and SFL ``--rounds`` communication rounds of s local steps on every
silo, CLL ``--cll-steps`` minibatch steps (``0``: the federation's
sample-gradient count). All cells share data, partition, input pipeline,
training settings (``--config``) and test set. A second table compares the
methods at an equal emulated-time budget: the shortest run's emulated time,
with each other method's RMSE at its last evaluation inside it (CLL's
emulated time is the CPU time of its steps on one machine).

Each cell runs in ``OUT/runs/<model>-<method>-<topology>[-<norm>]/``; a cell
whose summary exists for the same resolved config is skipped, so an
interrupted table resumes where it stopped. Writes ``OUT/table.md``,
``OUT/table.json`` and ``OUT/curves.png`` (RMSE against emulated time, with
matplotlib), and, with more topologies or ``--norms``, the DFL comparisons.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import yaml

from dfl import allocator, assets, config, metrics, topology
from dfl.children import stopping_with
from dfl.errors import DflError, run_cli
from dfl.runlog import setup_logging

log = logging.getLogger("dfl.experiments")
REPO = Path(__file__).resolve().parents[2]
METHODS = ("cll", "sfl", "dfl")
#: The real Udacity frames beside a checkout, used when --data is not given.
DEFAULT_DATA = REPO.parent / "shared" / "data" / "udacity_hmb3_dev"
DEFAULT_ROUNDS = 600
DEFAULT_CLL_STEPS = 3300


def cell_config(base: config.Config, *, model: str, method: str, topo: str, out: Path, norm: str | None = None,
                rounds: int | None = None) -> config.Config:
    tag = "" if norm is None else f"-{norm}"
    run_dir = out / "runs" / f"{model}-{method}-{Path(topo).stem}{tag}"
    data = config.to_dict(base)
    data["model"]["name"] = model
    if norm is not None:
        data["model"]["norm"] = norm
    data["topology"]["name"] = topo
    data["topology"]["overlay"] = "star" if method == "sfl" else base.topology.overlay
    data["output"]["dir"] = str(run_dir)
    data["checkpoint"]["every"] = 0
    if rounds is not None:
        data["train"]["rounds"] = rounds
    return config.from_dict(data)


def is_done(cfg: config.Config, steps: int | None = None) -> bool:
    run_dir = Path(cfg.output.dir)
    saved = run_dir / "config.yaml"
    if not (run_dir / "summary.json").is_file() or not saved.is_file():
        return False
    if steps is not None and json.loads((run_dir / "summary.json").read_text()).get("steps") != steps:
        return False
    return yaml.safe_load(saved.read_text()) == config.to_dict(cfg)


def run_cell(cfg: config.Config, method: str, steps: int | None = None) -> dict:
    run_dir = Path(cfg.output.dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    (run_dir / "summary.json").unlink(missing_ok=True)
    cfg_path = run_dir / "cell.yaml"
    config.dump(cfg, cfg_path)
    t0 = time.monotonic()
    if method == "cll":
        cmd = [sys.executable, "-m", "dfl.cll", "--config", str(cfg_path)]
        if steps is not None:
            cmd += ["--steps", str(steps), "--eval-every", str(max(1, steps // 20))]
    else:
        n = topology.load(cfg.topology.name).num_silos + (1 if method == "sfl" else 0)
        module = "dfl.sfl" if method == "sfl" else "dfl.silo"
        # a cell is recomputed whole when it is not done, so whatever an earlier attempt left goes
        cmd = [sys.executable, "-m", "dfl.torchrun", "--standalone", "--nproc-per-node", str(n),
               "-m", module, "--config", str(cfg_path), "--overwrite"]
    with open(run_dir / "log.txt", "w") as logf, stopping_with() as stop:  # a SIGTERM stops the cell's processes too
        # CLL starts with the allocator settings dfl.torchrun gives the silos, so the methods' wall times compare
        proc = stop.attach(subprocess.Popen(cmd, stdout=logf, stderr=subprocess.STDOUT,
                                            env={**os.environ, "OMP_NUM_THREADS": "1", **allocator.tuned(os.environ)}))
        try:
            code = proc.wait()
        except BaseException:  # Ctrl-C (torchrun has it too) or a kill -INT to the runner alone: stop the cell
            proc.terminate()
            try:
                proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                proc.kill()
            raise
    if stop.signal is not None and code != 0:  # not a user error: the runner was told to stop, and says so
        print(f"error: cell {run_dir.name} stopped by {signal.Signals(stop.signal).name} with its processes; "
              "run the same command again to redo it (finished cells are kept)", file=sys.stderr)
        raise SystemExit(stop.exit_code)
    if code != 0:
        tail = [line for line in (run_dir / "log.txt").read_text().splitlines() if "error:" in line]
        raise DflError(f"cell {run_dir.name} failed (exit {code}): {tail[0] if tail else 'see ' + str(run_dir / 'log.txt')}")
    summary = json.loads((run_dir / "summary.json").read_text())
    summary["seconds"] = time.monotonic() - t0
    (run_dir / "summary.json").write_text(json.dumps(summary, indent=2))
    return summary


def baselines(cfg: config.Config) -> dict[str, float]:
    from dfl.silodata import prepare_data, read_split

    prepare_data(cfg, topology.load(cfg.topology.name).num_silos)
    train, test = read_split(cfg, cfg.data.train), read_split(cfg, cfg.data.test)
    return {"random": metrics.random_baseline(train.angles, test.angles, seed=cfg.train.seed),
            "constant": metrics.constant_baseline(train.angles, test.angles)}


def curve(run_dir: Path) -> list[dict]:
    """The evaluations of one cell, in order (``metrics.jsonl``)."""
    path = Path(run_dir) / "metrics.jsonl"
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()] if path.is_file() else []


def at_time(points: list[dict], budget_s: float) -> dict | None:
    """The last evaluation at or before ``budget_s`` emulated seconds."""
    inside = [p for p in points if p.get("emulated_s") is not None and p["emulated_s"] <= budget_s * (1 + 1e-9)]
    return inside[-1] if inside else None


def _num(value, fmt: str) -> str:
    return "" if value is None else format(value, fmt)


def render(rows: list[dict], extra: dict[str, list[dict]], dataset: str, budget: str, time_budget_s: float) -> str:
    lines = [f"Dataset: {dataset}. Budget: {budget}.", "",
             "| method | RMSE (global) | per-silo RMSE | EVA | parameters | budget | emulated s | wall s |",
             "|---|---:|---:|---:|---:|---|---:|---:|"]
    for r in rows:
        lines.append(f"| {r['method']} | {r['rmse']:.4f} | {_num(r.get('per_silo_rmse'), '.4f')} | "
                     f"{_num(r.get('eva'), '.3f')} | {_num(r.get('parameters'), ',')} | {r.get('budget', '')} | "
                     f"{_num(r.get('emulated_s'), '.1f')} | {_num(r.get('seconds'), '.0f')} |")
    timed = [r for r in rows if r.get("at_time") is not None]
    if timed:
        lines += ["", f"At an equal budget of {time_budget_s:.1f} emulated seconds (the shortest run above; CLL: "
                  "its steps' compute time on one machine):", "",
                  "| method | RMSE (global) | at emulated s | progress |", "|---|---:|---:|---|"]
        for r in timed:
            p = r["at_time"]
            progress = f"step {p['step']}" if "step" in p else f"round {p['round'] + 1}"
            lines.append(f"| {r['method']} | {p['rmse']:.4f} | {p['emulated_s']:.1f} | {progress} |")
    if extra.get("topologies") and len(extra["topologies"]) > 1:
        lines += ["", "| DFL topology | silos | RMSE (global) | per-silo RMSE | emulated time (s) | cycle time (ms) |",
                  "|---|---:|---:|---:|---:|---:|"]
        for r in extra["topologies"]:
            lines.append(f"| {r['model']} on {r['topology']} | {r['silos']} | {r['rmse']:.4f} | "
                         f"{_num(r.get('per_silo_rmse'), '.4f')} | {r['emulated_s']:.2f} | {r['cycle_time_ms']:.1f} |")
    if extra.get("norms"):
        lines += ["", "| DFL normalisation | RMSE (global) | per-silo RMSE | local models (mean) |",
                  "|---|---:|---:|---:|"]
        for r in extra["norms"]:
            lines.append(f"| {r['model']} {r['norm']} | {r['rmse']:.4f} | {_num(r.get('per_silo_rmse'), '.4f')} | "
                         f"{_num(r.get('local_rmse'), '.4f')} |")
    return "\n".join(lines) + "\n"


def plot_curves(cells: dict[str, Path], path: Path, title: str) -> bool:
    """RMSE against emulated time for every cell, one PNG (False when matplotlib is missing)."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return False
    fig, ax = plt.subplots(figsize=(7, 4.2))
    for label, run_dir in cells.items():
        points = [p for p in curve(run_dir) if p.get("emulated_s") is not None]
        if points:
            ax.plot([p["emulated_s"] for p in points], [p["rmse"] for p in points], marker=".", label=label)
    ax.set_xscale("log")
    ax.set_xlabel("emulated time (s, log scale)")
    ax.set_ylabel("test RMSE (global model)")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    tmp = path.with_name(f".{path.name}.tmp.png")
    fig.savefig(tmp, dpi=110)
    plt.close(fig)
    os.replace(tmp, path)
    return True


def table(args: argparse.Namespace) -> int:
    overrides = [f"data.root={args.data}", f"data.format={args.format}", f"train.rounds={args.rounds}",
                 f"data.input_size={args.input_size}", *args.overrides]
    base = config.load_config(args.config, overrides)
    if not any(o.startswith("eval.every=") for o in args.overrides):
        base = config.from_dict(config.to_dict(base), [f"eval.every={max(1, args.rounds // 20)}"])
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    models = args.models.split(",")
    topologies = args.topologies.split(",")
    norms = [n for n in args.norms.split(",") if n] if args.norms else []
    main_topo = topologies[0]
    num_silos = topology.load(main_topo).num_silos
    cll_steps = args.cll_steps or args.rounds * base.train.local_steps * num_silos
    t0 = time.monotonic()
    base_rmse = baselines(cell_config(base, model=models[0], method="dfl", topo=main_topo, out=out))
    rows = [{"method": "Random", "rmse": base_rmse["random"]}, {"method": "Constant", "rmse": base_rmse["constant"]}]
    names = {"dronet": "DroNet", "fadnet": "FADNet"}
    methods = args.methods.split(",")
    cells = [(m, meth, main_topo, None) for m in models for meth in methods]
    cells += [(m, "dfl", t, None) for m in models for t in topologies[1:] if "dfl" in methods]
    cells += [(m, "dfl", main_topo, n) for m in models for n in norms if n != base.model.norm]
    results, dirs = {}, {}
    for model, method, topo, norm in cells:
        cfg = cell_config(base, model=model, method=method, topo=topo, out=out, norm=norm)
        if method == "cll" and args.cll_norm:
            cfg = config.from_dict(config.to_dict(cfg), [f"model.norm={args.cll_norm}"])
        steps = cll_steps if method == "cll" else None
        label = " ".join(x for x in (model, method, Path(topo).stem, norm) if x)
        if is_done(cfg, steps):
            log.info("%s: done before, skipped", label)
            summary = json.loads((Path(cfg.output.dir) / "summary.json").read_text())
        else:
            log.info("%s: training ...", label)
            summary = run_cell(cfg, method, steps)
            log.info("%s: RMSE %.4f in %.0f s", label, summary["rmse"], summary["seconds"])
        results[(model, method, topo, norm)] = summary
        dirs[(model, method, topo, norm)] = Path(cfg.output.dir)
    main_rows = []
    for model in models:
        for method in methods:
            s = results[(model, method, main_topo, None)]
            budget = f"{s['steps']} steps" if method == "cll" else f"{s['rounds']} rounds"
            if s.get("selected_by") == "validation":  # the delivered model is an earlier evaluation's
                at = s["step"] if method == "cll" else s["round"] + 1
                budget += f"; best on validation at {at:,} (last: {s['final']['rmse']:.4f})"
            main_rows.append({"method": f"{names[model]} {method.upper()}", "rmse": s["rmse"], "eva": s.get("eva"),
                              "per_silo_rmse": s.get("per_silo_rmse"), "parameters": s["num_parameters"],
                              "budget": budget, "emulated_s": s.get("final", s).get("emulated_s"),
                              "seconds": s.get("seconds"),
                              "run": str(dirs[(model, method, main_topo, None)])})
    times = [r["emulated_s"] for r in main_rows if r.get("emulated_s")]
    time_budget_s = min(times) if times else 0.0
    for r in main_rows:
        r["at_time"] = at_time(curve(Path(r["run"])), time_budget_s) if times else None
    rows += main_rows
    extra = {
        "topologies": [{"model": names[m], "topology": Path(t).stem, "silos": results[(m, "dfl", t, None)]["num_silos"],
                        "rmse": results[(m, "dfl", t, None)]["rmse"],
                        "per_silo_rmse": results[(m, "dfl", t, None)].get("per_silo_rmse"),
                        "emulated_s": results[(m, "dfl", t, None)].get("final", results[(m, "dfl", t, None)])["emulated_s"],
                        "cycle_time_ms": results[(m, "dfl", t, None)]["cycle_time_ms"]}
                       for m in models for t in topologies if "dfl" in methods],
        "norms": [{"model": names[m], "norm": n,
                   **{k: results[key].get(k) for k in ("rmse", "per_silo_rmse", "local_rmse")}}
                  for m in models for n in norms if "dfl" in methods
                  for key in [(m, "dfl", main_topo, None if n == base.model.norm else n)]],
    }
    dataset = f"{Path(args.data).name} ({args.format})"
    budget = (f"DFL and SFL {args.rounds} rounds x {base.train.local_steps} local step(s) x batch "
              f"{base.train.batch_size} per silo, CLL {cll_steps} steps of batch {base.train.batch_size}; "
              f"{base.train.algorithm}, norm {base.model.norm} (CLL: {args.cll_norm or base.model.norm}); "
              f"input {args.input_size}x{args.input_size}, "
              f"{Path(main_topo).stem}")
    text = render(rows, extra, dataset, budget, time_budget_s)
    labels = {f"{names[m]} {meth.upper()}" + ("" if t == main_topo else f" {Path(t).stem}") + (f" {n}" if n else ""): d
              for (m, meth, t, n), d in dirs.items()}
    if plot_curves(labels, out / "curves.png", f"{dataset}: test RMSE against emulated time"):
        text += "\n![curves](curves.png)\n"
    for name, content in (("table.md", text), ("table.json", json.dumps(
            {"dataset": dataset, "budget": budget, "rows": rows, "time_budget_s": time_budget_s, **extra,
             "seconds": time.monotonic() - t0}, indent=2))):
        tmp = out / f".{name}.tmp"
        tmp.write_text(content)
        os.replace(tmp, out / name)
    print(text)
    print(f"wrote {out / 'table.md'} and {out / 'table.json'} in {time.monotonic() - t0:.0f} s")
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m dfl.experiments", description=__doc__.splitlines()[0],
        epilog="examples:\n"
               "  python -m dfl.experiments table --data data/synth-64-11 --format synth --out results\n"
               "  python -m dfl.experiments table --help",
        formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="cmd", required=True, help="what to run; COMMAND --help lists its arguments")
    t = sub.add_parser(
        "table", help="train the comparison grid and write the table",
        description="Train {DroNet, FADNet} x {CLL, SFL, DFL}, add Constant and Random, write OUT/table.md, "
                    "OUT/table.json and OUT/curves.png.",
        epilog="examples:\n"
               "  python -m dfl.experiments table --out results/real\n"
               "  python -m dfl.experiments table --data data/synth-64-11 --format synth --out results "
               "--set data.synth_frames=300 --set data.synth_test_frames=400\n"
               "  python -m dfl.experiments table --data data/hmb3-dev --format dronet --out results/real "
               "--topologies gaia,nws\n"
               "  python -m dfl.experiments table --data data/synth-64-11 --format synth --out results "
               "--models fadnet --norms batch,group,local",
        formatter_class=argparse.RawDescriptionHelpFormatter)
    t.add_argument("--data", default=str(DEFAULT_DATA) if DEFAULT_DATA.is_dir() else None,
                   required=not DEFAULT_DATA.is_dir(),
                   help=f"data root with training/ and testing/ (default: {DEFAULT_DATA} when it exists)")
    t.add_argument("--format", default="dronet", choices=("dronet", "npz", "sim", "synth"),
                   help="data format of --data (default %(default)s)")
    t.add_argument("--out", default="results", help="output folder; cells run in OUT/runs/ (default %(default)s)")
    t.add_argument("--models", default="dronet,fadnet",
                   help="comma-separated models: dronet, fadnet (default %(default)s)")
    t.add_argument("--methods", default="cll,sfl,dfl",
                   help="comma-separated methods: cll, sfl, dfl (default %(default)s)")
    t.add_argument("--topologies", default="gaia",
                   help="comma-separated topology names or .gml paths; the first is the main table's, more add a "
                        "DFL comparison (default %(default)s)")
    t.add_argument("--rounds", type=int, default=DEFAULT_ROUNDS,
                   help=f"DFL and SFL communication rounds (default {DEFAULT_ROUNDS})")
    t.add_argument("--cll-steps", type=int, default=DEFAULT_CLL_STEPS,
                   help=f"CLL minibatch steps (default {DEFAULT_CLL_STEPS}; 0 = the federation's sample-gradient "
                        "count, rounds x local steps x silos)")
    t.add_argument("--cll-norm", default="batch", choices=("batch", "group", "local", ""),
                   help="model.norm of the CLL cells (default batch, CLL's best; '' = the config's)")
    t.add_argument("--norms", default="",
                   help="comma-separated model.norm values for extra DFL cells, e.g. batch,group,local "
                        "(default: none)")
    t.add_argument("--input-size", type=int, default=64, help="input frames are SIZE x SIZE pixels (default 64)")
    t.add_argument("--config", type=Path, default=None,
                   help="base config for every cell (default: launch/real.yaml, the settings tuned on real frames; "
                        "launch/demo.yaml for --format synth)")
    t.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a config key in every cell (repeatable)")
    args = parser.parse_args(argv)
    setup_logging()
    if args.config is None:
        args.config = assets.path("launch", "demo.yaml" if args.format == "synth" else "real.yaml")
    for m in args.models.split(","):
        if m not in ("dronet", "fadnet"):
            raise DflError(f"--models: unknown model '{m}'")
    for m in args.methods.split(","):
        if m not in METHODS:
            raise DflError(f"--methods: unknown method '{m}'; choose from {', '.join(METHODS)}")
    for n in filter(None, args.norms.split(",")):
        if n not in ("batch", "group", "local"):
            raise DflError(f"--norms: unknown normalisation '{n}'; choose from batch, group, local")
    return table(args)


if __name__ == "__main__":
    run_cli(main)
