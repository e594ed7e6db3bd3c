"""Building blocks for task authors (import the modules directly):

* :mod:`~equiperceiver.tasks.toolkit.camera_sets`: camera-set datasets (``CameraSetData``, ``camera_sets``,
  ``InputsAndTarget``);
* :mod:`~equiperceiver.tasks.toolkit.depth_task`: depth rays, losses and ``DepthEvaluation`` / ``DepthTask``;
* :mod:`~equiperceiver.tasks.toolkit.camera_jitter`: DeFiNe's canonical camera jittering;
* :mod:`~equiperceiver.tasks.toolkit.seeding`: per-sample random generators (``keyed_generator``).
"""
