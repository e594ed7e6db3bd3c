# Table 4 ablation: no camera-rotation latent (the initial l > 0 latents are zero instead of G_l of the
# input cameras' rotations); the tokens keep their ray/camera embeddings.
inherit: epio_stereo
geometric_latent: false
