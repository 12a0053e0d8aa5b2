"""Collect the benchmark results into one markdown report.

    python -m dfl.bench.report bench/          # writes bench/results.md

Reads what ``make bench`` leaves in the folder (``convergence/convergence.json``, ``overlays/overlays.json``,
``links-*.json``, ``comm.json``, ``exchange.json``, ``throughput.json``, ``scale.json``); a missing
file is noted, not fatal. Every number in the report comes from those files.
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

from dfl.bench import comm, convergence, exchange, links, overlays, scale
from dfl.bench.common import machine
from dfl.bench.throughput import bracket_note
from dfl.errors import DflError, run_cli


def _load(path: Path):
    return json.loads(path.read_text()) if path.is_file() else None


def measured_on(rows: list[dict] | None) -> str:
    """A line naming the machine a section's figures came from, where its result file says (newer ones do)."""
    where = sorted({r["machine"] for r in rows or [] if r.get("machine")})
    return f"Measured on: {'; '.join(where)}.\n\n" if where else ""


def build_report(folder: Path) -> str:
    parts = [f"# dfl benchmarks\n\nReport written on: {machine()}. Commands: `make bench` "
             "(each section names its own command).\n"]
    conv = _load(folder / "convergence" / "convergence.json")
    parts.append("## Wall-clock convergence\n\n`python -m dfl.bench.convergence --out bench/convergence`\n")
    if conv:
        s = conv["summary"]
        parts.append(f"FADNet {s['input_size']}x{s['input_size']}, {s['rounds']} rounds, {s['cores']} cores.\n\n"
                     + convergence.format_summary(s) + "\n\n![convergence](convergence/convergence.png)\n")
    else:
        parts.append("(not run)\n")
    ov = _load(folder / "overlays" / "overlays.json")
    parts.append("## Time to accuracy: ring, multigraph, bf16\n\n`python -m dfl.bench.overlays --out bench/overlays`\n")
    parts.append(overlays.format_summary(ov["summary"], ov["budget"]) + "\n\n![overlays](overlays/overlays.png)\n"
                 if ov else "(not run)\n")
    link_files = sorted(folder.glob("links-*.json"))
    parts.append("## Emulation fidelity\n\n`python -m dfl.bench.links --topology T --designs ring,mst,mbst,star,complete`\n")
    rows = [r for f in link_files for r in json.loads(f.read_text())]
    parts.append((measured_on(rows) + links.format_rows(rows) if rows else "(not run)") + "\n")
    for name, title, module in (("comm.json", "Runtime overhead", comm), ("exchange.json", "Exchange overhead", exchange),
                                ("scale.json", "Memory and scale", scale)):
        data = _load(folder / name)
        parts.append(f"## {title}\n\n`python -m dfl.bench.{module.__name__.rsplit('.', 1)[1]}`\n")
        parts.append(measured_on(data) + (module.format_rows(data) if data else "(not run)") + "\n")
    tp = _load(folder / "throughput.json")
    parts.append("## Throughput against the machine's limit and a one-process simulation\n\n"
                 "`python -m dfl.bench.throughput`\n")
    if tp:
        parts.append(measured_on([tp]))
        limit = tp.get("limit_samples_per_s")
        parts.append(f"{tp['model']} {tp['input_size']}x{tp['input_size']}, batch {tp['batch_size']}, {tp['silos']} silos, "
                     f"{tp['rounds']} rounds, {tp['cores']} cores.\n\n| runtime | samples/s |\n|---|---:|\n"
                     + (f"| physical limit: one process per core, stepping alone{bracket_note(tp.get('limit', {}))} | "
                        f"{limit:.0f} |\n" if limit else "")
                     + f"| one-process simulation ({tp['simulation_threads']} threads) | "
                     f"{tp['simulation_samples_per_s']:.0f} |\n| dfl, one process per silo | {tp['dfl_samples_per_s']:.0f} |\n"
                     + (f"\nRatio dfl / limit: **{tp['ratio_to_limit']:.2f}**\n" if limit else "")
                     + f"\nRatio dfl / simulation: **{tp['ratio']:.2f}**\n")
    else:
        parts.append("(not run)\n")
    return "\n".join(parts)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m dfl.bench.report", description=__doc__.splitlines()[0],
        epilog="example:\n  python -m dfl.bench.report bench          # after make bench; writes bench/results.md",
        formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("folder", type=Path,
                        help="benchmark folder (convergence/convergence.json, links-*.json, comm.json, "
                             "throughput.json, scale.json; missing files are noted); results.md is written there")
    args = parser.parse_args(argv)
    if not args.folder.is_dir():
        raise DflError(f"{args.folder}: no such benchmark folder")
    text = build_report(args.folder)
    tmp = args.folder / ".results.md.tmp"
    tmp.write_text(text)
    os.replace(tmp, args.folder / "results.md")
    print(f"wrote {args.folder / 'results.md'}")
    return 0


if __name__ == "__main__":
    run_cli(main)
