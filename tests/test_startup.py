"""Start-up and memory: the process report's phases, import times and USS/PSS/RSS, and what a silo leaves unimported."""

from __future__ import annotations

import subprocess
import sys

import pytest

from dfl.bench import scale

from conftest import REPO, SQUARE

#: The phase marks of a process report, in the order a silo passes them.
ORDER = ("process_start", "module_start", "imports_done", "config", "rendezvous", "model_overlay", "second_group",
         "data_prepared", "data_read", "setup_done", "first_round")


def check_process_report(report: dict, rank: int) -> None:
    """What every silo's ``silos/silo_NN.process.json`` must hold for the scale benchmark's breakdown to mean much."""
    phases, cpu = report["phases"], report["cpu_s"]
    assert tuple(phases) == ORDER and tuple(cpu) == ORDER
    times = [phases[k] for k in ORDER]
    assert times == sorted(times), phases
    assert [cpu[k] for k in ORDER] == sorted(cpu[k] for k in ORDER) and cpu["process_start"] == 0.0
    assert report["startup_s"] == pytest.approx(phases["first_round"] - phases["process_start"], abs=0.05)
    if report["preloaded"] is None:  # a forked silo has nothing left to import: the two marks are one
        assert 0 < cpu["imports_done"] - cpu["module_start"] < phases["imports_done"] - phases["module_start"] + 0.05
    assert phases["module_start"] - phases["process_start"] < 30  # the interpreter's own start, before silo.py runs
    for when in ("first_round", "end"):
        mem = report["memory_mb"][when]
        assert 20 < mem["uss"] <= mem["pss"] <= mem["rss"] < 2000, (when, mem)
    # the kernel's RSS counters are cached per thread (up to 64 pages each), so /proc's figure may run a few MB
    # ahead of getrusage's peak in a process with gloo's threads
    assert report["memory_mb"]["end"]["rss"] <= report["peak_rss_mb"] + 8
    imports = report["imports_s"]
    if report["preloaded"] is not None:  # forked by dfl.torchrun: the launcher imported torch, once for all
        assert "torch" not in imports and 0.2 < report["preloaded"]["cpu_s"] < report["preloaded"]["wall_s"] + 0.05
        assert cpu["imports_done"] == cpu["module_start"] < 0.5  # nothing left to import here
    else:
        assert 0 < imports["torch"] < phases["imports_done"] - phases["module_start"] + 0.05
        assert 0 < report["imports_cpu_s"]["torch"] <= imports["torch"] + 0.05
    assert "matplotlib" not in imports  # plotting is for the command line, never a silo
    assert "torch._dynamo" not in imports  # torch.optim's Adam no longer pulls it in (keep_dynamo_unimported)
    if rank != 0:  # only rank 0 decodes (on a cache miss); every other silo maps the decode cache
        assert "cv2" not in imports
    assert set(report["imports_at"]) == set(report["imports_cpu_s"]) == set(imports)


@pytest.mark.slow
def test_process_reports_on_a_small_federation(tmp_path):
    """Four silos end to end through the scale benchmark: every report plausible, the breakdown adds up."""
    rows = {}
    for launch in ("fork", "exec"):
        run_dir = tmp_path / f"run-{launch}"
        rows[launch] = row = scale.run_scale(str(SQUARE), rounds=2, input_size=16, data_dir=tmp_path, run_dir=run_dir,
                                             launch=launch)
        for rank, report in enumerate(scale.read_reports(run_dir, 4)):
            check_process_report(report, rank)
            assert (report["preloaded"] is not None) == (launch == "fork")
        assert row["launch"] == launch and (row["preloaded"] is not None) == (launch == "fork")
        assert row["imports"]["matplotlib"] == {"median_s": None, "cpu_median_s": None, "before_first_round": 0,
                                                "after_first_round": 0}
    assert rows["exec"]["imports"]["torch"]["before_first_round"] == 4
    assert rows["fork"]["imports"]["torch"]["before_first_round"] == 0  # imported once, in the launcher
    # what forking buys: the imports' pages held once, not per silo
    assert rows["fork"]["memory"]["uss_per_silo_mb"] < 0.6 * rows["exec"]["memory"]["uss_per_silo_mb"]
    text = scale.format_rows(list(rows.values()))
    assert "| imports in the launcher, once (fork) |" in text and "(4, fork)" in text and "(4, exec)" in text
    phases = row["phases"]
    assert set(phases) == {label for label, _, _ in scale.PHASES}
    assert row["startup_max_s"] < row["launch_to_first_round_s"] < row["total_s"]  # torchrun starts first
    assert all(0 <= p["median_s"] <= p["max_s"] for p in phases.values())
    mem = row["memory"]
    assert mem["uss_end_total_mb"] <= mem["pss_end_total_mb"] <= mem["rss_end_total_mb"]
    assert mem["silos_fit"] > 4 and mem["shared_mb"] >= 0
    assert row["available_lowest_mb"] <= row["available_before_mb"]
    text = scale.format_rows([row])
    assert "launch to first round" in text and "USS / PSS / RSS" in text and "second gloo group" in text


