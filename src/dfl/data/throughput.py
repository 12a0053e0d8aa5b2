"""Measure how fast a data source loads: cold JPEG decoding versus the frame cache.

Run::

    python -m dfl.data.throughput data/synth/training --fmt dronet --size 200

It times three loads of the same source and prints frames per second for
each: decoding with the cache off, decoding while writing the cache entry,
and reading that entry back. The cache entry for these settings is rewritten.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from dfl.data import cache as frame_cache
from dfl.data.loader import READERS, load_frames
from dfl.data.preprocess import normalise_size
from dfl.errors import run_cli


def measure(root: Path, *, fmt: str, size: int, channels: int) -> dict[str, float]:
    """Return frames per second for ``cold``, ``cold_write`` and ``cached`` loads, and ``frames``."""
    listing = READERS[fmt](root)
    key = frame_cache.cache_key(listing.source_files(), normalise_size(size), channels)
    entry = listing.cache_dir / frame_cache.CACHE_DIR / f"{key}.npy"
    entry.unlink(missing_ok=True)

    rates: dict[str, float] = {}
    for name, cache in (("cold", False), ("cold_write", True), ("cached", True)):
        start = time.perf_counter()
        frames = load_frames(root, fmt=fmt, size=size, channels=channels, cache=cache)
        rates[name] = len(frames) / (time.perf_counter() - start)
    rates["frames"] = float(len(frames))
    return rates


def main(argv: list[str] | None = None) -> int:
    """Command-line entry point; see the module docstring."""
    parser = argparse.ArgumentParser(
        prog="python -m dfl.data.throughput", description=__doc__.split("\n\n")[0],
        epilog="example:\n  python -m dfl.data.throughput data/synth-64-11/training --fmt dronet --size 64",
        formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("root", type=Path, help="data folder to read, laid out as --fmt expects")
    parser.add_argument("--fmt", default="dronet", choices=sorted(READERS),
                        help="reader for ROOT (default %(default)s)")
    parser.add_argument("--size", type=int, default=200,
                        help="frames are read at SIZE x SIZE pixels (default %(default)s)")
    parser.add_argument("--channels", type=int, default=1, choices=(1, 3),
                        help="1 for grayscale, 3 for RGB (default %(default)s)")
    args = parser.parse_args(argv)
    rates = measure(args.root, fmt=args.fmt, size=args.size, channels=args.channels)
    print(
        f"{args.root} ({int(rates['frames'])} frames, {args.channels}x{args.size}x{args.size}): "
        f"cold decode {rates['cold']:.0f} frames/s, decode+write cache {rates['cold_write']:.0f} frames/s, "
        f"cached {rates['cached']:.0f} frames/s"
    )
    return 0


if __name__ == "__main__":
    run_cli(main)
