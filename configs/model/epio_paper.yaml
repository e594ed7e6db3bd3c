# EPIO at the paper's sizes (appendix "Network Architecture"): ResNet-18 960-d features,
# SH orders [1, 2, 4, 8], 1024 latents with 512 scalar channels, 8 self-attention layers (8 heads).
# Hidden types: the paper's channel counts [512, 64, 32, 8] on types 0, 1, 2, 4, plus 8 channels of
# type 8 so that the l = 8 ray/camera embedding has a partner in the latents (see README).
kind: epio
backbone:
  widths: [64, 128, 256, 512]
num_latents: 1024
hidden_irreps: "512x0e+64x1o+32x2e+8x4e+8x8e"
num_self_attention: 8
cross_heads: 1
self_heads: 8
encoding:
  kind: sh
  sh_orders: [1, 2, 4, 8]
decoder:
  width: 512
  num_heads: 1