def test_breakdown_and_projection_arithmetic():
    """Phases are intervals between consecutive marks (and the launch); fit = (memory - reserve - shared) / USS."""
    def report(offset, uss):
        marks = {k: 100.0 + offset + i for i, k in enumerate(ORDER)}
        return {"phases": marks, "cpu_s": {k: 0.5 * i for i, k in enumerate(ORDER)},
                "memory_mb": {"first_round": {"uss": uss, "pss": uss + 10, "rss": uss + 100},
                              "end": {"uss": uss + 5, "pss": uss + 15, "rss": uss + 105}}}

    reports = [report(0.0, 100.0), report(2.0, 120.0)]
    got = scale.breakdown(reports, launched=99.0)
    assert got["launcher (torchrun; fork: and its imports)"] == {"median_s": 2.0, "max_s": 3.0, "cpu_median_s": 0.0}
    assert got["imports"] == {"median_s": 1.0, "max_s": 1.0, "cpu_median_s": 0.5}
    mem = scale.memory_summary(reports, total_mb=10_000.0, reserve_mb=1_000.0)
    assert mem["uss_per_silo_mb"] == 115.0 and mem["shared_mb"] == 20.0  # sum(PSS) - sum(USS), the larger
    assert mem["silos_fit"] == int((10_000 - 1_000 - 20) // 115)


def _python(code: str) -> str:
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO, timeout=120)
    assert proc.returncode == 0, proc.stderr[-2000:]
    return proc.stdout.strip()


def test_a_silo_imports_no_plotting_image_decoding_or_dynamo():
    out = _python("import gc, sys, dfl.silo\n"
                  "print(sorted(m for m in ('cv2', 'matplotlib', 'torch._dynamo') if m in sys.modules), gc.isenabled(),"
                  " sorted(dfl.silo._IMPORTS.seconds))")
    assert out == "[] True ['torch']"


TRAIN = """
import sys, torch
import dfl.silo as silo
if "{mode}" != "plain":
    silo.keep_dynamo_unimported()
torch.manual_seed(0)
flat = []
for make in (lambda p: torch.optim.Adam(p, lr=1e-2), lambda p: torch.optim.SGD(p, lr=1e-2, momentum=0.9)):
    model = torch.nn.Sequential(torch.nn.Linear(8, 16), torch.nn.ReLU(), torch.nn.Linear(16, 1))
    opt = make(model.parameters())
    for step in range(12):
        if step == 6 and "{mode}" == "handover":
            import torch._dynamo  # something imports dynamo mid-run: torch's own wrappers take over
        opt.zero_grad()
        model(torch.randn(4, 8)).pow(2).mean().backward()
        opt.step()
        assert torch.is_grad_enabled()
    opt.load_state_dict(opt.state_dict())
    flat.append(torch.cat([p.detach().flatten() for p in model.parameters()]))
print("torch._dynamo" in sys.modules, repr(torch.cat(flat).double().sum().item()))
"""


def test_keeping_dynamo_unimported_trains_exactly_the_same():
    plain = _python(TRAIN.format(mode="plain"))
    patched = _python(TRAIN.format(mode="patched"))
    handover = _python(TRAIN.format(mode="handover"))
    assert plain.split()[0] == "True" and patched.split()[0] == "False" and handover.split()[0] == "True"
    assert plain.split()[1] == patched.split()[1] == handover.split()[1]  # bit for bit


def test_old_result_files_still_format():
    """Rows written before the breakdown (an older bench/scale.json) give the one table they can."""
    old = [{"topology": "gaia", "silos": 11, "total_s": 28.6, "startup_max_s": 21.9, "startup_mean_s": 21.8,
            "startup_per_silo_s": 1.99, "rss_mean_mb": 376.0, "rss_max_mb": 381.3, "rss_total_mb": 4135.9}]
    text = scale.format_rows(old)
    assert text.count("| topology |") == 1 and "| gaia | 11 | exec | 21.9 | 1.99 | 376 / 381 | 4.0 | 29 |" in text
