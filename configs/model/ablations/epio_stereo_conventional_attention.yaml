# Table 4 ablation: conventional attention blocks on the flattened irrep features (breaks equivariance).
inherit: epio_stereo
attention: conventional
