"""Export a trained checkpoint to ONNX or TorchScript for deployment.

Run::

    python -m dfl.export --checkpoint runs/gaia/model.pt --format onnx --out fadnet.onnx
    python -m dfl.export --checkpoint weights.pt --format torchscript --out dronet.ts \\
        --model dronet --input-shape 1,200,200

The checkpoint is normally one written by :func:`dfl.models.save_model`, which
records the model name and input shape; ``--model`` and ``--input-shape`` are
then only checked against it. A bare ``state_dict`` file needs both.

Both formats take a ``(B, C, H, W)`` float32 batch with a free batch size and
return ``(B, 1)`` steering angles, with the model in eval mode (dropout off,
BatchNorm on its running statistics). ONNX uses the ``torch.export``-based
exporter (the default since PyTorch 2.9; the TorchScript-based one is
deprecated) with the weights embedded in the one file; its input is named
``image`` and its output ``steering``. TorchScript uses ``torch.jit.script``
(deprecated upstream in favour of ``torch.export``, but still what C++ and
mobile runtimes load without Python). Output files are written atomically.
"""

from __future__ import annotations

import argparse
import logging
import os
import warnings
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import torch
from torch import nn

from dfl.errors import DflError, run_cli
from dfl.models import (
    CHECKPOINT_KEYS,
    MODELS,
    build,
    model_from_checkpoint,
    parse_input_shape,
    read_checkpoint,
    write_atomically,
)

FORMATS = ("onnx", "torchscript")
ONNX_INPUT = "image"
ONNX_OUTPUT = "steering"


def to_torchscript(model: nn.Module) -> torch.jit.ScriptModule:
    """Script ``model`` in eval mode (the caller's module keeps its mode)."""
    was_training = model.training
    try:
        return torch.jit.script(model.eval())
    finally:
        model.train(was_training)


def to_onnx_bytes(model: nn.Module, input_shape: tuple[int, int, int]) -> bytes:
    """Serialise ``model`` (eval mode) as a self-contained ONNX model.

    Args:
        model: A model from :func:`dfl.models.build`.
        input_shape: The ``(C, H, W)`` it was built for; the batch dimension
            is exported as dynamic.

    Returns:
        The ONNX protobuf with the weights embedded, ready to write to a file
        or hand to ``onnxruntime.InferenceSession``.
    """
    was_training = model.training
    model.eval()
    try:
        example = torch.zeros(2, *input_shape)
        program = torch.onnx.export(
            model,
            (example,),
            dynamo=True,
            verbose=False,
            input_names=[ONNX_INPUT],
            output_names=[ONNX_OUTPUT],
            dynamic_shapes=({0: torch.export.Dim("batch")},),
        )
    finally:
        model.train(was_training)
    # Serialise the proto ourselves: program.save() would spill the weights
    # into a side file named after the (temporary) output path.
    return program.model_proto.SerializeToString()


def export_model(
    model: nn.Module, input_shape: tuple[int, int, int], fmt: str, out: str | os.PathLike[str]
) -> None:
    """Write ``model`` to ``out`` in format ``fmt`` ("onnx" or "torchscript").

    Raises:
        DflError: For an unknown format.
    """
    if fmt == "onnx":
        data = to_onnx_bytes(model, input_shape)
        write_atomically(out, lambda tmp: tmp.write_bytes(data))
    elif fmt == "torchscript":
        scripted = to_torchscript(model)
        write_atomically(out, lambda tmp: torch.jit.save(scripted, str(tmp)))
    else:
        raise DflError(f"unknown export format {fmt!r}; choose from {', '.join(FORMATS)}")


def _resolve(
    path: Path, checkpoint: Mapping[str, Any], name: str | None, shape: tuple[int, int, int] | None
) -> tuple[nn.Module, str, tuple[int, int, int]]:
    """Turn a checkpoint plus optional ``--model``/``--input-shape`` into a model."""
    if all(k in checkpoint for k in CHECKPOINT_KEYS):
        model, meta = model_from_checkpoint(path, checkpoint)
        stored_shape = tuple(meta["input_shape"])
        if name is not None and name != meta["model"]:
            raise DflError(f"checkpoint {path} holds {meta['model']!r}, not --model {name!r}")
        if shape is not None and shape != stored_shape:
            raise DflError(
                f"checkpoint {path} was built for input shape {list(stored_shape)}, "
                f"not --input-shape {list(shape)}"
            )
        return model, meta["model"], stored_shape  # type: ignore[return-value]
    if not all(isinstance(v, torch.Tensor) for v in checkpoint.values()):
        raise DflError(f"checkpoint {path} is neither a dfl checkpoint nor a state_dict")
    if name is None or shape is None:
        raise DflError(f"checkpoint {path} is a bare state_dict; pass --model and --input-shape")
    model = build(name, shape)
    try:
        model.load_state_dict(checkpoint)
    except RuntimeError as exc:
        raise DflError(f"checkpoint {path} does not fit {name}: {str(exc).splitlines()[0]}") from exc
    return model.eval(), name, shape


def _shape_arg(text: str) -> tuple[int, int, int]:
    """argparse type for ``--input-shape``; argparse prints the message itself."""
    try:
        return parse_input_shape(text)
    except DflError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from exc


def main(argv: list[str] | None = None) -> int:
    """Command-line entry point; see the module docstring."""
    parser = argparse.ArgumentParser(
        prog="python -m dfl.export", description=__doc__.splitlines()[0],
        epilog="examples:\n"
               "  python -m dfl.export --checkpoint runs/demo/model.pt --format onnx --out fadnet.onnx\n"
               "  python -m dfl.export --checkpoint runs/demo/model.pt --format torchscript --out fadnet.pt",
        formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--checkpoint", required=True, type=Path,
                        help="checkpoint file (.pt): one written by dfl (model.pt of a run) or a bare state_dict")
    parser.add_argument("--format", required=True, choices=FORMATS, help="output format")
    parser.add_argument("--out", required=True, type=Path, help="output file, written atomically")
    parser.add_argument("--model", choices=MODELS,
                        help="model name (needed for a bare state_dict; otherwise checked against the checkpoint)")
    parser.add_argument("--input-shape", type=_shape_arg,
                        help="C,H,W, e.g. 1,200,200 (needed for a bare state_dict; otherwise checked against the "
                             "checkpoint)")
    args = parser.parse_args(argv)

    checkpoint = read_checkpoint(args.checkpoint)
    model, name, shape = _resolve(args.checkpoint, checkpoint, args.model, args.input_shape)
    # The ONNX exporter logs one warning per torchvision op it cannot register
    # and torch internals raise a FutureWarning; neither concerns this model.
    logging.getLogger("torch.onnx._internal.exporter._registration").setLevel(logging.ERROR)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FutureWarning)
        export_model(model, shape, args.format, args.out)
    print(f"wrote {args.out} ({args.format}, {name}, input {','.join(map(str, shape))})")
    return 0


if __name__ == "__main__":
    run_cli(main)
