"""``load_frames``: any supported source in, preprocessed :class:`Frames` out.

The readers only list files and labels; decoding, preprocessing and caching
happen here, once, the same way for every format.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

from dfl.data import cache as frame_cache
from dfl.data.dronet import list_dronet
from dfl.data.frames import Frames, Listing
from dfl.data.npz import decode_embedded, list_npz
from dfl.data.preprocess import CorruptImageError, load_image, normalise_size
from dfl.data.sim import list_sim
from dfl.errors import DflError

logger = logging.getLogger(__name__)

READERS: dict[str, Callable[..., Listing]] = {"dronet": list_dronet, "npz": list_npz, "sim": list_sim}


def _decode_all(
    paths: list[Path], size: tuple[int, int], channels: int
) -> tuple[np.ndarray, list[tuple[Path, str]]]:
    """Decode every path into one array; return it and the ``(path, reason)`` failures.

    cv2 releases the GIL while decoding, so a few threads use the cores.
    """
    images = np.zeros((len(paths), channels, *size), dtype=np.uint8)
    failures: list[tuple[Path, str]] = []

    def work(index: int) -> None:
        try:
            images[index] = load_image(paths[index], size, channels)
        except CorruptImageError as exc:  # load_image turns unreadable files into this too
            failures.append((paths[index], str(exc)))

    with ThreadPoolExecutor(max_workers=min(4, os.cpu_count() or 1)) as pool:
        list(pool.map(work, range(len(paths))))
    failures.sort()
    return images, failures


def load_frames(
    root: str | os.PathLike[str],
    *,
    fmt: str = "dronet",
    size: int | tuple[int, int] = (200, 200),
    channels: int = 1,
    cache: bool = True,
    skip_corrupt: bool = False,
) -> Frames:
    """Read a data source and preprocess its frames for a model input of ``size``.

    Args:
        root: the data root; what it may be depends on ``fmt`` (see
            :mod:`dfl.data.dronet`, :mod:`dfl.data.npz`, :mod:`dfl.data.sim`).
        fmt: ``"dronet"`` (folders with ``images/`` and ``sync_steering.txt``),
            ``"npz"`` (FADNet archives, of file names or of frames) or ``"sim"`` (simulator CSV).
        size: model input ``(H, W)``, or an int for a square.
        channels: 1 for grayscale, 3 for RGB.
        cache: keep decoded frames in ``.dfl-cache/`` beside the data (see
            :mod:`dfl.data.cache`).
        skip_corrupt: skip unreadable, empty or truncated images (dangling
            links included) and non-finite angles, logging how many, instead
            of refusing.

    Returns:
        The frames, ``uint8`` ``(N, channels, H, W)``, in reader order.

    Raises:
        DflError: unknown format or channel count, a malformed source, a
            corrupt frame (unless ``skip_corrupt``), or no frames at all.
    """
    if fmt not in READERS:
        raise DflError(f"unknown data format {fmt!r} (expected one of {', '.join(READERS)})")
    if channels not in (1, 3):
        raise DflError(f"channels must be 1 (grayscale) or 3 (RGB), got {channels}")
    size = normalise_size(size)
    if min(size) < 1:
        raise DflError(f"input size must be positive, got {size}")
    source = Path(root)
    listing = READERS[fmt](source, skip_corrupt=skip_corrupt)

    key = frame_cache.cache_key(listing.source_files(), size, channels) if cache else ""
    hit = None
    if cache:
        hit = frame_cache.load(listing.cache_dir, key, num_listed=len(listing.angles), frame_shape=(channels, *size))
    # An entry made with skipped frames must not quietly stand in for a strict load.
    if hit is not None and (hit[1] is None or skip_corrupt):
        images, kept = hit
        logger.debug("loaded %d frames of %s from cache %s", len(images), source, key)
    else:
        if listing.embedded:  # pixels inside archives: no single frame can be unreadable
            images, failures = decode_embedded(listing.embedded, size, channels), []
        else:
            images, failures = _decode_all(listing.paths, size, channels)
        kept = None
        if failures:
            if not skip_corrupt:
                path, reason = failures[0]
                more = f" (and {len(failures) - 1} more)" if len(failures) > 1 else ""
                raise DflError(f"{path}: {reason}{more}")
            for path, reason in failures:
                logger.debug("skipping %s: %s", path, reason)
            bad = {path for path, _ in failures}
            kept = np.asarray([i for i, p in enumerate(listing.paths) if p not in bad], dtype=np.int64)
            images = images[kept]
        if cache:
            frame_cache.save(listing.cache_dir, key, images, kept)

    num_bad_images = 0 if kept is None else len(listing.paths) - len(kept)
    if listing.num_bad_labels or num_bad_images:
        logger.warning(
            "skipped %d corrupt frames in %s (%d unreadable images, %d non-finite angles)",
            listing.num_bad_labels + num_bad_images,
            source,
            num_bad_images,
            listing.num_bad_labels,
        )
    angles, groups = listing.angles, listing.groups
    if kept is not None:
        angles, groups = angles[kept], groups[kept]
    if len(angles) == 0:
        raise DflError(f"{source}: no frames")
    return Frames(images=images, angles=angles, groups=groups, group_names=listing.group_names, source=str(source))
