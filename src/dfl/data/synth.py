"""Write a synthetic multi-silo driving data set in DroNet layout.

Run::

    python -m dfl.data.synth --out data/synth --silos 11 --frames 500 --size 200 --seed 0

This writes ``DIR/training/silo_00 ... silo_{N-1}`` (one experiment per silo,
each under its own lighting, weather, camera and road, and with its own
steering bias), ``DIR/testing/test`` (frames drawn from every silo's
conditions, with no steering bias) and ``DIR/synth.json`` describing the
conditions. Frames are 4:3 JPEGs of ``round(1.6*size) x round(1.2*size)``
pixels (320x240 for size 200), so the standard preprocessing crops them to
``size x size`` with no resampling. Read them back with
``dfl.data.load_frames(DIR / "training", fmt="dronet", size=(size, size))``.

The output is a pure function of the arguments (same seed, same bytes). It is
assembled in a temporary folder and renamed into place, so a half-written set
is never mistaken for a complete one; if ``DIR`` already holds a set made with
the same arguments, nothing is done.
"""

from __future__ import annotations

import argparse
import json
import logging
import multiprocessing
import os
import shutil
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from dfl.data import world as scenes
from dfl.errors import DflError, run_cli

logger = logging.getLogger(__name__)

FORMAT_VERSION = 1
META_FILE = "synth.json"
JPEG_QUALITY = 90
# Steering process: c_t = bias + RHO * (c_{t-1} - bias) + noise, so consecutive
# frames look like a drive without making a silo's frames near-duplicates.
CURVE_SD = 0.45
CURVE_RHO = 0.5
OFFSET_SD = 0.25  # metres
MAX_BIAS = 0.35
#: Beside a test experiment's images: the training sequence whose world drew each frame.
DOMAINS_FILE = "domains.txt"

# Frames per rendering job: small enough to balance the test set across workers.
CHUNK_FRAMES = 200


def frame_shape(size: int) -> tuple[int, int]:
    """Return the ``(width, height)`` of frames for a model input of ``size``."""
    return round(1.6 * size), round(1.2 * size)


def make_worlds(num_silos: int, seed: int) -> list[scenes.World]:
    """One world per silo: conditions in :data:`world.CONDITIONS` order, biases shuffled by seed."""
    rng = np.random.default_rng([seed, 0])
    biases = np.linspace(-MAX_BIAS, MAX_BIAS, num_silos) if num_silos > 1 else np.zeros(1)
    biases = rng.permutation(biases)
    return [
        scenes.make_world(scenes.CONDITIONS[i % len(scenes.CONDITIONS)], float(biases[i]),
                          np.random.default_rng([seed, 1, i]))
        for i in range(num_silos)
    ]


@dataclass(frozen=True)
class FrameSpec:
    """Everything one frame depends on; rendering it is then a pure function."""

    world: int  # index into the silo worlds
    curve: float
    offset: float
    travelled: float
    noise_key: tuple[int, ...]  # seeds the frame's own texture, trees and weather


def _silo_drive(world: scenes.World, silo: int, num_frames: int, seed: int) -> list[FrameSpec]:
    """One silo's drive: an AR(1) curve around the silo's bias."""
    rng = np.random.default_rng([seed, 2, silo])
    innovation = np.sqrt(1.0 - CURVE_RHO**2)
    curve, offset, travelled = world.steering_bias, 0.0, 0.0
    specs = []
    for index in range(num_frames):
        curve = world.steering_bias + CURVE_RHO * (curve - world.steering_bias) + innovation * CURVE_SD * rng.normal()
        offset = CURVE_RHO * offset + innovation * OFFSET_SD * rng.normal()
        travelled += rng.uniform(1.0, 3.0)
        specs.append(FrameSpec(silo, float(np.clip(curve, -1.0, 1.0)), float(np.clip(offset, -0.6, 0.6)),
                               float(travelled), (seed, 3, silo, index)))
    return specs


def _test_drive(num_worlds: int, num_frames: int, seed: int) -> list[FrameSpec]:
    """Independent test frames, each under a random silo's conditions, curves unbiased."""
    rng = np.random.default_rng([seed, 4])
    specs = []
    for index in range(num_frames):
        world = int(rng.integers(num_worlds))
        curve = float(np.clip(rng.normal(0.0, CURVE_SD), -1.0, 1.0))
        offset = float(np.clip(rng.normal(0.0, OFFSET_SD), -0.6, 0.6))
        specs.append(FrameSpec(world, curve, offset, float(rng.uniform(0.0, 1000.0)), (seed, 5, index)))
    return specs


