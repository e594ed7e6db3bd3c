# Stereo CPU preset: epio_small's latents and attention stack, ImageNet EfficientNet-Lite0 features
# (frozen, projected to 128 channels) and plane-sweep matching costs at the query rays.
inherit: epio_small
backbone:
  kind: efficientnet_lite0
  pretrained: true
  trainable: none
  project: 128
matching:
  hypotheses: 32
  channels: 32
