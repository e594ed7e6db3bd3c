# epio_small with the appendix's spherical-grid attention: the type-l latents read as spherical-harmonic
# coefficients, conventional transformer blocks on their samples (e3nn's 24 x 23 grid), the forward transform
# back to irreps. Equivariant up to sampling (docs/visualize.md has the measured errors and cost).
inherit: epio_small
attention: spherical_grid
sphere_grid:
  resolution: 24
