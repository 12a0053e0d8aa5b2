"""One contiguous buffer holding a model's parameters and a message header.

The module's parameters become views into ``message[:num_params]``, so the
optimiser updates the very memory that is sent and no copy is made before a
send. After the parameters (padded to an even count so the header is 8-byte
aligned) sits a small float64 header: round, sender, the sender's emulated and
wall send times, and a CRC32 of the parameter bytes. One message per neighbour
per round is the cheap shape on gloo (many small tensors cost ~10x more).
"""

from __future__ import annotations

import zlib

import torch
from torch import nn

HEADER_FIELDS = ("round", "sender", "virtual_s", "wall_s", "crc32")
HEADER_LEN = len(HEADER_FIELDS)


def message_numel(num_params: int) -> int:
    """float32 elements of a message carrying ``num_params`` parameters."""
    return num_params + (num_params % 2) + 2 * HEADER_LEN


class FlatMessage:
    """A float32 message buffer split into a parameter part and a float64 header."""

    def __init__(self, num_params: int, *, buffer: torch.Tensor | None = None) -> None:
        self.num_params = num_params
        self.buffer = torch.zeros(message_numel(num_params)) if buffer is None else buffer
        assert self.buffer.dtype == torch.float32 and self.buffer.numel() == message_numel(num_params)
        self.params = self.buffer[:num_params]
        self.header = self.buffer[num_params + num_params % 2 :].view(torch.float64)

    @property
    def nbytes(self) -> int:
        return self.buffer.numel() * 4

    def checksum(self) -> int:
        return zlib.crc32(self.params.numpy().data)

    def seal(self, *, round: int, sender: int, virtual_s: float, wall_s: float) -> None:
        """Write the header for the parameters as they are now."""
        self.header.copy_(torch.tensor([round, sender, virtual_s, wall_s, self.checksum()], dtype=torch.float64))

    def read_header(self) -> dict[str, float]:
        return dict(zip(HEADER_FIELDS, self.header.tolist()))


def flatten_into(model: nn.Module) -> FlatMessage:
    """Move ``model``'s trainable parameters into one message buffer, as views."""
    params = [p for p in model.parameters() if p.requires_grad]
    msg = FlatMessage(sum(p.numel() for p in params))
    offset = 0
    with torch.no_grad():
        for p in params:
            n = p.numel()
            view = msg.params[offset : offset + n].view_as(p)
            view.copy_(p)
            p.data = view
            offset += n
    return msg
