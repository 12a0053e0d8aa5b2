"""One contiguous buffer holding a model's shared parameters and a message header.

The module's shared parameters become views into ``message[:num_params]``, so
the optimiser updates the very memory that is sent and no copy is made before
a send. Parameters a silo keeps to itself (the BatchNorm affine of a
``model.norm: local`` model) stay ordinary tensors outside the buffer.

The *payload* is what neighbours average: the parameters, followed for
gradient tracking by a tracker of the same length (``copies=2``). After the
payload (padded to an even count so the header is 8-byte aligned) sits a small
float64 header: round, sender, the sender's emulated and wall send times, and
a checksum of the payload bytes. One message per neighbour per round is the cheap
shape on gloo (many small tensors cost ~10x more).

The checksum field (``crc32``, its name kept from when zlib's CRC-32 was the only
one) holds ``kind * 2**32 + value``: the 32-bit checksum and, above it, which
algorithm the sender used (:data:`CHECKSUMS`), so a receiver verifies with the
sender's algorithm or refuses a message it cannot verify, and a kind-0 header
reads exactly as a plain CRC-32 did. With ``pip install 'dfl[fast]'`` senders use
XXH3 (the xxhash package, its 64-bit hash cut to the low 32 bits: about 3x
faster than CRC-32C and 10x faster than zlib's CRC-32 on a 1.26 MB message
here); CRC-32C (google-crc32c, SSE4.2/ARMv8 instructions) where only that is
installed, zlib's CRC-32 otherwise. Every silo of one install picks the same one
(:data:`DEFAULT_CHECKSUM`); any silo verifies every kind it has a package for.

A receiver checks a float32 message's XXH3 and that every value is finite, and
mixes it, in one read of the payload with dfl's C extension (:data:`KERNEL`,
``dfl._xxh3``, built at install; :meth:`FlatMessage.mix_received`) instead of three
passes; the results are the same bit for bit, and without a compiler dfl makes the
separate passes.
"""

from __future__ import annotations

import math
import zlib
from collections.abc import Callable

import numpy as np
import torch
from torch import nn

HEADER_FIELDS = ("round", "sender", "virtual_s", "wall_s", "crc32")
HEADER_LEN = len(HEADER_FIELDS)

#: Checksum algorithms by name, with the kind that the header's checksum field carries above its 32-bit value.
#: Kinds are part of the wire format: a new algorithm takes a new number, and none is ever reused.
CHECKSUMS = {"crc32": 0, "crc32c": 1, "xxh3": 2}
#: Where the package computing each one comes from, for a receiver's reason when it is missing.
CHECKSUM_PACKAGES = {"crc32": "zlib (the standard library)", "crc32c": "google-crc32c (pip install 'dfl[fast]')",
                     "xxh3": "xxhash (pip install 'dfl[fast]')"}
KIND_SCALE = 2**32  # the checksum field is kind * KIND_SCALE + a 32-bit value, exact in a float64


def _crc32c() -> Callable[[memoryview], int] | None:
    """google-crc32c's function, or None where the package is missing."""
    try:
        import google_crc32c
    except ImportError:
        return None
    return google_crc32c.value


def _xxh3() -> Callable[[memoryview], int] | None:
    """XXH3's 64-bit hash cut to 32 bits (the header's value field), or None where xxhash is missing."""
    try:
        from xxhash import xxh3_64_intdigest
    except ImportError:
        return None

    def value(data: memoryview) -> int:
        return xxh3_64_intdigest(data) & 0xFFFFFFFF

    return value


def _fast_crc32c() -> bool:
    """Whether google-crc32c is its compiled extension (its pure-Python fallback is far slower than zlib)."""
    try:
        import google_crc32c
    except ImportError:
        return False
    return google_crc32c.implementation == "c"


#: The function computing each algorithm on this install; None where its package is missing.
IMPLEMENTATIONS: dict[str, Callable[[memoryview], int] | None] = {"crc32": zlib.crc32, "crc32c": _crc32c(),
                                                                 "xxh3": _xxh3()}
#: What this install's senders use: the same on every silo of a federation started from one install.
DEFAULT_CHECKSUM = "xxh3" if IMPLEMENTATIONS["xxh3"] else "crc32c" if _fast_crc32c() else "crc32"


