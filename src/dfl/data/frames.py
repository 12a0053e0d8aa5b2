"""The two records every data source passes through: a listing, then frames.

A reader (``dronet``, ``npz``, ``sim``) only parses labels and finds image
files; it returns a :class:`Listing`. The loader decodes and preprocesses the
listed files (or takes them from the cache) and returns :class:`Frames`, the
one in-memory form the rest of the project trains on.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np


@dataclass(frozen=True)
class Frames:
    """Preprocessed camera frames with steering labels.

    Attributes:
        images: ``uint8`` array ``(N, C, H, W)`` at the model input size; scale
            with :func:`dfl.data.to_float` at batch time.
        angles: ``float32`` array ``(N,)``, steering angle in radians.
        groups: ``int64`` array ``(N,)``, index into ``group_names`` of the
            experiment, sequence or archive each frame came from.
        group_names: name of each group, in index order.
        source: the root the frames were read from.
    """

    images: np.ndarray
    angles: np.ndarray
    groups: np.ndarray
    group_names: tuple[str, ...]
    source: str

    def __post_init__(self) -> None:
        assert self.images.dtype == np.uint8 and self.images.ndim == 4, self.images.shape
        assert self.angles.dtype == np.float32 and self.angles.shape == (len(self.images),)
        assert self.groups.dtype == np.int64 and self.groups.shape == (len(self.images),)

    def __len__(self) -> int:
        return len(self.angles)

    def subset(self, idx: np.ndarray | list[int] | slice) -> Frames:
        """Return the frames at ``idx`` (index array, boolean mask or slice).

        Group names are kept whole so group indices stay comparable across
        subsets of the same source.
        """
        if not isinstance(idx, slice):
            idx = np.asarray(idx)
            if idx.dtype != bool:
                idx = idx.astype(np.int64, copy=False)
        return Frames(
            images=self.images[idx],
            angles=self.angles[idx],
            groups=self.groups[idx],
            group_names=self.group_names,
            source=self.source,
        )


@dataclass(frozen=True)
class EmbeddedFrames:
    """Frames stored as an array inside an archive rather than as image files.

    Attributes:
        archive: the ``.npz`` file holding the array.
        key: the array's name in the archive.
        rows: the archive rows to read, ascending (all of them unless some
            were dropped for a non-finite label).
    """

    archive: Path
    key: str
    rows: np.ndarray


@dataclass(frozen=True)
class Listing:
    """What a reader found: image files (or archived frames) and their labels, not yet decoded.

    Attributes:
        paths: one image file per frame, in label order; empty when the
            frames come from ``embedded`` arrays instead.
        angles: ``float32`` steering angles in radians, one per path.
        groups: ``int64`` group index per path.
        group_names: name of each group.
        cache_dir: the folder the decoded frames may be cached beside.
        num_bad_labels: frames already dropped for a non-finite angle (only
            non-zero when the reader was asked to skip corrupt frames).
        embedded: the archived frame arrays, in label order, when the source
            stores pixels rather than file names (never both).
    """

    paths: list[Path]
    angles: np.ndarray
    groups: np.ndarray
    group_names: tuple[str, ...]
    cache_dir: Path
    num_bad_labels: int = 0
    embedded: tuple[EmbeddedFrames, ...] = ()

    def __post_init__(self) -> None:
        assert not (self.paths and self.embedded)
        num_frames = len(self.paths) + sum(len(e.rows) for e in self.embedded)
        assert num_frames == len(self.angles) == len(self.groups)

    def source_files(self) -> list[Path]:
        """The files the decoded frames depend on (what the cache key hashes)."""
        return [e.archive for e in self.embedded] if self.embedded else self.paths
