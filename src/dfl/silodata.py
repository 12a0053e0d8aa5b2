"""What data each silo reads: its own training frames, the test frames it scores on.

Two forms (``data.partition``):

- **one folder, split** (``by_sequence``, ``iid``, ``dirichlet``): every silo
  reads ``data.root/data.train`` (mapped from the decode cache) and keeps its
  share; all score on ``data.root/data.test``. An emulation shortcut for one
  machine.
- **local**: silo ``r``'s data is its own folder, ``data.silos[r]`` or
  ``data.root`` with ``{rank}`` / ``{name}`` filled in (``{name}`` is the
  topology's label of the silo). Everything under ``FOLDER/data.train`` is
  the silo's training data; ``FOLDER/data.test``, if present, its own test
  set. A silo process never opens another silo's folder. A test set that not
  every silo holds goes in ``eval.shared_test``, read only by the evaluator
  silo (``eval.evaluator``).

Anything that needs every silo's data (the constant baseline, the pooled test
RMSE in local mode) is computed from sums and counts the silos all-reduce,
never from frames (see ``dfl.silo``).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from dfl import config
from dfl.data import Frames, load_frames, partition
from dfl.errors import DflError


def is_local(cfg: config.Config) -> bool:
    return cfg.data.partition == "local"


def silo_folder(cfg: config.Config, rank: int, labels: list[str] | tuple[str, ...]) -> Path:
    """Silo ``rank``'s own data folder (local data)."""
    if cfg.data.silos is not None:
        if len(cfg.data.silos) != len(labels):
            raise DflError(f"data.silos lists {len(cfg.data.silos)} folders for {len(labels)} silos")
        return Path(cfg.data.silos[rank])
    try:
        return Path(cfg.data.root.format(rank=rank, name=labels[rank]))
    except (KeyError, IndexError, ValueError) as exc:
        raise DflError(f"data.root {cfg.data.root!r}: only {{rank}} and {{name}} can be filled in ({exc})") from None


def _load(cfg: config.Config, path: Path) -> Frames:
    fmt = "dronet" if cfg.data.format == "synth" else cfg.data.format
    return load_frames(path, fmt=fmt, size=(cfg.data.input_size, cfg.data.input_size), channels=cfg.data.channels)


def read_split(cfg: config.Config, split: str) -> Frames:
    """``data.root/split`` of the one-folder form."""
    return _load(cfg, Path(cfg.data.root) / split)


def prepare_data(cfg: config.Config, num_silos: int) -> None:
    """Make sure a one-folder data set (and its decode cache) exists; run on one rank before the others read.

    Local data is prepared by each silo for itself (nothing here opens a silo's folder).
    """
    if is_local(cfg):
        return
    if cfg.data.format == "synth":
        from dfl.data import synth

        synth.generate(Path(cfg.data.root), silos=cfg.data.synth_sequences or num_silos, frames=cfg.data.synth_frames,
                       size=cfg.data.input_size, seed=cfg.data.synth_seed, test_frames=cfg.data.synth_test_frames)
    read_split(cfg, cfg.data.train)
    read_split(cfg, cfg.data.test)
    if cfg.data.validation is not None:
        read_split(cfg, cfg.data.validation)


def silo_frames(cfg: config.Config, rank: int, num_silos: int,
                labels: list[str] | tuple[str, ...] | None = None) -> tuple[Frames, Frames | None, list | None]:
    """This silo's training frames; with one folder also the whole set (mapped) and every silo's indices.

    With local data only the silo's own folder is read, and the other two are ``None``.
    """
    if is_local(cfg):
        return _load(cfg, silo_folder(cfg, rank, labels or _labels(cfg)) / cfg.data.train), None, None
    train = read_split(cfg, cfg.data.train)
    parts = partition(train, num_silos, method=cfg.data.partition, seed=cfg.train.seed, alpha=cfg.data.alpha)
    return train.subset(parts[rank]), train, parts


def _labels(cfg: config.Config) -> tuple[str, ...]:
    from dfl import topology

    return topology.load(cfg.topology.name).labels


def _capped(cfg: config.Config, test: Frames) -> Frames:
    if cfg.eval.max_frames is not None and len(test) > cfg.eval.max_frames:
        test = test.subset(np.linspace(0, len(test) - 1, cfg.eval.max_frames).astype(np.int64))
    return test


def capped_test(cfg: config.Config) -> Frames | None:
    """The test set every silo may read, thinned evenly to ``eval.max_frames`` if that is set.

    One folder: ``data.root/data.test``. Local data: ``eval.shared_test``, or ``None`` without one.
    """
    if is_local(cfg):
        return None if cfg.eval.shared_test is None else _capped(cfg, _load(cfg, Path(cfg.eval.shared_test)))
    return _capped(cfg, read_split(cfg, cfg.data.test))


