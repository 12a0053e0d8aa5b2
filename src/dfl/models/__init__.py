"""Steering-angle models, looked up by name, and the checkpoint file convention.

``build("dronet" | "fadnet", (C, H, W))`` returns a fresh model that maps a
``(B, C, H, W)`` float batch to ``(B, 1)`` steering angles in radians. Nothing
here imports ``torch.distributed``: models are plain modules and the training
loop decides how their parameters travel.

Checkpoints are ``torch.save`` files holding one dict::

    {"model": "fadnet", "norm": "batch", "input_shape": [1, 200, 200], "num_parameters": 314790,
     "state_dict": {...}, **extra}

written by :func:`save_model` (atomically: a temp file in the same folder, then
``os.replace``, so a reader never sees half a file) and read back by
:func:`load_model`, which rebuilds the model from the stored name and shape
and refuses files that are missing, damaged or do not fit. ``extra`` holds
run metadata (round, silo, metrics) and must be made of tensors, numbers,
strings, lists and dicts, the types ``torch.load(weights_only=True)`` accepts.
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import torch
from torch import nn

from dfl.errors import DflError
from dfl.models.blocks import NORMS, is_local_parameter
from dfl.models.dronet import DroNet
from dfl.models.fadnet import FADNet

_REGISTRY: dict[str, Callable[[tuple[int, int, int]], nn.Module]] = {
    "dronet": DroNet,
    "fadnet": FADNet,
}

#: Model names accepted by :func:`build`.
MODELS: tuple[str, ...] = tuple(_REGISTRY)

#: Keys every checkpoint holds; ``extra`` may not reuse them.
CHECKPOINT_KEYS = ("model", "input_shape", "num_parameters", "state_dict")
# ``norm`` is written too, but files from before it existed lack it and mean ``batch``.


def build(name: str, input_shape: tuple[int, int, int], norm: str = "batch") -> nn.Module:
    """Build a freshly initialised model.

    Args:
        name: One of :data:`MODELS`.
        input_shape: ``(channels, height, width)`` of the input frames; the
            flattened feature size of the head follows from it.
        norm: One of :data:`NORMS`: ``batch`` (BatchNorm), ``group``
            (GroupNorm) or ``local`` (BatchNorm whose statistics and affine
            parameters stay on each silo). All three have the same parameters.

    Returns:
        The model, in training mode.

    Raises:
        DflError: For an unknown name or an unusable input shape.
    """
    if name not in _REGISTRY:
        raise DflError(f"unknown model {name!r}; choose from {', '.join(MODELS)}")
    shape = tuple(input_shape)
    if len(shape) != 3 or not all(isinstance(n, int) and n > 0 for n in shape):
        raise DflError(f"input shape must be three positive integers C,H,W, got {list(shape)}")
    if norm not in NORMS:
        raise DflError(f"unknown normalisation {norm!r}; choose from {', '.join(NORMS)}")
    return _REGISTRY[name](shape, norm=norm)


def count_parameters(model: nn.Module) -> int:
    """Number of trainable scalars in ``model`` (BatchNorm affine included)."""
    return sum(p.numel() for p in model.parameters() if p.requires_grad)


def message_bits(model: str, input_size: int, channels: int = 1, *, encoding: str = "none") -> float:
    """Bits of one DPASGD message for ``model`` at ``input_size``: its parameters plus header, as
    ``encoding`` (:data:`dfl.compress.ENCODINGS`) puts them on the wire."""
    from dfl.compress import wire_nbytes

    return 8.0 * wire_nbytes(count_parameters(build(model, (channels, input_size, input_size))), encoding)


def parse_input_shape(text: str) -> tuple[int, int, int]:
    """Parse ``"C,H,W"`` (as given on command lines) into a shape tuple.

    Raises:
        DflError: If the text is not three positive integers.
    """
    try:
        shape = tuple(int(part) for part in text.split(","))
    except ValueError:
        shape = ()
    if len(shape) != 3 or min(shape) <= 0:
        raise DflError(f"input shape must look like C,H,W (e.g. 1,200,200), got {text!r}")
    return shape  # type: ignore[return-value]


def _umask() -> int:
    """The process umask (reading it means setting it, so set it straight back)."""
    mask = os.umask(0)
    os.umask(mask)
    return mask


def write_atomically(path: str | os.PathLike[str], write: Callable[[Path], None]) -> None:
    """Create ``path`` via ``write(tmp)`` on a temp file, then rename it into place.

    The temp file sits in the destination folder so ``os.replace`` is a rename
    on one file system: readers see the old file or the new one, never a
    partial write. On failure the temp file is removed and the error re-raised.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp_name = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    os.close(fd)
    tmp = Path(tmp_name)
    try:
        write(tmp)
        # mkstemp makes the file owner-only; give it the mode open() would.
        os.chmod(tmp, 0o666 & ~_umask())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def save_model(
    path: str | os.PathLike[str],
    model: nn.Module,
    *,
    name: str,
    input_shape: tuple[int, int, int],
    extra: Mapping[str, Any] | None = None,
) -> None:
    """Write ``model`` as a checkpoint that :func:`load_model` can rebuild.

    Args:
        path: Destination file; its folder is created if needed.
        model: The model to save; tensors are copied to the CPU.
        name: The name it was built under (one of :data:`MODELS`).
        input_shape: The ``(C, H, W)`` it was built for.
        extra: More top-level entries (e.g. ``{"round": 120}``), limited to
            types that ``torch.load(weights_only=True)`` reads back.

    Raises:
        ValueError: If ``extra`` reuses one of :data:`CHECKPOINT_KEYS`.
    """
    extra = dict(extra or {})
    clash = sorted(set(extra) & set(CHECKPOINT_KEYS))
    if clash:
        raise ValueError(f"extra checkpoint keys clash with reserved ones: {clash}")
    checkpoint = {
        "model": name,
        "norm": getattr(model, "norm", "batch"),
        "input_shape": [int(n) for n in input_shape],
        "num_parameters": count_parameters(model),
        "state_dict": {k: v.detach().cpu() for k, v in model.state_dict().items()},
        **extra,
    }
    write_atomically(path, lambda tmp: torch.save(checkpoint, tmp))


