# Table 4 ablation: the appendix EquiDecoder instead of the canonical frame.
inherit: epio_small
decoder:
  kind: equivariant
