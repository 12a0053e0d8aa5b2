"""On-disk cache of decoded, preprocessed frames, kept beside the data.

Decoding JPEGs costs far more than reading the same pixels back from one
``uint8`` array, so :func:`dfl.data.load_frames` stores its result as
``<data root>/.dfl-cache/<key>.npy``. The key hashes the input size, the
channel count and every listed file's path, size and modification time, so
editing, adding or removing an image gives a new key (stale entries are just
never read again); a file that cannot be stat-ed, such as a dangling link, is
keyed as missing and left to the decode to report. An entry whose shape does
not fit the listing is ignored like a damaged one. Files are written to a temporary name and moved into place
with ``os.replace``, so a reader sees a complete file or none. When some
frames were skipped as corrupt, the indices of the kept ones go to
``<key>.kept.npy``, written before the images file that marks the entry
complete.

A read-only data folder is not an error: the cache is then skipped, with a
debug log only.
"""

from __future__ import annotations

import hashlib
import logging
import os
import tempfile
from pathlib import Path

import numpy as np

logger = logging.getLogger(__name__)

CACHE_DIR = ".dfl-cache"
# Bump when preprocessing changes, so old entries stop matching.
FORMAT_VERSION = 1


def cache_key(paths: list[Path], size: tuple[int, int], channels: int) -> str:
    """Hash everything the decoded frames depend on into a file-name-safe key."""
    digest = hashlib.sha256(f"v{FORMAT_VERSION} size={size} channels={channels}\n".encode())
    for path in paths:
        digest.update(f"{os.path.abspath(path)}\0{_file_state(path)}\n".encode())
    return digest.hexdigest()[:32]


def _file_state(path: Path) -> str:
    """Size and modification time of ``path``, or why it has none.

    Keying runs before the decode that names bad files, so a file that cannot
    be stat-ed (a dangling symbolic link, one deleted since listing) must not
    raise here: it is keyed as missing, and the decode reports or skips it.
    """
    try:
        stat = path.stat()
    except OSError as exc:
        return f"unreadable:{exc.errno}"
    return f"{stat.st_size}\0{stat.st_mtime_ns}"


def load(
    cache_dir: Path, key: str, *, num_listed: int, frame_shape: tuple[int, ...]
) -> tuple[np.ndarray, np.ndarray | None] | None:
    """Return ``(images, kept indices or None)`` for ``key``, or ``None`` on a miss.

    ``num_listed`` frames of ``frame_shape`` (C, H, W) are expected; an entry
    that does not fit them counts as a miss.
    """
    images_file = cache_dir / CACHE_DIR / f"{key}.npy"
    if not images_file.is_file():
        return None
    try:
        # Mapped, not read: a silo that keeps 1/N of the frames copies only its share.
        images = np.load(images_file, allow_pickle=False, mmap_mode="r")
        kept_file = images_file.with_suffix(".kept.npy")
        kept = np.load(kept_file, allow_pickle=False) if kept_file.is_file() else None
    except (OSError, ValueError) as exc:
        # A damaged entry is only a lost speed-up: decode again and overwrite it.
        logger.debug("ignoring unreadable cache entry %s: %s", images_file, exc)
        return None
    if not _fits(images, kept, num_listed, frame_shape):
        # Same key, wrong contents: hand-edited or written by other code. Decode again.
        logger.debug("ignoring cache entry %s of shape %s: it does not fit the listing", images_file, images.shape)
        return None
    return images, kept


def _fits(images: np.ndarray, kept: np.ndarray | None, num_listed: int, frame_shape: tuple[int, ...]) -> bool:
    """Whether a cache entry can stand for ``num_listed`` frames of ``frame_shape``."""
    if images.dtype != np.uint8 or images.shape[1:] != tuple(frame_shape):
        return False
    if kept is None:
        return len(images) == num_listed
    return (
        kept.ndim == 1
        and kept.dtype.kind in "iu"
        and len(kept) == len(images)
        and bool(np.all(np.diff(kept) > 0))
        and (len(kept) == 0 or (kept[0] >= 0 and kept[-1] < num_listed))
    )


def _write_atomic(target: Path, array: np.ndarray) -> None:
    fd, tmp = tempfile.mkstemp(dir=target.parent, prefix=f".{target.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as handle:
            np.save(handle, array, allow_pickle=False)
        os.replace(tmp, target)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def save(cache_dir: Path, key: str, images: np.ndarray, kept: np.ndarray | None) -> bool:
    """Store a cache entry; return whether it was written (``False`` if the folder is read-only)."""
    folder = cache_dir / CACHE_DIR
    try:
        folder.mkdir(exist_ok=True)
        if kept is not None:
            _write_atomic(folder / f"{key}.kept.npy", kept)
        _write_atomic(folder / f"{key}.npy", images)
    except OSError as exc:
        logger.debug("not caching frames in %s: %s", folder, exc)
        return False
    return True
