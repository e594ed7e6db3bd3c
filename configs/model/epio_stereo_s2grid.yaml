# epio_stereo with the appendix's spherical-grid attention (see epio_small_s2grid).
inherit: epio_stereo
attention: spherical_grid
sphere_grid:
  resolution: 24
