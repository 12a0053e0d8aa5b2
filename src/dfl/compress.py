"""Compressed messages (``comm.compression``): what goes on the wire instead of float32.

Encodings of a payload of ``numel`` float32 values:

* ``none``: the float32 payload itself (:class:`dfl.flat.FlatMessage`, no copy);
* ``bf16`` / ``fp16``: 2 bytes a value, rounded to nearest (fp16 saturates at +-65504);
* ``int8``: 1 byte a value and one float32 scale per :data:`CHUNK` values
  (``scale = max |x| / 127`` over the chunk, values rounded to nearest).

Every encoding is followed by the same float64 header as a float32 message (round,
sender, clocks, checksum), so the checks of :func:`dfl.comm.check_message` apply to
the bytes on the wire: the checksum covers the encoded values and scales, the
finiteness test the decoded floating-point parts.

Lossy encodings never send the model itself (only every :data:`KEYFRAME_EVERY`
rounds). Each sender keeps a *public copy* of its parameters, the value its
receivers hold for it; a message carries the encoded difference between the
parameters and that copy, and sender and receivers add the same decoded
difference to their copies (Choco-SGD's public copies, Koloskova et al. 2019).
What one message loses to rounding is still in the next difference (error
feedback), so the receivers' copy follows the sender's parameters to within one
message's rounding, and a silo mixes its in-neighbours' copies in place of their
parameters. A keyframe (a round divisible by :data:`KEYFRAME_EVERY`) carries the
encoded parameters and resets every copy to them, so a copy that missed a
difference (a message refused as corrupt) is repaired within that many rounds.
"""

from __future__ import annotations

import math

import numpy as np
import torch

from dfl.flat import HEADER_LEN, Sealed

ENCODINGS = ("none", "bf16", "fp16", "int8")
#: Values per int8 scale.
CHUNK = 256
#: Rounds between keyframes of a lossy encoding (rounds 0, K, 2K, ... send the parameters themselves).
KEYFRAME_EVERY = 50
FP16_MAX = 65504.0
TINY = float(np.finfo(np.float32).tiny)
_BYTES = {"bf16": 2, "fp16": 2, "int8": 1}
_DTYPES = {"bf16": torch.bfloat16, "fp16": torch.float16, "int8": torch.int8}


def _align8(n: int) -> int:
    return (n + 7) // 8 * 8


def wire_nbytes(numel: int, encoding: str = "none") -> int:
    """Bytes of one message carrying ``numel`` payload values in ``encoding``, header included."""
    if encoding == "none":
        return 4 * (numel + numel % 2) + 8 * HEADER_LEN
    values = _align8(numel * _BYTES[encoding])
    scales = _align8(4 * math.ceil(numel / CHUNK)) if encoding == "int8" else 0
    return values + scales + 8 * HEADER_LEN


def is_keyframe(round: int) -> bool:
    """Whether a lossy message delivered in ``round`` carries the parameters rather than a difference."""
    return round % KEYFRAME_EVERY == 0


class WireMessage(Sealed):
    """One encoded message: values (and int8 scales) then the float64 header, in one byte buffer.

    Args:
        numel: Payload values encoded.
        encoding: ``bf16``, ``fp16`` or ``int8``.
        checksum: The algorithm :meth:`seal` uses (None: :data:`dfl.flat.DEFAULT_CHECKSUM`).
    """

    def __init__(self, numel: int, encoding: str, *, checksum: str | None = None) -> None:
        assert encoding in _BYTES, encoding
        self.numel, self.encoding = numel, encoding
        self.buffer = torch.zeros(wire_nbytes(numel, encoding), dtype=torch.uint8)
        values_end = _align8(numel * _BYTES[encoding])
        self.values = self.buffer[: numel * _BYTES[encoding]].view(_DTYPES[encoding])
        self.chunks = math.ceil(numel / CHUNK)
        header_at = self.buffer.numel() - 8 * HEADER_LEN
        if encoding == "int8":
            self.scales = self.buffer[values_end : values_end + 4 * self.chunks].view(torch.float32)
            self._finite_view = self.scales
            # scratch made once: the values padded to whole chunks, and two per-chunk vectors
            self._padded = torch.zeros(self.chunks * CHUNK)
            self._hi, self._lo = torch.zeros(self.chunks), torch.zeros(self.chunks)
        else:
            self.scales = None
            self._finite_view = self.values
        self.header = self.buffer[header_at:].view(torch.float64)
        self._payload_bytes = self.buffer[:header_at].numpy().data
        self._header_np = self.header.numpy()
        self._decoded = torch.zeros(numel)
        self._init_checks(checksum)

    @property
    def nbytes(self) -> int:
        return self.buffer.numel()

    @torch.no_grad()
    def encode_(self, x: torch.Tensor) -> None:
        """Encode the float32 vector ``x`` (length ``numel``) into the values (and scales)."""
        if self.encoding == "bf16":
            self.values.copy_(x)
        elif self.encoding == "fp16":
            self.values.copy_(x.clamp(-FP16_MAX, FP16_MAX))
        else:
            padded = self._padded  # values, then zeros to a whole number of chunks
            padded[: self.numel].copy_(x)
            rows = padded.view(self.chunks, CHUNK)
            torch.amax(rows, dim=1, out=self._hi)
            torch.amin(rows, dim=1, out=self._lo)
            torch.maximum(self._hi, self._lo.neg_(), out=self.scales)
            self.scales.div_(127.0)
            torch.clamp_min(self.scales, TINY, out=self._hi)  # an all-zero chunk divides by TINY, giving zeros
            rows.div_(self._hi[:, None]).round_().clamp_(-127.0, 127.0)
            self.values.copy_(padded[: self.numel])

    @torch.no_grad()
    def decoded(self) -> torch.Tensor:
        """The float32 values this message stands for (a buffer owned by the message, rewritten per call)."""
        if self.encoding != "int8":
            return self._decoded.copy_(self.values)
        padded = self._padded
        padded[: self.numel].copy_(self.values)
        padded.view(self.chunks, CHUNK).mul_(self.scales[:, None])
        return self._decoded.copy_(padded[: self.numel])


class PublicCopy:
    """A copy of one sender's parameters as its receivers hold them.

    The sender keeps one per group of out-neighbours served in the same rounds, each
    receiver one per in-neighbour; both start at zero and change only through
    :meth:`send_` and :meth:`receive_` with the same message, so they stay bit for bit equal.
    """

    def __init__(self, numel: int) -> None:
        self.value = torch.zeros(numel)
        self._diff = torch.zeros(numel)

    @torch.no_grad()
    def send_(self, x: torch.Tensor, wire: WireMessage, *, keyframe: bool) -> None:
        """Encode ``x`` (or its difference from this copy) into ``wire``, and move the copy as receivers will."""
        if keyframe:
            wire.encode_(x)
        else:
            wire.encode_(torch.sub(x, self.value, out=self._diff))
        self.receive_(wire, keyframe=keyframe)

    @torch.no_grad()
    def receive_(self, wire: WireMessage, *, keyframe: bool) -> None:
        """Apply a received message to this copy."""
        if keyframe:
            self.value.copy_(wire.decoded())
        else:
            self.value.add_(wire.decoded())

    def state_dict(self) -> torch.Tensor:
        return self.value.clone()

    def load_state_dict(self, value: torch.Tensor) -> None:
        self.value.copy_(value)
