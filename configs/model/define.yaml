# The default CPU DeFiNe baseline (what `model=define` selects): define_small.
inherit: define_small
