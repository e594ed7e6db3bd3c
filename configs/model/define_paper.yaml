# The DeFiNe baseline at the same latent count and total width as epio_paper (1024 x 1072).
inherit: epio_paper
kind: define
