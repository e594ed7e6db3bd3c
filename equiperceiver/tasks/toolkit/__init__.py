"""Building blocks for task authors (import the modules directly):

* :mod:`~equiperceiver.tasks.toolkit.camera_sets`: camera-set datasets (``CameraSetData``, ``camera_sets``,
  ``InputsAndTarget``);
* :mod:`~equiperceiver.tasks.toolkit.depth_task`: ``DepthTask``, the depth tasks' base, re-exporting the
  depth helpers by job: :mod:`~equiperceiver.tasks.toolkit.depth_rays` (training rays from posed depth
  maps), :mod:`~equiperceiver.tasks.toolkit.depth_losses` (log-L1, Laplace NLL),
  :mod:`~equiperceiver.tasks.toolkit.depth_evaluation` (``DepthEvaluation``: dense prediction, metrics,
  reference) and :mod:`~equiperceiver.tasks.toolkit.depth_previews` (PNGs);
* :mod:`~equiperceiver.tasks.toolkit.predict_batches`: a task's predictions over a dataset, batch by batch
  (for ``Task.dataset_report``);
* :mod:`~equiperceiver.tasks.toolkit.camera_jitter`: DeFiNe's canonical camera jittering;
* :mod:`~equiperceiver.tasks.toolkit.correspondence_loss`: the pose task's dense correspondence loss;
* :mod:`~equiperceiver.tasks.toolkit.seeding`: per-sample random generators (``keyed_generator``).
"""
