# CPU preset: trains in minutes on 2 cores. Same structure as the paper, smaller everywhere.
kind: epio
backbone:
  widths: [16, 32, 48, 64]
  blocks_per_stage: 1
  norm: group
num_latents: 64
hidden_irreps: "64x0e+16x1o+8x2e+8x4e+8x8e"
num_self_attention: 2
cross_heads: 1
self_heads: 8
max_tokens: 1024
encoding:
  kind: sh
  sh_orders: [1, 2, 4, 8]
decoder:
  width: 128
