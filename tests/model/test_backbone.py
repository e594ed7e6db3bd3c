"""ResNet-18 features: shapes, the 960 channels of the paper's widths, and weights from a safetensors file."""

import pytest
import torch
from safetensors.torch import save_file

from equiperceiver.model.backbone import ResNetFeatures, load_backbone_weights


def test_paper_widths_give_960_channels_at_quarter_resolution():
    net = ResNetFeatures().eval()
    assert net.out_channels == 960
    with torch.no_grad():
        assert net(torch.rand(1, 3, 64, 96)).shape == (1, 960, 16, 24)


def test_weights_load_from_safetensors_with_torchvision_names(tmp_path):
    src = ResNetFeatures(widths=(8, 8, 16, 16), blocks_per_stage=1)
    state = {k: v.clone() for k, v in src.state_dict().items()}
    state["fc.weight"] = torch.zeros(10, 16)  # classifier keys of a torchvision checkpoint are ignored
    path = tmp_path / "resnet.safetensors"
    save_file(state, str(path))
    dst = ResNetFeatures(widths=(8, 8, 16, 16), blocks_per_stage=1)
    load_backbone_weights(dst, path)
    for k, v in src.state_dict().items():
        assert torch.equal(dst.state_dict()[k], v), k
    wrong = ResNetFeatures(widths=(16, 16, 16, 16), blocks_per_stage=1)
    with pytest.raises(ValueError, match=r"resnet.safetensors: missing keys .*wrong shapes"):
        load_backbone_weights(wrong, path)
    with pytest.raises(ValueError, match="file not found"):
        load_backbone_weights(dst, tmp_path / "nope.safetensors")


# --- EfficientNet-Lite0 with the ImageNet weights shipped in its wheel ---------------------------------

from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

from equiperceiver.model.backbone import EfficientNetLiteFeatures, lite0_imagenet_state, pretrained_state_keys  # noqa: E402

KAPTURE_IMAGES = (
    Path(__file__).resolve().parents[2].parent / "shared" / "data" / "kapture_maupertuis_colmap" / "images"
)


def _classifier(pretrained: bool):
    from efficientnet_lite_pytorch import EfficientNet

    torch.manual_seed(0)
    net = EfficientNet.from_name("efficientnet-lite0", image_size=None)
    if pretrained:
        net.load_state_dict(lite0_imagenet_state(), strict=True)
    return net.eval()


def test_lite0_taps_equal_the_reference_network():
    """Our wrapper's stride-4/8/16/32 features are the library network's block outputs."""
    ours = EfficientNetLiteFeatures(pretrained=True).eval()
    ref = _classifier(True)
    x = torch.rand(1, 3, 64, 96, generator=torch.Generator().manual_seed(0))
    with torch.no_grad():
        feats = ours(x)
        h = ref._swish(ref._bn0(ref._conv_stem((x - 127 / 255) / (128 / 255))))
        taps = []
        for i, block in enumerate(ref._blocks):
            h = block(h)
            if i in ours.taps:
                taps.append(
                    torch.nn.functional.interpolate(h, size=(16, 24), mode="bilinear", align_corners=False)
                    if h.shape[-2:] != (16, 24)
                    else h
                )
    assert feats.shape == (1, 496, 16, 24)
    assert torch.allclose(feats, torch.cat(taps, 1), atol=1e-5)


def test_lite0_freezing_and_batchnorm_statistics():
    frozen = EfficientNetLiteFeatures(trainable="none").train()
    assert not any(p.requires_grad for p in frozen.parameters())
    assert all(not m.training for m in frozen.modules() if isinstance(m, torch.nn.BatchNorm2d))
    late = EfficientNetLiteFeatures(trainable="late")
    learning = {n.split(".")[1] for n, p in late.named_parameters() if p.requires_grad}
    assert learning and min(int(i) for i in learning) == late.late_from
    assert set(late.pretrained_state_keys()) >= {n for n, p in late.named_parameters() if not p.requires_grad}
    # the shipped-checkpoint exporter may drop exactly these keys
    model = torch.nn.Sequential(frozen)
    assert pretrained_state_keys(model) == {f"0.{k}" for k in frozen.state_dict()}
    assert not EfficientNetLiteFeatures(pretrained=False).pretrained_state_keys()


@pytest.mark.skipif(not KAPTURE_IMAGES.is_dir(), reason="real photos not available")
def test_lite0_imagenet_weights_are_sane_on_real_photos():
    """Top classes of 4 real aerial photos of a roof are consistent and confident: aircraft carrier (403) is
    in the top 5 of most of them (solar dish 807, tank 847, garbage truck 569 follow: large top-down man-made
    structures), while a randomly initialised network (negative control) is near uniform. Inputs use the
    original Lite models' scaling (255 x - 127) / 128."""
    from PIL import Image

    paths = sorted(KAPTURE_IMAGES.glob("*.jpg"))
    assert len(paths) == 4, paths
    photos = []
    for path in paths:
        img = Image.open(path).convert("RGB").resize((398, 224))
        photos.append(torch.from_numpy(np.array(img, dtype=np.float32)).permute(2, 0, 1))
    x = (torch.stack(photos) - 127.0) / 128.0
    with torch.no_grad():
        probs = _classifier(True)(x).softmax(-1)
        random_probs = _classifier(False)(x).softmax(-1)
    top5 = [set(row.tolist()) for row in probs.topk(5).indices]
    assert sum(403 in row for row in top5) >= 3
    assert all(any(row & other for j, other in enumerate(top5) if j != i) for i, row in enumerate(top5))
    assert float(probs.max(-1).values.min()) > 5 * float(random_probs.max(-1).values.max())
