# Table 4 ablation: l_max = 1.
inherit: epio_stereo
hidden_irreps: "64x0e+16x1o"
encoding:
  sh_orders: [1]
