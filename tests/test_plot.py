"""Plots and run reports from a small fake run directory written by the test."""

from __future__ import annotations

import json

import pytest
import yaml

pytest.importorskip("matplotlib")

from dfl import config  # noqa: E402
from dfl.plot import main as plot_main  # noqa: E402
from dfl.plot import plot_run, time_breakdown  # noqa: E402
from dfl.runlog import read_jsonl  # noqa: E402


@pytest.fixture
def fake_run(tmp_path):
    run = tmp_path / "run"
    (run / "silos").mkdir(parents=True)
    cfg = config.from_dict({"topology": {"name": "gaia"}, "model": {"name": "dronet"}, "data": {"input_size": 32}})
    (run / "config.yaml").write_text(yaml.safe_dump(config.to_dict(cfg)))
    with open(run / "metrics.jsonl", "w") as f:
        for k, r in enumerate((9, 19, 29)):
            f.write(json.dumps({"round": r, "rmse": 0.3 - 0.05 * k, "eva": 0.1 * k, "consensus": 10.0 ** -k,
                                "wall_s": 2.0 * (r + 1), "emulated_s": 0.1 * (r + 1)}) + "\n")
    for rank in range(11):
        with open(run / "silos" / f"silo_{rank:02d}.jsonl", "w") as f:
            for r in range(30):
                f.write(json.dumps({"round": r, "wall_s": 2.0 * (r + 1), "emulated_s": 0.1 * (r + 1),
                                    "loss": 1.0 / (r + 1), "compute_s": 0.01, "compute_wall_s": 0.02 + 0.001 * rank,
                                    "wait_s": 0.05, "link_s": 0.03, "bytes_sent": 10, "bytes_received": 10,
                                    "rejected": 0}) + "\n")
        f.close()
    with open(run / "metrics.jsonl", "a") as f:
        f.write('{"round": 39, "rmse": 0.1')  # a torn last line, as a crash would leave
    return run


def test_plot_run_writes_every_picture(fake_run, tmp_path):
    out = tmp_path / "plots"
    written = plot_run(fake_run, out)
    names = sorted(p.name for p in written)
    assert names == ["consensus.png", "loss.png", "overlay.png", "rmse.png", "time_breakdown.png"]
    for p in written:
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and p.stat().st_size > 5000


def test_time_breakdown_matches_the_jsonl(fake_run):
    silos = {r: read_jsonl(fake_run / "silos" / f"silo_{r:02d}.jsonl") for r in range(11)}
    parts = time_breakdown(silos)
    assert parts["compute_s"] == pytest.approx(0.02 + 0.001 * 5)  # the mean over silos 0..10
    assert parts["link_s"] == pytest.approx(0.03)
    assert parts["wait_s"] == pytest.approx(0.02)
    assert len(read_jsonl(fake_run / "metrics.jsonl")) == 3  # the torn line is ignored


def test_plot_cli_refuses_a_non_run(tmp_path, capsys):
    from dfl.errors import run_cli

    with pytest.raises(SystemExit) as e:
        run_cli(plot_main, [str(tmp_path)])
    assert e.value.code == 2 and "no metrics.jsonl" in capsys.readouterr().err


def test_the_overlay_drawn_is_the_one_the_silos_built(tmp_path):
    """Rebuilt from config.yaml on the run's real message: with gradient tracking it carries a tracker beside the
    parameters, twice the bits, and on gaia (DroNet 128x128) that is a different ring than the parameters alone give."""
    from dfl import topology
    from dfl.comm import build_overlay, starting_model
    from dfl.flat import shared_parameters
    from dfl.plot import run_overlay

    cfg = config.from_dict({"topology": {"name": "gaia"}, "model": {"name": "dronet"}, "data": {"input_size": 128},
                            "train": {"algorithm": "gt"}})
    (tmp_path / "config.yaml").write_text(yaml.safe_dump(config.to_dict(cfg)))
    topo, drawn = run_overlay(tmp_path)
    model, msg = starting_model(cfg)
    params = sum(p.numel() for p in shared_parameters(model))
    assert msg.payload.numel() == 2 * params
    assert sorted(drawn.edges) == sorted(build_overlay(cfg, topo, 2 * params).edges)
    assert sorted(drawn.edges) != sorted(build_overlay(cfg, topology.load("gaia"), params).edges)
