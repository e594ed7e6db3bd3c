# DeFiNe at the latent count and width of epio_small.
inherit: epio_small
kind: define
