"""Test-time adaptation (AdaBN): re-estimate a model's BatchNorm statistics on a new domain.

    python -m dfl.adapt --checkpoint runs/demo/model.pt --images NEW_CAMERA_FRAMES/ --out adapted.pt

A model deployed where no silo trained (another camera, another city, night)
sees frames whose statistics differ from every silo's. AdaBN keeps every
weight and replaces only the BatchNorm running means and variances by those
of unlabelled frames from the new place: no labels, no training, one pass.
``--images`` is a folder of images (searched recursively; ``.jpg``, ``.jpeg``,
``.png``), preprocessed exactly as training frames are. Models built with
``model.norm: group`` have no statistics and are refused (there is nothing to
adapt).
"""

from __future__ import annotations

import argparse
import logging
from pathlib import Path

import numpy as np

from dfl.data import Frames
from dfl.data.preprocess import CorruptImageError, load_image
from dfl.errors import DflError, run_cli
from dfl.evaluate import batchnorm_moments, has_batchnorm, install_moments
from dfl.models import load_model, save_model

log = logging.getLogger("dfl.adapt")
SUFFIXES = (".jpg", ".jpeg", ".png")


def read_images(root: Path, size: tuple[int, int], channels: int, max_frames: int) -> Frames:
    """Up to ``max_frames`` unlabelled frames from ``root``, evenly spaced in name order."""
    if not root.is_dir():
        raise DflError(f"{root}: not a folder of images")
    paths = sorted(p for p in root.rglob("*") if p.suffix.lower() in SUFFIXES and not p.name.startswith("."))
    if not paths:
        raise DflError(f"{root}: no .jpg, .jpeg or .png images")
    paths = [paths[i] for i in np.unique(np.linspace(0, len(paths) - 1, min(len(paths), max_frames)).astype(int))]
    images = []
    for path in paths:
        try:
            images.append(load_image(path, size, channels))
        except CorruptImageError as exc:
            raise DflError(f"{path}: {exc}") from None
    n = len(images)
    return Frames(images=np.stack(images), angles=np.zeros(n, np.float32), groups=np.zeros(n, np.int64),
                  group_names=(root.name,), source=str(root))


def adapt(checkpoint: Path, images: Path, out: Path, *, max_frames: int = 512) -> int:
    """Write ``checkpoint`` with BatchNorm statistics of ``images`` to ``out``; returns the frames used."""
    model, meta = load_model(checkpoint)
    if not has_batchnorm(model):
        raise DflError(f"checkpoint {checkpoint}: {meta['model']} with norm {meta['norm']} has no BatchNorm "
                       "statistics to adapt")
    c, h, w = meta["input_shape"]
    frames = read_images(images, (h, w), c, max_frames)
    install_moments(model, batchnorm_moments(model, frames, max_frames=max_frames))
    extra = {k: v for k, v in meta.items() if k not in ("model", "input_shape", "num_parameters", "norm")}
    save_model(out, model, name=meta["model"], input_shape=(c, h, w),
               extra={**extra, "adapted_on": str(images), "adapted_frames": len(frames)})
    return len(frames)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m dfl.adapt", description=__doc__.splitlines()[0],
        epilog="examples:\n"
               "  # a BatchNorm model first (GroupNorm models, the default, have no statistics to adapt)\n"
               "  python -m dfl.cll --config launch/demo.yaml --set model.norm=batch --set output.dir=runs/cll-bn\n"
               "  python -m dfl.adapt --checkpoint runs/cll-bn/model.pt --images data/synth-64-11/testing/test "
               "--out adapted.pt",
        formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--checkpoint", type=Path, required=True,
                        help="a dfl model file with BatchNorm layers (model.pt of a run with model.norm batch or "
                             "local)")
    parser.add_argument("--images", type=Path, required=True,
                        help="folder of unlabelled frames from the new domain, searched recursively for .jpg, .jpeg "
                             "and .png files")
    parser.add_argument("--out", type=Path, required=True,
                        help="where to write the adapted model (same weights, new BatchNorm statistics)")
    parser.add_argument("--max-frames", type=int, default=512,
                        help="most frames used, evenly spaced in name order (default %(default)s)")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    used = adapt(args.checkpoint, args.images, args.out, max_frames=args.max_frames)
    log.info("adapted %s on %d frames of %s; wrote %s", args.checkpoint, used, args.images, args.out)
    return 0


if __name__ == "__main__":
    run_cli(main)
