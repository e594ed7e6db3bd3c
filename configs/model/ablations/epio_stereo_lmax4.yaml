# Table 4 ablation: l_max = 4.
inherit: epio_stereo
hidden_irreps: "64x0e+16x1o+8x2e+8x4e"
encoding:
  sh_orders: [1, 2, 4]
