"""Split one data set's frames among silos.

Three methods, looked up by name:

- ``"by_sequence"``: whole groups (recordings, sequences, archives) go to
  silos, the paper's non-IID split: silos then differ in scenery, weather and
  steering. With exactly ``num_silos`` groups, group ``i`` goes to silo ``i``;
  with more, a seeded random assignment that gives every silo at least one.
- ``"iid"``: a seeded shuffle cut into near-equal parts.
- ``"dirichlet"``: label skew. Angles are put in ``num_bins`` equal-width
  bins; each bin's frames are shared among silos in proportions drawn from a
  symmetric Dirichlet with concentration ``alpha`` (small ``alpha``: each
  silo sees a few steering ranges; large: close to IID).

Every method is deterministic from ``seed`` and returns disjoint, sorted index
arrays that together cover all frames.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from dfl.data.frames import Frames
from dfl.errors import DflError

LabelsAndGroups = tuple[np.ndarray, np.ndarray | None]


def _by_sequence(angles: np.ndarray, groups: np.ndarray | None, num_silos: int, rng: np.random.Generator,
                 alpha: float, num_bins: int) -> list[np.ndarray]:
    if groups is None:
        raise DflError("partition method 'by_sequence' needs the frames' groups")
    names = np.unique(groups)
    if len(names) < num_silos:
        raise DflError(f"{len(names)} sequences cannot fill {num_silos} silos with method 'by_sequence'")
    if len(names) == num_silos:
        owner = np.arange(num_silos)
    else:
        # The first num_silos groups of a shuffle seed the silos so none is empty;
        # the rest land anywhere.
        order = rng.permutation(len(names))
        owner = np.empty(len(names), dtype=np.int64)
        owner[order[:num_silos]] = np.arange(num_silos)
        owner[order[num_silos:]] = rng.integers(0, num_silos, size=len(names) - num_silos)
    silo_of_frame = owner[np.searchsorted(names, groups)]
    return [np.flatnonzero(silo_of_frame == silo) for silo in range(num_silos)]


def _iid(angles: np.ndarray, groups: np.ndarray | None, num_silos: int, rng: np.random.Generator,
         alpha: float, num_bins: int) -> list[np.ndarray]:
    return [np.sort(part) for part in np.array_split(rng.permutation(len(angles)), num_silos)]


def _dirichlet(angles: np.ndarray, groups: np.ndarray | None, num_silos: int, rng: np.random.Generator,
               alpha: float, num_bins: int) -> list[np.ndarray]:
    if alpha <= 0:
        raise DflError(f"dirichlet concentration alpha must be > 0, got {alpha}")
    if num_bins < 1:
        raise DflError(f"num_bins must be >= 1, got {num_bins}")
    edges = np.histogram_bin_edges(angles, bins=num_bins)
    # Interior edges only, so the largest angle falls in the last bin rather than past it.
    bins = np.digitize(angles, edges[1:-1])
    parts: list[list[np.ndarray]] = [[] for _ in range(num_silos)]
    for b in range(num_bins):
        members = rng.permutation(np.flatnonzero(bins == b))
        shares = rng.dirichlet(np.full(num_silos, alpha))
        cuts = np.round(np.cumsum(shares)[:-1] * len(members)).astype(np.int64)
        for silo, chunk in enumerate(np.split(members, cuts)):
            parts[silo].append(chunk)
    return [np.sort(np.concatenate(chunks)) for chunks in parts]


METHODS: dict[str, Callable[..., list[np.ndarray]]] = {
    "by_sequence": _by_sequence,
    "iid": _iid,
    "dirichlet": _dirichlet,
}


def partition(
    frames_or_labels_and_groups: Frames | LabelsAndGroups,
    num_silos: int,
    method: str = "by_sequence",
    seed: int = 0,
    alpha: float = 0.5,
    num_bins: int = 10,
) -> list[np.ndarray]:
    """Assign every frame to exactly one of ``num_silos`` silos.

    Args:
        frames_or_labels_and_groups: :class:`Frames`, or ``(angles, groups)``
            arrays (``groups`` may be ``None`` except for ``"by_sequence"``).
        num_silos: how many silos to fill.
        method: ``"by_sequence"``, ``"iid"`` or ``"dirichlet"``.
        seed: the only source of randomness.
        alpha: Dirichlet concentration (``"dirichlet"`` only).
        num_bins: number of steering bins (``"dirichlet"`` only).

    Returns:
        One sorted ``int64`` index array per silo, in silo order.

    Raises:
        DflError: unknown method, too few sequences or frames, or a silo left empty.
    """
    if isinstance(frames_or_labels_and_groups, Frames):
        angles, groups = frames_or_labels_and_groups.angles, frames_or_labels_and_groups.groups
    else:
        angles, groups = frames_or_labels_and_groups
    angles = np.asarray(angles).reshape(-1)
    if groups is not None:
        groups = np.asarray(groups).reshape(-1)
        assert groups.shape == angles.shape, (groups.shape, angles.shape)
    if method not in METHODS:
        raise DflError(f"unknown partition method {method!r} (expected one of {', '.join(METHODS)})")
    if num_silos < 1:
        raise DflError(f"num_silos must be >= 1, got {num_silos}")
    rng = np.random.default_rng(seed)
    parts = METHODS[method](angles, groups, num_silos, rng, alpha, num_bins)
    for silo, part in enumerate(parts):
        if len(part) == 0:
            raise DflError(
                f"silo {silo} gets no frames with method {method!r} "
                f"({len(angles)} frames for {num_silos} silos)"
            )
    return [part.astype(np.int64, copy=False) for part in parts]
