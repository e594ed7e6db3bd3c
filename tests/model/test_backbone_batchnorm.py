"""The pretrained EfficientNet-Lite0 backbone keeps its ImageNet BatchNorm statistics from construction on:
a freshly built model (never switched with .train()/.eval()) must not update them on a forward pass."""

import torch

from equiperceiver.model.backbone import EfficientNetLiteFeatures


def test_fresh_backbone_keeps_its_batchnorm_statistics():
    backbone = EfficientNetLiteFeatures(pretrained=True, trainable="none")
    before = {k: v.clone() for k, v in backbone.state_dict().items() if "running" in k}
    backbone(torch.rand(2, 3, 32, 32))
    after = backbone.state_dict()
    assert before and all(torch.equal(v, after[k]) for k, v in before.items())
