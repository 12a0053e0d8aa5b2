"""Batch-1 inference latency of DroNet and FADNet on one CPU thread.

Run::

    python -m dfl.bench.inference --size 200 --iters 200 --json bench/inference.json

For each model (freshly initialised, eval mode, input ``1 x size x size``) it
times single-frame calls of three runtimes after a warm-up: eager PyTorch
(under ``torch.inference_mode``), the TorchScript module that ``dfl.export``
writes, and ONNX Runtime on the ONNX model that ``dfl.export`` writes
(``intra_op_num_threads=1``; skipped with a note when onnxruntime or the ONNX
exporter is missing). It prints a markdown table of the median and 90th
percentile latency, frames per second at the median, and the largest output
difference from eager. One thread everywhere because a silo's deployment
target (the paper's robot board) is a small CPU, and because it makes the
numbers comparable across machines with different core counts.
"""

from __future__ import annotations

import argparse
import json
import logging
import platform
import statistics
import time
import warnings
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch

from dfl.errors import DflError, run_cli
from dfl.export import ONNX_INPUT, to_onnx_bytes, to_torchscript
from dfl.models import MODELS, build, count_parameters, write_atomically


@dataclass(frozen=True, kw_only=True)
class Timing:
    """Latency of one model under one runtime."""

    model: str
    runtime: str
    median_ms: float
    p90_ms: float
    fps: float
    max_abs_diff: float


def time_calls(fn: Callable[[], object], *, iters: int, warmup: int) -> list[float]:
    """Call ``fn`` ``warmup`` times untimed, then ``iters`` times; return ms per call."""
    for _ in range(warmup):
        fn()
    samples = []
    for _ in range(iters):
        start = time.perf_counter()
        fn()
        samples.append((time.perf_counter() - start) * 1e3)
    return samples


def _timing(model: str, runtime: str, samples: list[float], diff: float) -> Timing:
    median = statistics.median(samples)
    p90 = statistics.quantiles(samples, n=10)[-1] if len(samples) > 1 else median
    return Timing(
        model=model, runtime=runtime, median_ms=median, p90_ms=p90, fps=1e3 / median, max_abs_diff=diff
    )


def _onnx_session(data: bytes):  # -> onnxruntime.InferenceSession
    import onnxruntime as ort

    options = ort.SessionOptions()
    options.intra_op_num_threads = 1
    options.inter_op_num_threads = 1
    options.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    return ort.InferenceSession(data, options, providers=["CPUExecutionProvider"])


def bench_model(name: str, size: int, *, iters: int, warmup: int, notes: list[str]) -> list[Timing]:
    """Time one model under every available runtime; append skips to ``notes``."""
    shape = (1, size, size)
    model = build(name, shape).eval()
    x = torch.rand(1, *shape)
    results = []
    with torch.inference_mode():
        reference = model(x)
        samples = time_calls(lambda: model(x), iters=iters, warmup=warmup)
    results.append(_timing(name, "eager", samples, 0.0))

    scripted = to_torchscript(model)
    with torch.inference_mode():
        diff = (scripted(x) - reference).abs().max().item()
        samples = time_calls(lambda: scripted(x), iters=iters, warmup=warmup)
    results.append(_timing(name, "torchscript", samples, diff))

    try:
        import onnxruntime  # noqa: F401
        import onnxscript  # noqa: F401  (the torch.export-based ONNX exporter needs it)
    except ImportError as exc:
        notes.append(f"{exc.name} is not installed: ONNX Runtime skipped")
        return results
    session = _onnx_session(to_onnx_bytes(model, shape))
    feed = {ONNX_INPUT: x.numpy()}
    diff = float(np.abs(session.run(None, feed)[0] - reference.numpy()).max())
    samples = time_calls(lambda: session.run(None, feed), iters=iters, warmup=warmup)
    results.append(_timing(name, "onnxruntime", samples, diff))
    return results


def _onnxruntime_version() -> str | None:
    try:
        import onnxruntime
    except ImportError:
        return None
    return onnxruntime.__version__


def markdown_table(timings: list[Timing], num_params: dict[str, int]) -> str:
    """Render timings as a markdown table, one row per model and runtime."""
    lines = [
        "| model | params | runtime | median ms | p90 ms | frames/s | max abs diff vs eager |",
        "|---|---:|---|---:|---:|---:|---:|",
    ]
    for t in timings:
        lines.append(
            f"| {t.model} | {num_params[t.model]:,} | {t.runtime} | {t.median_ms:.2f} | "
            f"{t.p90_ms:.2f} | {t.fps:.0f} | {t.max_abs_diff:.1e} |"
        )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    """Command-line entry point; see the module docstring."""
    parser = argparse.ArgumentParser(
        prog="python -m dfl.bench.inference", description=__doc__.splitlines()[0],
        epilog="example:\n  python -m dfl.bench.inference --size 200 --iters 200 --json bench/inference.json",
        formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--size", type=int, default=200,
                        help="input height and width in pixels, one channel (default %(default)s)")
    parser.add_argument("--iters", type=int, default=100,
                        help="timed calls per model and runtime (default %(default)s)")
    parser.add_argument("--warmup", type=int, default=10,
                        help="untimed calls before the timed ones (default %(default)s)")
    parser.add_argument("--json", type=Path, help="also write the results to this JSON file")
    args = parser.parse_args(argv)
    if args.iters < 1 or args.warmup < 0:
        raise DflError("--iters must be >= 1 and --warmup >= 0")

    torch.set_num_threads(1)
    torch.manual_seed(0)
    # Exporter chatter (torchvision ops it skips, internal FutureWarnings) would
    # bury the table.
    logging.getLogger("torch.onnx._internal.exporter._registration").setLevel(logging.ERROR)
    notes: list[str] = []
    timings: list[Timing] = []
    num_params: dict[str, int] = {}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FutureWarning)
        for name in MODELS:
            num_params[name] = count_parameters(build(name, (1, args.size, args.size)))
            timings += bench_model(name, args.size, iters=args.iters, warmup=args.warmup, notes=notes)

    ort_version = _onnxruntime_version()
    print(
        f"Batch 1, input 1x{args.size}x{args.size}, 1 CPU thread, {args.iters} timed calls after "
        f"{args.warmup} warm-up; torch {torch.__version__}, onnxruntime {ort_version or 'absent'}, "
        f"{platform.machine()}"
    )
    print()
    print(markdown_table(timings, num_params))
    for note in dict.fromkeys(notes):
        print(f"\nnote: {note}")
    if args.json is not None:
        report = {
            "size": args.size,
            "iters": args.iters,
            "warmup": args.warmup,
            "threads": 1,
            "torch": torch.__version__,
            "onnxruntime": ort_version,
            "machine": platform.machine(),
            "num_parameters": num_params,
            "notes": list(dict.fromkeys(notes)),
            "timings": [asdict(t) for t in timings],
        }
        text = json.dumps(report, indent=2) + "\n"
        write_atomically(args.json, lambda tmp: tmp.write_text(text))
    return 0


if __name__ == "__main__":
    run_cli(main)
