"""The compiled receive check (``dfl._xxh3``): XXH3 and finiteness in one pass, the same answers as two.

The hash is compared with the xxhash package's XXH3 on every length from 241 to 2,300 bytes and
around the hash's block boundaries, in both loops (AVX2 and scalar); the finiteness flag with
numpy's ``isfinite`` for a NaN or an infinity at every kind of position (the first word, inside
a stripe, in the stripe the hash reads twice at the end); and the receive check of a
FlatMessage with the kernel against the same check without it, for healthy and bad messages.
"""

import numpy as np
import pytest
import torch
import xxhash

from dfl import comm, flat
from dfl.flat import CHECKSUMS, KIND_SCALE, FlatMessage

KERNEL = flat.KERNEL
ISAS = ["scalar"] + (["avx2"] if KERNEL is not None and KERNEL.isa() == "avx2" else [])
LENGTHS = [*range(241, 2301), *(1024 * k + d for k in (2, 3, 16, 17) for d in (-65, -64, -63, -1, 0, 1, 63, 64, 65))]


def test_the_install_built_it():
    # make setup compiles it (pyproject's ext-modules): a silo without it checks in two passes, slower
    assert KERNEL is not None, "dfl._xxh3 was not built: is there a C compiler? (pip install -e . prints why)"


@pytest.fixture(params=ISAS)
def isa(request):
    before = KERNEL.isa()
    KERNEL.set_isa(request.param)
    yield request.param
    KERNEL.set_isa(before)


def test_hash_is_xxh3_on_every_length(isa):
    rng = np.random.default_rng(7)
    data = rng.integers(0, 256, max(LENGTHS) + 3, dtype=np.uint8).tobytes()
    for n in LENGTHS:
        for start in (0, 3):  # unaligned buffers too
            chunk = data[start : start + n]
            assert KERNEL.xxh3_64(chunk) == xxhash.xxh3_64_intdigest(chunk), (isa, n, start)


def test_hash_and_finiteness_of_float_words(isa):
    rng = np.random.default_rng(8)
    for n in range(61, 600, 7):  # float32 words: 244 to 2,396 bytes
        values = rng.standard_normal(n).astype(np.float32)
        value, finite = KERNEL.xxh3_64_finite(values.data)
        assert value == xxhash.xxh3_64_intdigest(values.data) and finite is True


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf, "pattern"])
def test_every_position_of_a_bad_word_is_found(isa, bad):
    n = 1024 + 61  # blocks, a partial block, a tail in the doubly-read last stripe
    values = np.linspace(-3.0, 3.0, n, dtype=np.float32)
    for at in [0, 1, 15, 16, 255, 256, 511, n - 17, n - 16, n - 15, n - 2, n - 1]:
        poisoned = values.copy()
        if bad == "pattern":  # a NaN with payload bits, sign set
            poisoned.view(np.uint32)[at] = 0xFFC01234
        else:
            poisoned[at] = bad
        value, finite = KERNEL.xxh3_64_finite(poisoned.data)
        assert finite is False, (bad, at)
        assert value == xxhash.xxh3_64_intdigest(poisoned.data)


def test_extreme_finite_values_are_finite(isa):
    edge = np.array([np.finfo(np.float32).max, -np.finfo(np.float32).max, np.finfo(np.float32).tiny, 1e-45,
                     -0.0, 0.0], dtype=np.float32)
    values = np.resize(edge, 300)
    assert KERNEL.xxh3_64_finite(values.data)[1] is True


def test_short_or_ragged_input_is_refused_not_guessed():
    with pytest.raises(ValueError, match="more than 240 bytes"):
        KERNEL.xxh3_64(b"x" * 240)
    with pytest.raises(ValueError, match="float32 words"):
        KERNEL.xxh3_64_finite(b"x" * 301)
    with pytest.raises(ValueError, match="unknown instruction set"):
        KERNEL.set_isa("sse9")


# ------------------------------------------------------------------------------------------- the receive check


@pytest.fixture()
def two_pass(monkeypatch):
    """The check as an install without the kernel makes it."""
    monkeypatch.setattr(flat, "KERNEL", None)


def message(num_params: int, poison: float | None = None, at: int = 0) -> FlatMessage:
    msg = FlatMessage(num_params, checksum="xxh3")
    msg.payload.copy_(torch.linspace(-1.0, 1.0, num_params))
    if poison is not None:
        msg.payload[at] = poison
    msg.seal(round=3, sender=1, virtual_s=1.0, wall_s=2.0)
    return msg


@pytest.mark.parametrize("num_params", [61, 62, 5000, 314797])
@pytest.mark.parametrize("poison", [None, float("nan"), float("inf")])
def test_verify_agrees_with_checksum_and_finiteness(num_params, poison, monkeypatch):
    msg = message(num_params, poison, at=num_params - 1)
    one = msg.verify("xxh3")
    monkeypatch.setattr(flat, "KERNEL", None)
    two = msg.verify("xxh3")
    assert one == two == (msg.checksum("xxh3"), poison is None)
    assert one[0] // KIND_SCALE == CHECKSUMS["xxh3"]


def test_tiny_and_non_xxh3_messages_take_the_two_passes(monkeypatch):
    calls = []
    monkeypatch.setattr(flat, "KERNEL", type("Spy", (), {"xxh3_64_finite": lambda _, b: calls.append(b)})())
    message(60).verify("xxh3")  # 240 payload bytes: XXH3's short-input rules, which the kernel does not do
    message(5000).verify("crc32")
    assert calls == []