def read_checkpoint(path: str | os.PathLike[str]) -> dict[str, Any]:
    """Read a checkpoint (or any ``torch.save`` dict) without building a model.

    Raises:
        DflError: Naming the file if it is missing, truncated or not a dict.
    """
    path = Path(path)
    if not path.is_file():
        raise DflError(f"checkpoint {path} does not exist")
    try:
        data = torch.load(path, map_location="cpu", weights_only=True)
    # torch.load reports damage through many types (RuntimeError from the zip
    # reader, EOFError, UnpicklingError, ...); all mean the same to the user.
    except Exception as exc:
        first_line = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise DflError(f"checkpoint {path} is truncated or unreadable: {first_line}") from exc
    if not isinstance(data, dict):
        raise DflError(f"checkpoint {path} holds a {type(data).__name__}, not a dict")
    return data


def model_from_checkpoint(
    path: str | os.PathLike[str], checkpoint: Mapping[str, Any]
) -> tuple[nn.Module, dict[str, Any]]:
    """Rebuild the model described by an already read checkpoint dict.

    Args:
        path: Where ``checkpoint`` came from, for error messages.
        checkpoint: A dict in the layout :func:`save_model` writes.

    Returns:
        ``(model, meta)``: the model with its weights loaded, in eval mode, and
        every checkpoint entry except ``state_dict``.

    Raises:
        DflError: Naming the file if keys are missing, the name or shape is
            invalid, or the weights do not fit the rebuilt model.
    """
    missing = [k for k in CHECKPOINT_KEYS if k not in checkpoint]
    if missing:
        raise DflError(f"checkpoint {path} is not a dfl model checkpoint (missing {', '.join(missing)})")
    try:
        model = build(checkpoint["model"], tuple(checkpoint["input_shape"]), checkpoint.get("norm", "batch"))
    except DflError as exc:
        raise DflError(f"checkpoint {path}: {exc}") from exc
    stored, expected = checkpoint["num_parameters"], count_parameters(model)
    if stored != expected:
        raise DflError(
            f"checkpoint {path} stores {stored} parameters but {checkpoint['model']} at "
            f"{list(checkpoint['input_shape'])} has {expected}"
        )
    try:
        model.load_state_dict(checkpoint["state_dict"])
    except RuntimeError as exc:
        raise DflError(
            f"checkpoint {path} does not fit {checkpoint['model']}: {str(exc).splitlines()[0]}"
        ) from exc
    meta = {"norm": "batch", **{k: v for k, v in checkpoint.items() if k != "state_dict"}}
    return model.eval(), meta


def load_model(path: str | os.PathLike[str]) -> tuple[nn.Module, dict[str, Any]]:
    """Rebuild a model from a :func:`save_model` checkpoint.

    The model comes back in eval mode, ready for evaluation or export; call
    ``.train()`` to resume training.

    Returns:
        ``(model, meta)`` where ``meta`` is the checkpoint without its
        ``state_dict`` (``model``, ``input_shape``, ``num_parameters`` and
        any extras).

    Raises:
        DflError: Naming the file if it is missing, truncated or unreadable,
            or does not match the model it names.
    """
    return model_from_checkpoint(path, read_checkpoint(path))


__all__ = [
    "CHECKPOINT_KEYS",
    "MODELS",
    "NORMS",
    "DroNet",
    "FADNet",
    "build",
    "count_parameters",
    "is_local_parameter",
    "load_model",
    "model_from_checkpoint",
    "parse_input_shape",
    "read_checkpoint",
    "save_model",
    "write_atomically",
]
