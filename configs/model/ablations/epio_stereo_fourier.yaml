# Table 4 ablation: Fourier features of the centred coordinates instead of SH (breaks equivariance).
inherit: epio_stereo
encoding:
  kind: fourier
