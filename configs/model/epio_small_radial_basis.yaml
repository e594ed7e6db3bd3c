# EPIO with the normalised-direction + Gaussian radial-basis camera embedding (stable at any scale).
inherit: epio_small
encoding:
  radial: basis
  num_radial: 4
  radial_max: 2.0
