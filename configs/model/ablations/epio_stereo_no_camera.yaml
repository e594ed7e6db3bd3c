# Table 4 ablation: no ray/camera embedding in the tokens (the geometric latent keeps the rotations).
inherit: epio_stereo
encoding:
  kind: none