@pytest.mark.parametrize("path", ["kernel", "two passes"])
def test_receivers_refuse_the_same_messages_either_way(path, request):
    if path == "two passes":
        request.getfixturevalue("two_pass")
    assert (flat.KERNEL is None) == (path == "two passes")
    n = 4096
    assert comm.problem_with(message(n), 1, 3) is None
    assert comm.problem_with(message(n, float("nan"), at=n // 2), 1, 3) == "holds non-finite values"
    flipped = message(n)
    flipped.payload.numpy().view(np.uint8)[4 * n - 1] ^= 0x01
    assert comm.problem_with(flipped, 1, 3).startswith("fails its crc32 checksum")


# ------------------------------------------------------------------------------------------- the one-pass mix


@pytest.mark.parametrize("n", [61, 64, 255, 1031, 20_000])
@pytest.mark.parametrize("weight", [0.5, 1 / 3, 0.25, 0.75, 1 / 11, 0.49999997])
def test_mix_rounds_exactly_as_torch_lerp(isa, n, weight):
    gen = torch.Generator().manual_seed(n)
    base, box = torch.randn(n, generator=gen) * 3, torch.randn(n, generator=gen)
    expected = base.clone().lerp_(box, weight)
    received = xxhash.xxh3_64_intdigest(box.numpy().data)
    value, finite = KERNEL.mix_checked(base.numpy().data, box.numpy().data, weight)
    assert value == received and finite is True  # of the message as it arrived
    assert torch.equal(box, expected)


def test_mix_refuses_mismatched_or_overlapping_buffers():
    a = torch.zeros(100)
    with pytest.raises(ValueError, match="base has 400 bytes, the message 396"):
        KERNEL.mix_checked(a.numpy().data, a[1:].clone().numpy().data, 0.5)
    with pytest.raises(ValueError, match="overlap"):
        KERNEL.mix_checked(a[:80].numpy().data, a[20:].numpy().data, 0.5)


@pytest.mark.parametrize("name", ["xxh3", "crc32"])
@pytest.mark.parametrize("poison", [None, float("nan")])
def test_mix_received_answers_as_verify_and_mixes_as_lerp(name, poison):
    own, box = message(5000), message(5000, poison, at=4999)
    box.payload.mul_(-0.5)
    box.checksum_name = name
    box.seal(round=3, sender=1, virtual_s=1.0, wall_s=2.0)
    before = box.verify(name)
    expected = own.payload.clone().lerp_(box.payload, 0.25)
    assert box.mix_received(own, 0.25, name) == before
    assert torch.equal(box.payload, expected) or poison is not None
    assert flat.MIX_IN_ONE_PASS  # this host's torch rounds lerp as the kernel does (checked at import)


@pytest.mark.parametrize("swap", [True, False], ids=["storages trade memory", "parameters re-pointed"])
def test_take_storage_moves_the_model_without_copying(swap, monkeypatch):
    if swap and not flat.SWAP_STORAGE:
        pytest.skip("this torch cannot trade two storages' memory")
    monkeypatch.setattr(flat, "SWAP_STORAGE", swap)
    model = torch.nn.Linear(20, 30)
    msg = flat.flatten_into(model)
    box, other = FlatMessage(msg.num_params), FlatMessage(msg.num_params)
    for b in (box, other):
        b.share_layout(msg)
    for rounds, b in enumerate((box, other, box, other), start=1):  # as the Mixer's inbox pairs alternate
        b.payload.copy_(torch.arange(msg.num_params, dtype=torch.float32) * rounds)
        b.seal(round=rounds, sender=2, virtual_s=0.0, wall_s=0.0)
        where = b.buffer.data_ptr()
        msg.take_storage(b)
        assert msg.buffer.data_ptr() == where and b.buffer.data_ptr() != where
        flat_model = torch.cat([p.detach().flatten() for p in model.parameters()])
        assert torch.equal(flat_model, torch.arange(msg.num_params, dtype=torch.float32) * rounds)
        # the numpy views the checks read moved with the memory: header and checksum are what was sealed in it
        assert msg.read_header()["round"] == rounds and msg.verify("xxh3") == (msg.read_header()["crc32"], True)
        assert b.read_header()["round"] != rounds
    with torch.no_grad():
        model.weight.add_(1.0)  # the model writes into the message it now lives in
    assert msg.params[0] == 1.0 and box.params[0] != 1.0 and other.params[0] != 1.0
    msg.seal(round=9, sender=0, virtual_s=0.0, wall_s=0.0)
    assert msg.verify("xxh3")[0] == msg.read_header()["crc32"]  # the seal hashes what the model now holds


def test_a_buffer_inside_a_larger_storage_is_moved_by_re_pointing():
    model = torch.nn.Linear(4, 3)
    msg = flat.flatten_into(model)
    numel = flat.message_numel(msg.num_params)
    big = torch.zeros(numel + 16)
    box = FlatMessage(msg.num_params, buffer=big[16:])  # not its storage, whole: trading storages would move more
    box.share_layout(msg)
    box.payload.fill_(3.0)
    msg.take_storage(box)
    assert torch.equal(model.weight.detach(), torch.full((3, 4), 3.0))
    assert msg.buffer.data_ptr() == big.data_ptr() + 16 * 4 and big[:16].eq(0).all()