def _render_chunk(images: Path, first: int, specs: list[FrameSpec], worlds: list[scenes.World],
                  size: int) -> list[float]:
    """Render frames ``first, first+1, ...`` of one experiment as JPEGs; return their angles."""
    import cv2  # here, not at the top: every silo imports this module (protocols reads DOMAINS_FILE)

    width, height = frame_shape(size)
    angles = []
    for index, spec in enumerate(specs, start=first):
        world = worlds[spec.world]
        rgb = scenes.render(world, spec.curve, spec.offset, spec.travelled,
                            np.random.default_rng(list(spec.noise_key)), width, height)
        ok, jpeg = cv2.imencode(".jpg", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])
        assert ok
        (images / f"{index:06d}.jpg").write_bytes(jpeg.tobytes())
        angles.append(scenes.steering_angle(spec.curve, spec.offset, world))
    return angles


def _write_experiments(experiments: dict[Path, list[FrameSpec]], worlds: list[scenes.World], size: int,
                       workers: int) -> dict[Path, np.ndarray]:
    """Render every experiment (in ``workers`` processes) and write its ``sync_steering.txt``."""
    jobs = []
    for folder, specs in experiments.items():
        (folder / "images").mkdir(parents=True)
        for first in range(0, len(specs), CHUNK_FRAMES):
            jobs.append((folder, first, specs[first : first + CHUNK_FRAMES]))
    if workers > 1:
        # spawn, not fork: the caller may be a training process with threads running.
        context = multiprocessing.get_context("spawn")
        with ProcessPoolExecutor(max_workers=workers, mp_context=context) as pool:
            futures = [pool.submit(_render_chunk, folder / "images", first, specs, worlds, size)
                       for folder, first, specs in jobs]
            results = [future.result() for future in futures]
    else:
        results = [_render_chunk(folder / "images", first, specs, worlds, size) for folder, first, specs in jobs]
    angles: dict[Path, list[float]] = {folder: [] for folder in experiments}
    for (folder, _, _), chunk in zip(jobs, results):
        angles[folder].extend(chunk)
    for folder, specs in experiments.items():
        rows = ["# steering_angle_rad,curve,lane_offset_m"]
        rows += [f"{a:.6f},{s.curve:.6f},{s.offset:.6f}" for a, s in zip(angles[folder], specs)]
        (folder / "sync_steering.txt").write_text("\n".join(rows) + "\n")
    return {folder: np.asarray(values) for folder, values in angles.items()}


