"""Depth for your own posed images: :func:`load` a trained stereo model, then
``predict_depth(images, K, world_from_cam)``.


``predictor.py`` the loader and predictor (pairs resized the way the model was trained, the per-view median
over partners, then the refinement against them); ``RefineOptions`` / ``refine_options`` the refinement's
settings; ``inputs.py`` checks of numpy/torch inputs; ``pairs.py`` partner choice and ``--pairs`` files;
``cameras.py`` the ``predict`` command's ``cameras.json``; ``pipeline.py`` and ``write.py`` the command's flow
and per-view files. Built on :mod:`equiperceiver.scenes` (inputs, partners, scale, fusion, per-view files);
:mod:`equiperceiver.reconstruct` builds on this package, never the other way. Names are imported on first
use (the CLI's ``--help`` does not load torch).
"""

__all__ = ["DepthPrediction", "DepthPredictor", "RefineOptions", "load", "refine_options"]

#: the refinement's settings (``predict_depth(refine_options=...)``), from :mod:`equiperceiver.stereo.refine`
_REFINE = {"RefineOptions", "refine_options"}


def __getattr__(name: str):
    if name in _REFINE:
        from equiperceiver.stereo import refine

        return getattr(refine, name)
    if name in __all__:
        from equiperceiver.predict import predictor

        return getattr(predictor, name)
    raise AttributeError(f"module 'equiperceiver.predict' has no attribute {name!r}")
