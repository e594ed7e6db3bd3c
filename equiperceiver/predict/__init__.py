"""Depth for your own posed images: :func:`load` a trained stereo model, then ``predict_depth(images, K, world_from_cam)``.

``predictor.py`` the loader and predictor (pairs resized the way the model was trained, the per-view median over
partners); ``inputs.py`` checks of numpy/torch inputs; ``pairs.py`` partner choice and ``--pairs`` files;
``cameras.py`` the ``predict`` command's ``cameras.json``; ``write.py`` its per-view output files.
"""

from equiperceiver.predict.predictor import DepthPrediction, DepthPredictor, load

__all__ = ["DepthPrediction", "DepthPredictor", "load"]