def generate(out: str | os.PathLike[str], *, silos: int, frames: int, size: int, seed: int,
             test_frames: int | None = None, workers: int = 1) -> bool:
    """Write the data set to ``out`` unless it is already there.

    The keyword names mirror the command-line flags.

    Args:
        out: destination folder (must not exist, be empty, or hold the same set).
        silos: training experiments to write, one per silo.
        frames: frames per silo.
        size: model input size; frames are ``round(1.6*size) x round(1.2*size)``.
        seed: the only source of randomness.
        test_frames: test frames; default a quarter of all training frames
            (the paper's 80/20 split).
        workers: rendering processes; the bytes written do not depend on it.

    Returns:
        ``True`` if written, ``False`` if ``out`` already held this set.

    Raises:
        DflError: a bad argument, or ``out`` holds something else.
    """
    out = Path(out)
    num_silos, num_frames = silos, frames
    num_test_frames = max(1, round(silos * frames / 4)) if test_frames is None else test_frames
    for name, value, low in (("silos", num_silos, 1), ("frames", num_frames, 1), ("size", size, 16),
                             ("test-frames", num_test_frames, 1), ("workers", workers, 1)):
        if value < low:
            raise DflError(f"--{name} must be >= {low}, got {value}")
    params = {"version": FORMAT_VERSION, "silos": num_silos, "frames": num_frames, "size": size, "seed": seed,
              "test_frames": num_test_frames}
    if out.exists():
        existing = _existing_params(out)
        if existing == params:
            return False
        if existing is not None:
            raise DflError(f"{out}: holds a synthetic set made with {existing}, not {params}; "
                           "remove it or pick another --out")
        if not out.is_dir() or any(out.iterdir()):
            raise DflError(f"{out}: exists and is not a synthetic data set; remove it or pick another --out")

    width, height = frame_shape(size)
    worlds = make_worlds(num_silos, seed)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.parent / f".{out.name}.partial-{os.getpid()}"
    shutil.rmtree(tmp, ignore_errors=True)
    try:
        names = [f"silo_{silo:02d}" for silo in range(num_silos)]
        experiments = {tmp / "training" / name: _silo_drive(world, silo, num_frames, seed)
                       for silo, (name, world) in enumerate(zip(names, worlds))}
        test_folder = tmp / "testing" / "test"
        experiments[test_folder] = _test_drive(num_silos, num_test_frames, seed)
        logger.info("rendering %d frames of %dx%d in %d process(es)",
                    sum(map(len, experiments.values())), width, height, workers)
        angles = _write_experiments(experiments, worlds, size, workers)
        silo_meta = []
        for name, world in zip(names, worlds):
            silo_angles = angles[tmp / "training" / name]
            silo_meta.append({"name": name, **world.describe(), "mean_angle_rad": round(float(silo_angles.mean()), 4),
                          "std_angle_rad": round(float(silo_angles.std()), 4)})
        test_angles = angles[test_folder]
        # Which silo's world each test frame was drawn under, for the per-silo evaluation protocol.
        specs = experiments[test_folder]
        (test_folder / DOMAINS_FILE).write_text("".join(f"{names[spec.world]}\n" for spec in specs))
        meta = {
            "params": params,
            "frame_size_wh": [width, height],
            "image_format": "jpg",
            "layout": "dronet",
            "silos": silo_meta,
            "test": {"name": "test", "frames": num_test_frames, "conditions": "uniform over the silos' worlds",
                     "mean_angle_rad": round(float(test_angles.mean()), 4),
                     "std_angle_rad": round(float(test_angles.std()), 4)},
        }
        (tmp / META_FILE).write_text(json.dumps(meta, indent=2) + "\n")
        if out.exists() and not any(out.iterdir()):
            out.rmdir()
        try:
            os.rename(tmp, out)
        except OSError:
            # Another process may have finished the same set first; theirs is as good as ours.
            if _existing_params(out) != params:
                raise
            shutil.rmtree(tmp, ignore_errors=True)
            return False
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return True


def _existing_params(out: Path) -> dict[str, int] | None:
    """The parameters recorded in ``out/synth.json``, or ``None`` if there is none."""
    meta_file = out / META_FILE
    if not meta_file.is_file():
        return None
    try:
        return json.loads(meta_file.read_text()).get("params")
    except (json.JSONDecodeError, AttributeError):
        raise DflError(f"{meta_file}: not a synth.json this tool wrote; remove {out} to regenerate") from None


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # type: ignore[override]
        # One line and exit status 2 through run_cli, like every other user error.
        raise DflError(message)


def main(argv: list[str] | None = None) -> int:
    """Command-line entry point; see the module docstring."""
    parser = _Parser(
        prog="python -m dfl.data.synth", description=__doc__.split("\n\n")[0],
        epilog="examples:\n"
               "  python -m dfl.data.synth --out data/synth --silos 11 --frames 500 --size 200 --seed 0\n"
               "  python -m dfl.data.synth --out data/synth-64-11 --silos 11 --frames 300 --size 64 --seed 0 "
               "--test-frames 400",
        formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path, required=True,
                        help="destination folder; must not exist, be empty, or hold the same set")
    parser.add_argument("--silos", type=int, default=11,
                        help="number of silos, one training experiment each (default %(default)s)")
    parser.add_argument("--frames", type=int, default=500, help="training frames per silo (default %(default)s)")
    parser.add_argument("--size", type=int, default=200,
                        help="model input size in pixels, at least 16; frames are 1.6x by 1.2x this "
                             "(default %(default)s)")
    parser.add_argument("--seed", type=int, default=0,
                        help="the only source of randomness; same seed, same bytes (default %(default)s)")
    parser.add_argument("--test-frames", type=int, default=None,
                        help="test frames (default: a quarter of all training frames)")
    parser.add_argument("--workers", type=int, default=os.cpu_count() or 1,
                        help="rendering processes (default: one per core; the output does not depend on it)")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    start = time.perf_counter()
    written = generate(args.out, silos=args.silos, frames=args.frames, size=args.size, seed=args.seed,
                       test_frames=args.test_frames, workers=args.workers)
    if written:
        print(f"wrote {args.silos} silos x {args.frames} frames and the test set to {args.out} "
              f"in {time.perf_counter() - start:.1f} s")
    else:
        print(f"{args.out} already holds this data set (cached); nothing to do")
    return 0


if __name__ == "__main__":
    run_cli(main)
