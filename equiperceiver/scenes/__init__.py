"""Posed scenes: a set of photos with cameras (a COLMAP model, or files with their poses) and what is
measured on them, shared by :mod:`equiperceiver.predict` and :mod:`equiperceiver.reconstruct` (which build on
this layer; nothing here imports either of them).

* ``inputs.py``: where the model and the images are (SfM for a bare folder of photos); the registered views.
* ``selection.py``: partner views by co-visibility of the sparse points, then by pose.
* ``normalise.py``: the scale a depth model sees the poses at (guessed or given metres).
* ``scale.py``: the scale of depth maps, measured on the sparse points.
* ``agreement.py``: per-view agreement of depth with the sparse points.
* ``depth_files.py``: depth maps from files (ground truth beside the images, COLMAP's dense maps, read by
  ``colmap_array.py``).
* ``fusion.py``: depth maps lifted to world points and fused into one cloud.
* ``outputs.py``: the per-view files (stems, depth and confidence PNGs); ``ply.py``: PLY files through Open3D,
  checked on disk.
"""