def _kernel():
    """dfl's compiled XXH3-and-finiteness pass (src/dfl/_xxh3.c), or None where it was not built."""
    try:
        from dfl import _xxh3
    except ImportError:
        return None
    return _xxh3


#: The compiled one-pass receive check and mix, or None (not built: no C compiler at install). It serves
#: received XXH3 messages only, alongside the xxhash package that senders and every other XXH3 go through.
KERNEL = _kernel() if IMPLEMENTATIONS["xxh3"] else None
KERNEL_MIN_BYTES = 241  # XXH3 hashes shorter inputs by other rules, which only the package implements


def _mixes_as_torch(kernel) -> bool:
    """Whether the kernel's mix rounds exactly as ``Tensor.lerp_`` on this host (checked once, at import).

    It uses fused multiply-adds, as torch's vectorised lerp does; were torch's build to round otherwise,
    the process runtime and the one-process simulation would drift apart, so the Mixer then checks in
    one pass and mixes with torch.
    """
    if kernel is None:
        return False
    rng = torch.Generator().manual_seed(0)
    for n, weight in ((1021, 0.5), (1021, 1 / 3), (333, 0.7), (64, 0.25), (4099, 1 / 11)):
        base, box = torch.randn(n, generator=rng) * 3, torch.randn(n, generator=rng)
        expected = base.clone().lerp_(box, weight)
        kernel.mix_checked(base.numpy().data, box.numpy().data, weight)
        if not torch.equal(box, expected):
            return False
    return True


#: Whether :meth:`FlatMessage.mix_received` may check and mix a received message in one pass.
MIX_IN_ONE_PASS = _mixes_as_torch(KERNEL)


def available_checksums() -> list[str]:
    """The algorithms this install can compute, in :data:`CHECKSUMS` order."""
    return [name for name in CHECKSUMS if IMPLEMENTATIONS[name] is not None]


_NAME_OF_KIND = {kind: name for name, kind in CHECKSUMS.items()}


def checksum_name(kind: int) -> str | None:
    """The algorithm of a header's checksum kind, or None for a kind no version of dfl defines."""
    return _NAME_OF_KIND.get(kind)


def message_numel(num_params: int, copies: int = 1) -> int:
    """float32 elements of a message carrying ``copies`` vectors of ``num_params`` values."""
    payload = num_params * copies
    return payload + (payload % 2) + 2 * HEADER_LEN


class Sealed:
    """A message buffer's header and payload checks, shared by every wire form.

    Subclasses set ``_finite_view`` (the floating-point part of the payload, for the
    finiteness test), ``_payload_bytes`` (the bytes the checksum covers) and ``_header_np``
    (the float64 header, :data:`HEADER_FIELDS`), all views made once so no round allocates.
    """

    _finite_view: torch.Tensor
    _payload_bytes: memoryview
    _header_np: np.ndarray
    _one_pass = False  # True where the checksum's bytes are exactly the float32 values tested for finiteness

    def _init_checks(self, checksum: str | None) -> None:
        self.checksum_name = DEFAULT_CHECKSUM if checksum is None else checksum
        self._sum = torch.zeros((), dtype=torch.float32)
        self._sum_np = self._sum.numpy()

    @property
    def checksum_name(self) -> str:
        """The algorithm :meth:`seal` uses."""
        return self._checksum_name

    @checksum_name.setter
    def checksum_name(self, name: str) -> None:
        if IMPLEMENTATIONS.get(name) is None:
            why = "unknown" if name not in CHECKSUMS else f"needs {CHECKSUM_PACKAGES[name]}"
            raise ValueError(f"checksum {name!r}: {why}; this install computes {', '.join(available_checksums())}")
        self._checksum_name = name

    def checksum(self, name: str | None = None) -> int:
        """The header's checksum field for the payload as it is now: ``kind * 2**32 + value``.

        Args:
            name: The algorithm (one this install computes); None for this message's own.
        """
        name = self._checksum_name if name is None else name
        return CHECKSUMS[name] * KIND_SCALE + IMPLEMENTATIONS[name](self._payload_bytes)

    def verify(self, name: str) -> tuple[int, bool]:
        """The checksum field under ``name`` and whether every payload value is finite: :meth:`checksum` and
        :meth:`all_finite`, in one pass over the payload where :data:`KERNEL` applies (XXH3, a float32
        payload over 240 bytes), in two otherwise."""
        if name == "xxh3" and self._one_pass and KERNEL is not None:
            value, finite = KERNEL.xxh3_64_finite(self._payload_bytes)
            return CHECKSUMS["xxh3"] * KIND_SCALE + (value & 0xFFFFFFFF), finite
        return self.checksum(name), self.all_finite()

    def all_finite(self) -> bool:
        """Whether every payload value is finite, without allocating.

        A float sum is finite only if every term is (a NaN or an infinity makes it NaN or
        infinite), so one vectorised pass answers for the usual message; a sum that is not
        finite (a bad value, or finite values overflowing float32) gets the exact elementwise test.
        """
        torch.sum(self._finite_view, dim=0, out=self._sum)
        if math.isfinite(float(self._sum_np)):
            return True
        return bool(torch.isfinite(self._finite_view).all())

    def seal(self, *, round: int, sender: int, virtual_s: float, wall_s: float) -> None:
        """Write the header for the payload as it is now."""
        head = self._header_np  # written in place, field by field in HEADER_FIELDS order: no temporary tensor
        head[0], head[1], head[2], head[3] = round, sender, virtual_s, wall_s
        head[4] = self.checksum()

    def read_header(self) -> dict[str, float]:
        return dict(zip(HEADER_FIELDS, self._header_np.tolist()))


