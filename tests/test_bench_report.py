"""The benchmark report is assembled from the result files, number for number."""

from __future__ import annotations

import json
import os

from dfl.bench import convergence
from dfl.bench.common import machine
from dfl.bench.report import build_report


def test_report_quotes_the_result_files(tmp_path):
    curves = {
        "DFL gaia": [{"round": 9, "rmse": 0.20, "emulated_s": 1.0, "wall_s": 5.0},
                     {"round": 19, "rmse": 0.15, "emulated_s": 2.0, "wall_s": 10.0}],
        "DFL nws": [{"round": 9, "rmse": 0.18, "emulated_s": 0.8, "wall_s": 8.0},
                    {"round": 19, "rmse": 0.14, "emulated_s": 1.6, "wall_s": 16.0}],
        "SFL gaia": [{"round": 9, "rmse": 0.22, "emulated_s": 3.0, "wall_s": 6.0},
                     {"round": 19, "rmse": 0.17, "emulated_s": 6.0, "wall_s": 12.0}],
    }
    summary = convergence.summarise(curves, None)
    assert summary["target_rmse"] == 0.17
    assert summary["runs"]["DFL gaia"]["emulated_to_target_s"] == 2.0
    assert summary["runs"]["DFL gaia"]["dfl_over_sfl_emulated"] == 2.0 / 6.0
    assert summary["runs"]["DFL nws"]["rounds_per_emulated_s"] == 20 / 1.6
    summary.update(cores=2, rounds=20, input_size=64, model="fadnet")
    (tmp_path / "convergence").mkdir()
    (tmp_path / "convergence" / "convergence.json").write_text(json.dumps({"summary": summary, "curves": curves}))
    (tmp_path / "throughput.json").write_text(json.dumps({
        "model": "fadnet", "input_size": 64, "batch_size": 32, "silos": 11, "rounds": 30, "cores": 2,
        "simulation_threads": 2, "simulation_samples_per_s": 400.0, "dfl_samples_per_s": 500.0, "ratio": 1.25,
        "limit_samples_per_s": 550.0, "ratio_to_limit": 500.0 / 550.0}))
    (tmp_path / "exchange.json").write_text(json.dumps([{
        "topology": "gaia", "silos": 11, "design": "ring", "message_bytes": 1259200, "checksum": "xxh3", "rounds": 100,
        "bare_wall_ms": 8.0, "bare_cpu_ms": 1.0, "preposted_wall_ms": 7.5, "preposted_cpu_ms": 1.0,
        "passes_wall_ms": 12.0, "passes_cpu_ms": 1.8, "passes_wall_ratio": 1.5, "mix_wall_ms": 13.0,
        "mix_cpu_ms": 2.0, "wall_ratio": 13.0 / 8.0, "cpu_ratio": 2.0, "preposted_wall_ratio": 13.0 / 7.5,
        "machine": "2 cores, AMD EPYC, 32 MB L3"}]))
    (tmp_path / "scale.json").write_text(json.dumps([{
        "topology": "geant", "silos": 40, "total_s": 120.0, "startup_max_s": 80.0, "startup_mean_s": 70.0,
        "startup_per_silo_s": 2.0, "rss_mean_mb": 300.0, "rss_max_mb": 320.0, "rss_total_mb": 12288.0}]))
    text = build_report(tmp_path)
    assert "| DFL gaia | 0.1500 | 2.0 | 10.0 | 10.00 | 0.33 |" in text
    assert "| SFL gaia | 0.1700 | 6.0 | 12.0 | 3.33 |  |" in text
    assert "Ratio dfl / simulation: **1.25**" in text
    assert "| physical limit: one process per core, stepping alone | 550 |" in text
    assert "Ratio dfl / limit: **0.91**" in text
    assert "## Exchange overhead\n\n`python -m dfl.bench.exchange`\n\nMeasured on: 2 cores, AMD EPYC, 32 MB L3.\n" in text
    assert text.count("Measured on:") == 1  # the other result files here name no machine (written before they did)
    assert "| gaia | 11 | ring | xxh3 | 8.0 / 1.00 | 7.5 / 1.00 | 12.0 / 1.80 | 13.0 / 2.00 | 1.50 | **1.62** |" in text
    assert "| geant | 40 | exec | 80.0 | 2.00 | 300 / 320 | 12.0 | 120 |" in text
    assert "## Runtime overhead" in text and "(not run)" in text  # comm.json is missing


