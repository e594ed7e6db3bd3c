# The default CPU EPIO model (what `model=epio` selects): epio_small.
inherit: epio_small