def _swaps_storage() -> bool:
    """Whether this torch trades two storages' memory in place (``UntypedStorage._swap_data_ptr_``, a private
    method, so checked once at import): every tensor viewing either storage then reads the other's memory."""
    swap = getattr(torch.UntypedStorage, "_swap_data_ptr_", None)
    if swap is None:
        return False
    a, b = torch.zeros(8), torch.ones(8)
    view = a[2:5]
    try:
        swap(a.untyped_storage(), b.untyped_storage())
    except (RuntimeError, TypeError):
        return False
    return bool(view.eq(1).all() and a.eq(1).all() and b.eq(0).all())


#: Whether :meth:`FlatMessage.take_storage` moves a model by trading the two storages' memory (one call) instead
#: of re-pointing each parameter.
SWAP_STORAGE = _swaps_storage()

#: A FlatMessage's attributes that belong to its buffer, traded by :meth:`FlatMessage.take_storage` when it
#: re-points the model's parameters.
_STORAGE = ("buffer", "payload", "params", "tracker", "header", "_payload_np", "_payload_bytes", "_header_np",
            "_finite_view", "_param_views", "_storage", "_whole")


class FlatMessage(Sealed):
    """A float32 message buffer: payload (parameters, then any tracker) and a float64 header.

    Args:
        num_params: Shared parameters.
        copies: Vectors of that length in the payload: 1 (parameters) or 2
            (parameters and a gradient tracker).
        buffer: Use this tensor instead of a fresh one.
        checksum: The algorithm :meth:`seal` uses (a key of :data:`CHECKSUMS` this install can
            compute); None for :data:`DEFAULT_CHECKSUM`. Receiving does not depend on it: a
            message is verified with the algorithm its header names.
    """

    def __init__(self, num_params: int, *, copies: int = 1, buffer: torch.Tensor | None = None,
                 checksum: str | None = None) -> None:
        assert copies in (1, 2), copies
        self.num_params = num_params
        self.copies = copies
        numel = message_numel(num_params, copies)
        self.buffer = torch.zeros(numel) if buffer is None else buffer
        assert self.buffer.dtype == torch.float32 and self.buffer.numel() == numel and self.buffer.is_contiguous()
        size = num_params * copies
        self.payload = self.buffer[:size]
        self.params = self.buffer[:num_params]
        self.tracker = self.buffer[num_params:size] if copies == 2 else None
        self.header = self.buffer[size + size % 2 :].view(torch.float64)
        # Views made once: the checksum reads the payload's bytes and the header is read and written in
        # place, so no round allocates (parameters are views into the buffer; when take_storage moves the
        # buffer's memory, these numpy views move with it).
        self._payload_np = self.payload.numpy()
        self._payload_bytes = self._payload_np.data
        self._header_np = self.header.numpy()
        self._finite_view = self.payload
        # The buffer's storage, kept for take_storage (one Python object fewer to make each round), and whether
        # the buffer is all of it, as a buffer this class allocates is.
        self._storage = self.buffer.untyped_storage()
        self._whole = self.buffer.storage_offset() == 0 and self._storage.nbytes() == self.buffer.numel() * 4
        self._one_pass = self._payload_bytes.nbytes >= KERNEL_MIN_BYTES
        self._init_checks(checksum)
        # The model parameters living in this buffer (flatten_into), their (offset, shape), and views of that
        # layout into this buffer: where the storages cannot trade memory, take_storage re-points the parameters
        # to them.
        self._bound: list[nn.Parameter] = []
        self._layout: list[tuple[int, torch.Size]] = []
        self._param_views: list[torch.Tensor] = []

    @property
    def nbytes(self) -> int:
        return self.buffer.numel() * 4

    # ------------------------------------------------------------------ one-pass receive (Mixer)

    def can_mix_received(self) -> bool:
        """Whether :meth:`mix_received` checks and mixes this message in one pass (else: verify, then lerp)."""
        return MIX_IN_ONE_PASS and self._one_pass and KERNEL is not None

    def mix_received(self, base: FlatMessage, weight: float, name: str) -> tuple[int, bool]:
        """Check this received message and mix it with ``base`` into this message's own buffer.

        Returns :meth:`verify`'s answer under the checksum ``name`` for the payload as received (checksum
        field, all finite); the payload then holds ``base.payload.lerp(payload, weight)``, bit for bit,
        whatever the answer (on a refusal the caller drops it). One pass for XXH3 where
        :meth:`can_mix_received`, else :meth:`verify` and then torch's lerp. ``base`` is only read, so
        it may be a message still being sent.
        """
        if name == "xxh3" and self.can_mix_received():
            value, finite = KERNEL.mix_checked(base._payload_bytes, self._payload_bytes, weight)
            return CHECKSUMS["xxh3"] * KIND_SCALE + (value & 0xFFFFFFFF), finite
        answer = self.verify(name)
        torch.lerp(base.payload, self.payload, weight, out=self.payload)
        return answer

    def share_layout(self, model_message: FlatMessage) -> None:
        """Make views shaped like ``model_message``'s parameters into this buffer, once, for :meth:`take_storage`."""
        assert (self.num_params, self.copies) == (model_message.num_params, model_message.copies)
        self._param_views = [self.params[at : at + math.prod(shape)].view(shape) for at, shape in model_message._layout]

    def take_storage(self, other: FlatMessage) -> None:
        """Trade buffers with ``other`` (made by :meth:`share_layout`): this message's payload becomes what
        ``other`` held, and the model parameters bound to it (:func:`flatten_into`) now live in that memory.

        No data is copied. Where torch allows (:data:`SWAP_STORAGE`) the two storages trade their memory in one
        call, so every tensor on this message's storage (its buffer and views, the model's parameters) reads
        what ``other`` held and no Python object is re-pointed; otherwise the buffers' tensors trade places and
        a few dozen ``Parameter.data`` assignments re-point the model."""
        assert (self.num_params, self.copies) == (other.num_params, other.copies)
        if SWAP_STORAGE and self._whole and other._whole:
            self._storage._swap_data_ptr_(other._storage)
            # numpy's views hold raw addresses, not a storage: they go with the memory
            self._payload_np, other._payload_np = other._payload_np, self._payload_np
            self._payload_bytes, other._payload_bytes = other._payload_bytes, self._payload_bytes
            self._header_np, other._header_np = other._header_np, self._header_np
            return
        for name in _STORAGE:
            mine, theirs = getattr(self, name), getattr(other, name)
            setattr(self, name, theirs)
            setattr(other, name, mine)
        for p, view in zip(self._bound, self._param_views):
            p.data = view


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
            msg._layout.append((offset, p.shape))
            msg._param_views.append(view)
            offset += n
    msg._bound = params
    return msg
