"""Unit tests of the DroNet and FADNet models: sizes, counts, gradients, TorchScript."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest
import torch

import dfl.models
from dfl.errors import DflError
from dfl.models import MODELS, build, count_parameters
from dfl.models.blocks import backbone_spatial, feature_size
from dfl.models.fadnet import FADNet

# TorchScript is deprecated upstream but is one of the formats we ship.
pytestmark = pytest.mark.filterwarnings("ignore:`torch.jit.*` is deprecated:DeprecationWarning")

PAPER_FADNET_PARAMS = 317_729
SHAPES = [(1, 200, 200), (1, 64, 64), (3, 64, 64), (1, 32, 32)]


@pytest.fixture(autouse=True)
def _seed() -> None:
    torch.manual_seed(0)


def test_registry_names() -> None:
    assert MODELS == ("dronet", "fadnet")


def test_unknown_model_is_a_user_error() -> None:
    with pytest.raises(DflError, match=r"^unknown model 'x'; choose from dronet, fadnet$"):
        build("x", (1, 64, 64))


@pytest.mark.parametrize("shape", [(1, 4, 4), (1, 64), (0, 64, 64)])
def test_bad_input_shapes_are_user_errors(shape: tuple[int, ...]) -> None:
    with pytest.raises(DflError, match="input"):
        build("dronet", shape)  # type: ignore[arg-type]


def test_dronet_has_the_papers_parameter_count() -> None:
    assert count_parameters(build("dronet", (1, 200, 200))) == 314_657


def test_fadnet_parameter_count_within_one_percent_of_paper() -> None:
    n = count_parameters(build("fadnet", (1, 200, 200)))
    assert n == 314_790
    assert abs(n - PAPER_FADNET_PARAMS) / PAPER_FADNET_PARAMS < 0.01


@pytest.mark.parametrize(
    ("name", "shape", "expected"),
    [
        ("dronet", (1, 64, 64), 308_897),
        ("fadnet", (1, 64, 64), 309_030),
        ("dronet", (3, 64, 64), 310_497),
        ("fadnet", (3, 64, 64), 310_634),
    ],
)
def test_parameter_counts_follow_the_input(name: str, shape: tuple[int, int, int], expected: int) -> None:
    assert count_parameters(build(name, shape)) == expected


def test_count_parameters_skips_frozen() -> None:
    model = build("dronet", (1, 64, 64))
    model.head.weight.requires_grad_(False)
    assert count_parameters(model) == 308_897 - 512


def test_spatial_sizes_match_tf_same_padding_at_200() -> None:
    backbone = build("dronet", (1, 200, 200)).backbone.eval()
    x = torch.zeros(1, 1, 200, 200)
    stem = backbone.stem(x)
    assert stem.shape[-2:] == (100, 100)
    assert backbone.pool(stem).shape[-2:] == (49, 49)
    with torch.no_grad():
        sizes = [tuple(h.shape[1:]) for h in backbone(x)]
    assert sizes == [(32, 25, 25), (64, 13, 13), (128, 7, 7)]
    assert feature_size((1, 200, 200)) == 6272


@pytest.mark.parametrize(("size", "expected"), [(200, 7), (64, 2), (32, 1), (5, 1), (201, 7), (63, 2)])
def test_backbone_spatial(size: int, expected: int) -> None:
    assert backbone_spatial(size, size) == (expected, expected)


@pytest.mark.parametrize("name", MODELS)
@pytest.mark.parametrize("shape", SHAPES)
def test_output_is_one_angle_per_frame(name: str, shape: tuple[int, int, int]) -> None:
    model = build(name, shape)
    out = model(torch.rand(2, *shape))
    assert out.shape == (2, 1)
    assert torch.isfinite(out).all()
    model.eval()
    assert model(torch.rand(1, *shape)).shape == (1, 1)


def test_non_square_input() -> None:
    out = build("fadnet", (1, 48, 80))(torch.rand(2, 1, 48, 80))
    assert out.shape == (2, 1)


@pytest.mark.parametrize("name", MODELS)
def test_gradients_reach_every_parameter(name: str) -> None:
    model = build(name, (1, 64, 64))
    out = model(torch.rand(4, 1, 64, 64))
    torch.nn.functional.mse_loss(out, torch.rand(4, 1) - 0.5).backward()
    dead = [n for n, p in model.named_parameters() if p.grad is None or p.grad.abs().sum() == 0]
    assert dead == []


def test_fadnet_starts_with_varied_non_zero_outputs() -> None:
    model = build("fadnet", (1, 200, 200)).eval()
    with torch.no_grad():
        out = model(torch.rand(8, 1, 200, 200)).flatten()
    assert out.abs().mean() > 1e-3
    assert out.std() > 1e-4
    # Centred near zero, on the scale of steering angles rather than of +-3.6.
    assert out.abs().max() < 2.0


def test_fadnet_repeat_is_elementwise() -> None:
    v = torch.tensor([[1.0, 2.0], [3.0, 4.0]])
    expected = torch.tensor([[1.0, 1.0, 1.0, 2.0, 2.0, 2.0], [3.0, 3.0, 3.0, 4.0, 4.0, 4.0]])
    assert torch.equal(FADNet._repeat(v, 3), expected)


def test_fadnet_output_is_mean_of_hadamard_product() -> None:
    """Recompute y = mean(f_s * f_c) + beta from the parts, by the paper's formula."""
    model = build("fadnet", (1, 32, 32)).eval()  # d = 128: gap repeats 4, 2, 1
    with torch.no_grad():
        model.fc_bias.normal_()
        model.accumulation.copy_(torch.tensor([0.5, -2.0, 3.0]))
        model.output_bias.fill_(0.25)
        x = torch.rand(3, 1, 32, 32)
        h1, h2, h3 = model.backbone(model.input_norm(x))
        f_s = model.fc_scale * torch.relu(h3).flatten(1) + model.fc_bias
        gaps = [h.mean(dim=(2, 3)) for h in (h1, h2, h3)]
        f_c = (
            0.5 * gaps[0].repeat_interleave(4, dim=1)
            - 2.0 * gaps[1].repeat_interleave(2, dim=1)
            + 3.0 * gaps[2]
        )
        expected = (f_s * f_c).mean(dim=1, keepdim=True) + 0.25
        torch.testing.assert_close(model(x), expected)


def test_fadnet_accumulation_has_one_weight_per_gap() -> None:
    model = build("fadnet", (1, 64, 64))
    assert model.accumulation.shape == (3,)
    assert model.fc_scale.shape == (feature_size((1, 64, 64)),)


@pytest.mark.parametrize("name", MODELS)
@pytest.mark.parametrize("compile_", ["trace", "script"])
def test_torchscript_matches_eager(name: str, compile_: str) -> None:
    model = build(name, (1, 64, 64)).eval()
    x = torch.rand(3, 1, 64, 64)
    if compile_ == "trace":
        compiled = torch.jit.trace(model, torch.rand(2, 1, 64, 64))
    else:
        compiled = torch.jit.script(model)
    with torch.no_grad():
        torch.testing.assert_close(compiled(x), model(x), rtol=1e-5, atol=1e-6)


def test_models_do_not_import_torch_distributed() -> None:
    package = Path(dfl.models.__file__).parent
    for source in package.glob("*.py"):
        for node in ast.walk(ast.parse(source.read_text())):
            if isinstance(node, ast.Import):
                names = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom):
                names = [node.module or ""] + [f"{node.module}.{alias.name}" for alias in node.names]
            else:
                continue
            assert not any(n.startswith("torch.distributed") for n in names), source.name
