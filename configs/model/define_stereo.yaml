# DeFiNe at the size, backbone and matching costs of epio_stereo.
inherit: epio_stereo
kind: define
