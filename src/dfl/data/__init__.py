"""Driving frames: readers, shared preprocessing, caching, partitions, synthetic data.

Every source ends up as :class:`Frames` (``uint8`` images at the model input
size, steering angles in radians, and the group each frame came from)::

    from dfl.data import load_frames, partition
    frames = load_frames("data/udacity/training", fmt="dronet", size=(200, 200))
    parts = partition(frames, num_silos=11, method="by_sequence")

Formats (``fmt``): ``"dronet"`` (:mod:`dfl.data.dronet`), ``"npz"``
(:mod:`dfl.data.npz`), ``"sim"`` (:mod:`dfl.data.sim`). Preprocessing is in
:mod:`dfl.data.preprocess`, the cache in :mod:`dfl.data.cache`, the synthetic
world in :mod:`dfl.data.synth`.
"""

from __future__ import annotations

from typing import Any

from dfl.data.frames import Frames
from dfl.data.loader import load_frames
from dfl.data.partition import partition

__all__ = ["Frames", "augment", "load_frames", "partition", "to_float"]


def __getattr__(name: str) -> Any:
    # The tensor helpers need torch, which takes seconds to import; readers and
    # the synth CLI do not, so torch is imported only when these are asked for.
    if name in ("augment", "to_float"):
        from dfl.data import transforms

        return getattr(transforms, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
