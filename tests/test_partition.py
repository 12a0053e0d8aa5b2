"""Partitions of frames among silos: coverage, disjointness, determinism, each method's shape."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dfl.data import Frames, partition
from dfl.errors import DflError

METHODS = ("by_sequence", "iid", "dirichlet")


def make_frames(groups: list[int], angles: list[float] | None = None) -> Frames:
    n = len(groups)
    if angles is None:
        angles = np.linspace(-0.5, 0.5, n)
    return Frames(
        images=np.zeros((n, 1, 2, 2), np.uint8),
        angles=np.asarray(angles, np.float32),
        groups=np.asarray(groups, np.int64),
        group_names=tuple(f"g{i}" for i in range(max(groups) + 1)),
        source="memory",
    )


def assert_disjoint_cover(parts: list[np.ndarray], n: int) -> None:
    everything = np.concatenate(parts)
    assert len(everything) == n
    np.testing.assert_array_equal(np.sort(everything), np.arange(n))
    for part in parts:
        assert part.dtype == np.int64 and len(part) > 0
        assert np.all(np.diff(part) > 0)


@st.composite
def labelled(draw: st.DrawFn) -> tuple[np.ndarray, np.ndarray, int]:
    num_silos = draw(st.integers(1, 6))
    num_groups = draw(st.integers(num_silos, 10))
    sizes = draw(st.lists(st.integers(1, 30), min_size=num_groups, max_size=num_groups))
    groups = np.repeat(np.arange(num_groups), sizes)
    seed = draw(st.integers(0, 2**32 - 1))
    angles = np.random.default_rng(seed).normal(0.0, 0.2, len(groups)).astype(np.float32)
    return angles, groups, num_silos


@settings(max_examples=60, deadline=None)
@given(data=labelled(), method=st.sampled_from(METHODS), seed=st.integers(0, 1000))
def test_every_method_is_a_deterministic_disjoint_cover(data, method: str, seed: int) -> None:
    angles, groups, num_silos = data
    try:
        parts = partition((angles, groups), num_silos, method=method, seed=seed, alpha=5.0)
    except DflError as exc:
        # Only a Dirichlet draw may starve a silo of these small sets, and it must say which.
        assert method == "dirichlet" and "silo" in str(exc)
        return
    assert len(parts) == num_silos
    assert_disjoint_cover(parts, len(angles))
    again = partition((angles, groups), num_silos, method=method, seed=seed, alpha=5.0)
    for a, b in zip(parts, again):
        np.testing.assert_array_equal(a, b)


@settings(max_examples=60, deadline=None)
@given(data=labelled(), seed=st.integers(0, 1000))
def test_by_sequence_keeps_groups_whole(data, seed: int) -> None:
    angles, groups, num_silos = data
    parts = partition((angles, groups), num_silos, method="by_sequence", seed=seed)
    owners = {}
    for silo, part in enumerate(parts):
        for g in np.unique(groups[part]):
            assert g not in owners, "a group was split across silos"
            owners[g] = silo
    assert len(owners) == len(np.unique(groups))


def test_by_sequence_with_one_group_per_silo_is_in_order() -> None:
    groups = [2, 2, 0, 1, 1, 1, 0]
    parts = partition(make_frames(groups), 3, method="by_sequence", seed=123)
    np.testing.assert_array_equal(parts[0], [2, 6])
    np.testing.assert_array_equal(parts[1], [3, 4, 5])
    np.testing.assert_array_equal(parts[2], [0, 1])


def test_by_sequence_with_too_few_groups_is_refused() -> None:
    with pytest.raises(DflError, match="2 sequences cannot fill 3 silos"):
        partition(make_frames([0, 0, 1]), 3, method="by_sequence")


def test_by_sequence_with_more_groups_depends_on_the_seed() -> None:
    frames = make_frames(list(np.repeat(np.arange(12), 5)))
    layouts = {tuple(len(p) for p in partition(frames, 4, seed=s)) for s in range(10)}
    assert len(layouts) > 1


def test_iid_sizes_differ_by_at_most_one() -> None:
    parts = partition(make_frames([0] * 103), 10, method="iid", seed=4)
    sizes = [len(p) for p in parts]
    assert max(sizes) - min(sizes) <= 1 and sum(sizes) == 103


def test_dirichlet_alpha_controls_label_skew() -> None:
    rng = np.random.default_rng(0)
    angles = rng.uniform(-0.5, 0.5, 5000)

    def spread(alpha: float) -> float:
        parts = partition((angles, None), 5, method="dirichlet", alpha=alpha, seed=1)
        return float(np.std([angles[p].mean() for p in parts]))

    assert spread(0.1) > 3 * spread(100.0)
    parts = partition((angles, None), 5, method="dirichlet", alpha=100.0, seed=1)
    assert all(900 < len(p) < 1100 for p in parts)


def test_empty_silo_is_refused_naming_it() -> None:
    with pytest.raises(DflError, match=r"silo 3 gets no frames"):
        partition(make_frames([0, 0, 0]), 4, method="iid")


def test_unknown_method_is_named() -> None:
    with pytest.raises(DflError, match="'random_walk'"):
        partition(make_frames([0, 1]), 2, method="random_walk")
