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
