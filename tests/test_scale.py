"""Scale: nws (22 silos) and geant (40 silos) end to end on tiny inputs, start-up phases and memory recorded."""

from __future__ import annotations

import json
import math

import pytest

from dfl.bench.scale import run_scale
from dfl.runlog import read_jsonl

from test_startup import check_process_report

pytestmark = pytest.mark.slow


@pytest.mark.parametrize("name, silos", [("nws", 22), ("geant", 40)])
def test_large_federation_end_to_end(name, silos, tmp_path):
    row = run_scale(name, rounds=3, input_size=16, data_dir=tmp_path, run_dir=tmp_path / "run")
    assert row["silos"] == silos
    for r in range(silos):
        rows = read_jsonl(tmp_path / "run" / "silos" / f"silo_{r:02d}.jsonl")
        assert [x["round"] for x in rows] == [0, 1, 2] and all(math.isfinite(x["loss"]) for x in rows)
        report = json.loads((tmp_path / "run" / "silos" / f"silo_{r:02d}.process.json").read_text())
        assert 50 < report["peak_rss_mb"] < 2000 and report["startup_s"] > 0
        check_process_report(report, r)
    assert (tmp_path / "run" / "summary.json").is_file()
    # the breakdown: every phase measured on every silo; memory the machine holds is the sum of PSS, not of RSS
    assert row["launch_to_first_round_s"] > row["startup_max_s"]
    assert row["launch"] == "fork" and row["preloaded"]["cpu_s"] > 0.5  # as dfl run starts silos
    assert row["imports"]["torch"]["before_first_round"] == 0  # imported once, by the fork server
    mem = row["memory"]
    assert mem["uss_first_round_total_mb"] <= mem["pss_first_round_total_mb"] < mem["rss_first_round_total_mb"]
    assert mem["silos_fit"] > 0
