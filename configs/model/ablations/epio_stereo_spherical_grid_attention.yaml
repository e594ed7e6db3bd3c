# Table 4 row beyond the paper's table: the appendix's alternative equivariant attention (conventional
# blocks on the latents' sphere samples, equivariant up to sampling) instead of the equivariant attention.
inherit: epio_stereo_s2grid