def test_overlay_bench_times_each_variant_to_the_rings_final_rmse(tmp_path):
    from dfl.bench import overlays

    def rows(*points):
        return [{"round": 10 * (k + 1) - 1, "rmse": rmse, "emulated_s": t, "wall_s": 2 * t}
                for k, (rmse, t) in enumerate(points)]

    curves = {"gaia": {"ring": rows((0.22, 2.0), (0.20, 4.0)),
                       "multigraph": rows((0.19, 0.5), (0.21, 1.0), (0.19, 1.5), (0.19, 2.0)),
                       "ring+bf16": rows((0.23, 1.8), (0.21, 3.6))}}
    traffic = {"gaia": {"ring": 40.0, "multigraph": 12.0, "ring+bf16": 20.0}}
    s = overlays.summarise(curves, traffic)["gaia"]
    assert s["target_rmse"] == 0.20
    assert s["runs"]["ring"]["emulated_to_target_s"] == 4.0 and s["runs"]["ring"]["over_ring"] == 1.0
    # the multigraph dips to the target at 0.5 s, leaves it, and holds it from 1.5 s on
    assert s["runs"]["multigraph"]["emulated_to_target_s"] == 0.5 and s["runs"]["multigraph"]["held_s"] == 1.5
    assert s["runs"]["multigraph"]["over_ring"] == 1.5 / 4.0
    assert s["runs"]["ring+bf16"]["emulated_to_target_s"] is None  # never at or below 0.20
    assert s["runs"]["multigraph"]["round_ms"] == 1e3 * 2.0 / 40
    summary = overlays.summarise(curves, traffic)
    (tmp_path / "overlays").mkdir()
    (tmp_path / "overlays" / "overlays.json").write_text(json.dumps({"budget": "20 rounds", "summary": summary,
                                                                     "curves": curves}))
    text = build_report(tmp_path)
    assert "| multigraph |  | 0.1900 | 2.0 | 0.5 | 1.5 | 0.38x | 50.0 | 12 |" in text
    assert "| ring+bf16 |  | 0.2100 | 3.6 | not reached | not reached |  | 180.0 | 20 |" in text


def test_the_machine_line_names_the_cpu_and_its_last_cache(tmp_path):
    cpuinfo = tmp_path / "cpuinfo"
    cpuinfo.write_text("processor\t: 0\nvendor_id\t: AuthenticAMD\nmodel name\t: AMD EPYC 7B13\n\nprocessor\t: 1\n")
    cache = tmp_path / "cache"
    for i, (level, size) in enumerate([(1, "32K"), (1, "32K"), (2, "512K"), (3, "32768K")]):
        (cache / f"index{i}").mkdir(parents=True)
        (cache / f"index{i}" / "level").write_text(f"{level}\n")
        (cache / f"index{i}" / "size").write_text(f"{size}\n")
    cores = os.cpu_count()
    assert machine(cpuinfo=cpuinfo, cache_dir=cache) == f"{cores} cores, AMD EPYC 7B13, 32 MB L3"
    (cache / "index3" / "size").write_text("1536K\n")  # not a whole number of MB
    assert machine(cpuinfo=cpuinfo, cache_dir=cache) == f"{cores} cores, AMD EPYC 7B13, 1.5 MB L3"
    # where Linux says nothing (another OS, a container without /sys), the core count alone
    assert machine(cpuinfo=tmp_path / "none", cache_dir=tmp_path / "none") == f"{cores} cores"