def validation_set(cfg: config.Config) -> Frames | None:
    """``data.root/data.validation``, capped like the test set, or None where the config names none."""
    return None if cfg.data.validation is None else _capped(cfg, read_split(cfg, cfg.data.validation))


def own_test(cfg: config.Config, rank: int, labels: list[str] | tuple[str, ...] | None = None) -> Frames | None:
    """Local data: the silo's own test set (``FOLDER/data.test``), capped, or ``None`` if it has none."""
    path = silo_folder(cfg, rank, labels or _labels(cfg)) / cfg.data.test
    return _capped(cfg, _load(cfg, path)) if path.exists() else None


def concat(frames: list[Frames]) -> Frames:
    """Frames of several sources as one set, each source's groups kept apart (for pooling in one process)."""
    names: list[str] = []
    groups = []
    for f in frames:
        groups.append(f.groups + len(names))
        names += [f"{Path(f.source).parent.name}/{g}" for g in f.group_names]
    return Frames(images=np.concatenate([f.images for f in frames]), angles=np.concatenate([f.angles for f in frames]),
                  groups=np.concatenate(groups), group_names=tuple(names), source=frames[0].source)


def load_split_for_silos(cfg: config.Config, num_silos: int) -> tuple[list[Frames], Frames, float]:
    """Every silo's training frames, the test set and the training mean (the one-process view).

    Local data, emulated in one process: each silo's folder, and the shared test set or else every silo's own
    test set pooled.
    """
    prepare_data(cfg, num_silos)
    if is_local(cfg):
        labels = _labels(cfg)
        parts = [silo_frames(cfg, r, num_silos, labels)[0] for r in range(num_silos)]
        test = capped_test(cfg)
        if test is None:
            tests = [t for r in range(num_silos) if (t := own_test(cfg, r, labels)) is not None]
            if not tests:
                raise DflError("no test set: no silo folder has a data.test folder and eval.shared_test is not set")
            test = concat(tests)
        return parts, test, float(np.mean(np.concatenate([p.angles for p in parts])))
    _, train, parts = silo_frames(cfg, 0, num_silos)
    return [train.subset(p) for p in parts], capped_test(cfg), float(np.mean(train.angles))


def pooled_train(cfg: config.Config, num_silos: int) -> Frames:
    """All training frames in one set (centralised learning pools them by definition)."""
    if is_local(cfg):
        labels = _labels(cfg)
        return concat([silo_frames(cfg, r, num_silos, labels)[0] for r in range(num_silos)])
    return read_split(cfg, cfg.data.train)


def preflight(cfg: config.Config, num_silos: int) -> None:
    """Check what every silo would refuse, in one process, before any silo starts (``dfl run`` calls it).

    The data's labels are listed (not decoded): a missing folder, a malformed
    label file or a missing image is one line here rather than N failed processes.
    With local data this reads every silo's labels, which only a launcher on a
    machine holding them all can do; a real multi-host federation skips it.

    Raises:
        DflError: naming the key, file or silo.
    """
    from dfl.data.loader import READERS

    lam = cfg.eval.silos
    if lam is not None and any(not 0 <= s < num_silos for s in lam):
        raise DflError(f"eval.silos lists {lam}; silos are 0..{num_silos - 1}")
    if cfg.output.tensorboard:
        from dfl import tensorboard

        tensorboard.require()  # the optional package, before N processes find it missing
    if cfg.eval.evaluator >= num_silos:
        raise DflError(f"eval.evaluator is silo {cfg.eval.evaluator}; silos are 0..{num_silos - 1}")
    fmt = cfg.data.format
    if is_local(cfg):
        labels = _labels(cfg)
        tests = 0
        for rank in range(num_silos):
            folder = silo_folder(cfg, rank, labels)
            if not (folder / cfg.data.train).exists():
                raise DflError(f"silo {rank} ({labels[rank]}): {folder / cfg.data.train} does not exist")
            READERS[fmt](folder / cfg.data.train)
            if (folder / cfg.data.test).exists():
                READERS[fmt](folder / cfg.data.test)
                tests += 1
        if cfg.eval.shared_test is not None:
            READERS[fmt](Path(cfg.eval.shared_test))
        elif tests == 0:
            raise DflError(f"no test set: no silo folder has a {cfg.data.test}/ folder and eval.shared_test is not set")
        return
    root = Path(cfg.data.root)
    if root.exists() and not root.is_dir():
        raise DflError(f"data.root {root} is a file; it must be the folder holding {cfg.data.train}/ and "
                       f"{cfg.data.test}/")
    if cfg.data.format == "synth":
        return  # generated on first use
    splits = [("data.train", cfg.data.train), ("data.test", cfg.data.test)]
    if cfg.data.validation is not None:
        splits.append(("data.validation", cfg.data.validation))
    for key, split in splits:
        path = root / split
        if not path.exists():
            raise DflError(f"{key}: {path} does not exist (data.root {root})")
        READERS[fmt](path)
