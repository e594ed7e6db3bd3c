"""Pictures of what the model computes, for one input pair of a trained model's task.

* :mod:`~equiperceiver.visualize.inputs`: one evaluation sample of the task as a batch of one.
* :mod:`~equiperceiver.visualize.latents`: the equivariant latents read as functions on the sphere, before
  and after a world rotation (the appendix "Visualization of the Equivariant Latent").
* :mod:`~equiperceiver.visualize.frame`: the predicted canonical frame and the fused point cloud with the
  world frame placed at each input camera in turn (PNG, PLY, GLB).

``equiperceiver visualize latents|frame`` is the command line over these.
"""
