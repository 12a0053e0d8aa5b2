"""The experiment runner end to end on a tiny synthetic set: two cells, one round."""

from __future__ import annotations

import contextlib
import json
import signal
import subprocess
import sys

import psutil
import pytest

from conftest import REPO, silos_under

pytestmark = pytest.mark.slow
SQUARE = REPO / "tests" / "data" / "square.gml"


def table_command(tmp_path, *options: str) -> list[str]:
    """The runner on a tiny synthetic set (made here) of four silos, DroNet 32x32, writing to tmp_path/results."""
    from dfl.data import synth

    data = tmp_path / "synth"
    synth.generate(data, silos=4, frames=24, size=32, seed=0, test_frames=16)
    return [sys.executable, "-m", "dfl.experiments", "table", "--data", str(data), "--format", "synth",
            "--out", str(tmp_path / "results"), "--models", "dronet", "--topologies", str(SQUARE),
            "--input-size", "32", "--set", "data.synth_frames=24", "--set", "data.synth_test_frames=16", *options]


def test_table_runner_writes_and_resumes(tmp_path):
    out = tmp_path / "results"
    cmd = table_command(tmp_path, "--methods", "cll,dfl", "--rounds", "1", "--cll-steps", "0")
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=400)
    assert proc.returncode == 0, proc.stderr[-2000:]
    table = json.loads((out / "table.json").read_text())
    methods = [r["method"] for r in table["rows"]]
    assert methods == ["Random", "Constant", "DroNet CLL", "DroNet DFL"]
    md = (out / "table.md").read_text()
    for r in table["rows"]:
        assert f"| {r['method']} | {r['rmse']:.4f} |" in md
    dfl_summary = json.loads((out / "runs" / "dronet-dfl-square" / "summary.json").read_text())
    assert table["rows"][3]["rmse"] == pytest.approx(dfl_summary["rmse"])
    # the equal-time comparison takes each method's last evaluation inside the shortest run's emulated time
    assert table["time_budget_s"] == pytest.approx(min(r["emulated_s"] for r in table["rows"][2:]))
    assert "At an equal budget of" in md and (out / "curves.png").stat().st_size > 0
    cll_summary = json.loads((out / "runs" / "dronet-cll-square" / "summary.json").read_text())
    assert cll_summary["steps"] == 4  # 1 round x 1 local step x 4 silos
    # a second call finds every cell done and only rewrites the table
    again = subprocess.run(cmd, capture_output=True, text=True, timeout=200)
    assert again.returncode == 0 and again.stderr.count("done before, skipped") == 2


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT], ids=["SIGTERM", "SIGINT"])
def test_a_signal_to_the_table_runner_alone_stops_the_cell_it_is_running(tmp_path, sig):
    """``kill PID`` / ``kill -INT PID`` reach the runner alone; the federation it started must not run on without it."""
    cmd = table_command(tmp_path, "--methods", "dfl", "--rounds", "500",
                        "--set", "links.core_gbps=0.03")  # about 0.3 s a round: the cell runs for minutes
    # A job started in the background of a non-interactive shell inherits SIGINT ignored (and Python then keeps
    # it so); the runner is started as a terminal's foreground job has it, with SIGINT at its default.
    runner = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                              preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    cell = tmp_path / "results" / "runs" / "dronet-dfl-square"
    below = silos_under(runner, lambda: list((cell / "silos").glob("silo_*.jsonl")),  # once every silo is set up
                        what="the cell's silos never started", timeout_s=180)
    runner.send_signal(sig)
    try:
        _, stderr = runner.communicate(timeout=120)
    except subprocess.TimeoutExpired:  # it did not stop: leave nothing running on the machine
        runner.kill()
        for p in below:
            with contextlib.suppress(psutil.NoSuchProcess):
                p.kill()
        raise
    if sig == signal.SIGTERM:
        assert runner.returncode == 128 + signal.SIGTERM
        assert "error: cell dronet-dfl-square stopped by SIGTERM" in stderr
    else:
        assert runner.returncode == 130 and "interrupted" in stderr
    _, alive = psutil.wait_procs(below, timeout=30)
    assert alive == [], [p.cmdline() for p in alive]
    assert not (cell / "summary.json").exists()  # not taken for a finished cell next time
