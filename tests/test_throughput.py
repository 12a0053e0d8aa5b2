"""The throughput benchmark's physical limit: processes stepping their own model alone, started together, summed.

The machine is shared (other jobs may hold a core at any moment), so the assertions are about what the
measurement guarantees itself (rates, the sum, the processes overlapping in time), and the speed-up of two
processes over one is checked only when each of the two really had a core to itself.
"""

from __future__ import annotations

import math
import os

import pytest

from dfl.bench.throughput import physical_limit

SETTING = {"silos": 2, "input_size": 32, "batch_size": 8, "seconds": 2.0}


@pytest.fixture(scope="module")
def synth2(tmp_path_factory):
    """Two silos x 48 frames of 32x32 synthetic driving."""
    from dfl.data import synth

    root = tmp_path_factory.mktemp("synth2") / "synth-32-2"
    synth.generate(root, silos=2, frames=48, size=32, seed=0, test_frames=16)
    return root


def check_sound(result: dict, processes: int) -> None:
    """Finite positive rates, one per process, summed; every process stepped for the whole time."""
    per = result["per_process"]
    assert result["processes"] == processes and [p["rank"] for p in per] == list(range(processes))
    rates = [p["samples_per_s"] for p in per]
    assert all(math.isfinite(r) and r > 0 for r in rates)
    assert math.isfinite(result["samples_per_s"]) and result["samples_per_s"] == pytest.approx(sum(rates))
    assert all(p["steps"] >= 1 and p["wall_s"] >= SETTING["seconds"] for p in per)
    assert 0 < result["step_ms"] and 0 < result["cpu_share"] <= 1.05


def test_the_limit_sums_processes_that_step_together(synth2):
    alone = physical_limit("dronet", synth2, processes=1, **SETTING)
    pair = physical_limit("dronet", synth2, processes=2, **SETTING)
    check_sound(alone, 1)
    check_sound(pair, 2)
    # started together by a barrier: one after the other would overlap not at all, so 0.5 leaves room for
    # a loaded scheduler starting one of them late
    assert pair["overlap"] > 0.5
    had_two_cores = min(p["cpu_s"] / p["wall_s"] for p in pair["per_process"]) >= 0.8
    if (os.cpu_count() or 1) >= 2 and had_two_cores:
        # each process on its own core: the sum is about twice one alone; 1.2 allows for a shared cache
        assert pair["samples_per_s"] >= 1.2 * alone["samples_per_s"], (pair, alone)


def test_the_limit_brackets_the_federation_and_a_drift_is_reported():
    from dfl.bench.throughput import bracket, quiet_note

    def limit(rate, step_ms, share, others):
        return {"samples_per_s": rate, "step_ms": step_ms, "cpu_share": share, "other_processes": others,
                "processes": 2, "per_process": [{"rank": 0}, {"rank": 1}]}

    steady = bracket(limit(600.0, 100.0, 0.99, 0.01), limit(620.0, 96.0, 0.97, 0.02))
    assert steady["samples_per_s"] == 610.0 and steady["step_ms"] == 98.0
    assert (steady["before_samples_per_s"], steady["after_samples_per_s"]) == (600.0, 620.0)
    assert steady["drift"] == pytest.approx(620 / 600 - 1)
    assert steady["cpu_share"] == 0.97 and steady["other_processes"] == 0.02  # the worse of the two
    assert "WARNING" not in quiet_note({"limit": steady})
    slowed = bracket(limit(600.0, 100.0, 0.99, 0.01), limit(450.0, 133.0, 0.99, 0.01))
    assert "WARNING: the limit changed by -25% across the federation" in quiet_note({"limit": slowed})
