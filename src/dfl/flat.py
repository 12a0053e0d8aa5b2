"""One contiguous buffer holding a model's shared parameters and a message header.

The module's shared parameters become views into ``message[:num_params]``, so
the optimiser updates the very memory that is sent and no copy is made before
a send. Parameters a silo keeps to itself (the BatchNorm affine of a
``model.norm: local`` model) stay ordinary tensors outside the buffer.

The *payload* is what neighbours average: the parameters, followed for
gradient tracking by a tracker of the same length (``copies=2``). After the
payload (padded to an even count so the header is 8-byte aligned) sits a small
float64 header: round, sender, the sender's emulated and wall send times, and
a CRC32 of the payload bytes. One message per neighbour per round is the cheap
shape on gloo (many small tensors cost ~10x more).
"""

from __future__ import annotations

import zlib

import torch
from torch import nn

HEADER_FIELDS = ("round", "sender", "virtual_s", "wall_s", "crc32")
HEADER_LEN = len(HEADER_FIELDS)


def message_numel(num_params: int, copies: int = 1) -> int:
    """float32 elements of a message carrying ``copies`` vectors of ``num_params`` values."""
    payload = num_params * copies
    return payload + (payload % 2) + 2 * HEADER_LEN


class FlatMessage:
    """A float32 message buffer: payload (parameters, then any tracker) and a float64 header.

    Args:
        num_params: Shared parameters.
        copies: Vectors of that length in the payload: 1 (parameters) or 2
            (parameters and a gradient tracker).
        buffer: Use this tensor instead of a fresh one.
    """

    def __init__(self, num_params: int, *, copies: int = 1, buffer: torch.Tensor | None = None) -> None:
        assert copies in (1, 2), copies
        self.num_params = num_params
        self.copies = copies
        numel = message_numel(num_params, copies)
        self.buffer = torch.zeros(numel) if buffer is None else buffer
        assert self.buffer.dtype == torch.float32 and self.buffer.numel() == numel
        size = num_params * copies
        self.payload = self.buffer[:size]
        self.params = self.buffer[:num_params]
        self.tracker = self.buffer[num_params:size] if copies == 2 else None
        self.header = self.buffer[size + size % 2 :].view(torch.float64)

    @property
    def nbytes(self) -> int:
        return self.buffer.numel() * 4

    def checksum(self) -> int:
        return zlib.crc32(self.payload.numpy().data)

    def seal(self, *, round: int, sender: int, virtual_s: float, wall_s: float) -> None:
        """Write the header for the payload as it is now."""
        self.header.copy_(torch.tensor([round, sender, virtual_s, wall_s, self.checksum()], dtype=torch.float64))

    def read_header(self) -> dict[str, float]:
        return dict(zip(HEADER_FIELDS, self.header.tolist()))


def shared_parameters(model: nn.Module) -> list[nn.Parameter]:
    """The trainable parameters a federation averages (all but the silo-local ones)."""
    from dfl.models import is_local_parameter

    return [p for name, p in model.named_parameters() if p.requires_grad and not is_local_parameter(model, name)]


def local_parameters(model: nn.Module) -> list[nn.Parameter]:
    """The trainable parameters that never leave their silo (empty unless ``model.norm`` is ``local``)."""
    from dfl.models import is_local_parameter

    return [p for name, p in model.named_parameters() if p.requires_grad and is_local_parameter(model, name)]


def flatten_into(model: nn.Module, *, copies: int = 1) -> FlatMessage:
    """Move ``model``'s shared parameters into one message buffer, as views.

    Args:
        model: The model; its silo-local parameters are left where they are.
        copies: 2 reserves a gradient tracker after the parameters.
    """
    params = shared_parameters(model)
    msg = FlatMessage(sum(p.numel() for p in params), copies=copies)
    offset = 0
    with torch.no_grad():
        for p in params:
            n = p.numel()
            view = msg.params[offset : offset + n].view_as(p)
            view.copy_(p)
            p.data = view
            offset += n
    return msg
