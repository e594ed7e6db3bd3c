"""Depth for posed images from a trained stereo checkpoint: ``equiperceiver.load(...)`` and its
:class:`DepthPredictor`.

The model is rebuilt by :func:`~equiperceiver.train.trained.load_trained` (the checkpoint names its task by
registered name, never a folder to import; ``task=PATH`` is the user's explicit choice; the checkpoint's
format version is checked). Each pair of views is resized the way the model was trained: squeezed to the
checkpoint's model size (intrinsics scaled per axis, so every pixel keeps its ray; the model was trained on
squeezed photos, not letterboxed ones): ``inference.size`` where ``export --size`` recorded it (a model
trained on windows of larger renders, ``task.train_crop``), else the training size
``run.task.data.height/width``; through the task's own evaluation path
(:func:`~equiperceiver.data.transforms.resize_views`, ``task.collate``, ``task.predict``). The task returns
z-depth for both views (``prediction["depth"] (B, 2, h, w)``), upsampled back (bilinear, pixel centres
aligned). With ``inference.query_stride`` n (``export --query-stride``) the decoder is asked for the centres
of n x n blocks of the model size only, ``(B, 2, h/n, w/n)``, upsampled the same way: the decoder's cost
falls about n^2-fold (its features are at 1/4 of the model size; what the stride costs in accuracy is
``benchmarks/query_stride.py``'s table). A view paired with several partners gets the per-pixel median of
its depths; the refinement (:meth:`DepthPredictor.refine_views`, on by default in ``predict_depth``) then
matches each view against all of them at the images' resolution.

Confidence: when the task's ``predict`` also returns ``"confidence" (B, 2, h, w)`` in (0, 1] (higher = more
reliable), it is resized like the depth; over several partners a view gets the per-pixel *mean* confidence
(the median depth need not be any one partner's depth). Refined (the default of ``predict_depth``), a view's
confidence is that of the refined depth, :func:`refined_confidence`: the mean of the refinement's match
weight at the images' resolution and the model's confidence. Without a model confidence, confidence is
None.

Scale: ``metres_per_unit`` shows the model the poses in metres (translations multiplied by it); the returned
depth is mapped back into the poses' units (divided by it).

Resolutions: each pair can be predicted at several model resolutions, the model size times each factor
of ``resolutions`` (rounded to multiples of 8), keeping the per-pixel median depth (mean confidence) over
them. ``resolutions="auto"`` takes the checkpoint's own ``inference.resolutions`` (``equiperceiver export
--resolutions`` writes it; the shipped EPIO records 1), else the model size alone. ``reconstruct`` and
``predict`` use ``auto``; the API's default is one forward pass at the model size.
``benchmarks/stereo_resolutions.py`` measures each size and the median on held-out photo-like pairs.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from equiperceiver.containers import Views
from equiperceiver.data.transforms import check_image_size
from equiperceiver.predict.pairs import DEFAULT_PARTNERS
from equiperceiver.predict.resolutions import check_query_stride, check_resolutions, model_sizes


@dataclass(kw_only=True)
class PairPrediction:
    """One pair ``(i, j)``: ``depth (2, H, W)`` z-depth of views i and j at the views' size (views' units);
    ``confidence (2, H, W)`` in (0, 1], or None when the model has no confidence output."""

    depth: np.ndarray
    confidence: np.ndarray | None = None


@dataclass(kw_only=True)
class DepthPrediction:
    """``depth (V, H, W)`` z-depth per view at the input size, in the poses' units; ``confidence (V, H, W)``
    in (0, 1] or None (model without confidence); numpy for numpy images, torch (on the images' device) for
    torch. ``pairs``: the view pairs ``(i, j)`` that were predicted."""

    depth: np.ndarray | torch.Tensor
    confidence: np.ndarray | torch.Tensor | None
    pairs: list[tuple[int, int]]


def load(
    name_or_path: str | Path,
    *,
    device: str = "auto",
    task: str | Path | None = None,
    query_stride: int | None = None,
) -> DepthPredictor:
    """A :class:`DepthPredictor` for a shipped model (``pretrained:stereo-epio``), a run folder or a
    checkpoint folder.

    ``device``: ``auto`` (CUDA when available), ``cpu``, ``cuda[:N]`` or ``mps``. ``task``: a task folder you
    trust to use instead of the checkpoint's registered task name. ``query_stride``: decode the depth at the
    centres of n x n blocks of the model size (1, 2, 4 or 8) instead of the checkpoint's recorded
    ``inference.query_stride`` (else the task's evaluation stride, 1 for the stereo task). Raises
    CheckpointError (a ValueError) naming the file for a checkpoint that cannot be used (wrong format
    version, missing training size, weights that do not fit).
    """
    from equiperceiver.devices import choose_device
    from equiperceiver.train.trained import load_trained

    if query_stride is not None:
        check_query_stride(query_stride, "query_stride")  # before anything loads
    chosen = choose_device(device, key="device")
    return DepthPredictor(load_trained(name_or_path, task=task), device=chosen, query_stride=query_stride)


class DepthPredictor:
    """Stereo depth from a trained checkpoint. Attributes: ``path`` (checkpoint folder), ``saved`` (its
    config.yaml), ``spec``/``task`` (the task), ``model`` (eval mode, on ``device``), ``size`` ``(h, w)`` the
    model size (``inference.size``, else the training resolution), ``query_stride`` (the depth is decoded
    at the centres of n x n blocks of the model size: ``load``'s, else ``inference.query_stride``, else the
    task's evaluation stride), ``resolutions`` the checkpoint's recommended model resolutions (``"auto"``),
    ``model_kind``."""

    def __init__(self, trained, *, device: torch.device, query_stride: int | None = None):
        from equiperceiver.errors import CheckpointError
        from equiperceiver.train.checkpoint import CONFIG_FILE

        self.path, self.saved, self.spec, self.task = trained.path, trained.saved, trained.spec, trained.task
        data = (trained.saved["run"].get("task") or {}).get("data") or {}
        if "height" not in data or "width" not in data:
            raise CheckpointError(
                f"{self.path / CONFIG_FILE}: the checkpoint's config has no "
                "run.task.data.height/width (training resolution)"
            )
        inference = trained.saved.get("inference") or {}
        self.size = (int(data["height"]), int(data["width"]))
        if "size" in inference:  # the network's input size where it trained on windows of larger renders
            try:
                self.size = check_image_size(tuple(inference["size"]))
            except (TypeError, ValueError):
                raise CheckpointError(
                    f"{self.path / CONFIG_FILE}: inference.size: expected [height, width], multiples of 8 "
                    f"of at least 32, got {inference['size']!r}"
                ) from None
        where = "query_stride"  # the caller's
        if query_stride is not None:
            check_query_stride(query_stride, where)
        elif "query_stride" in inference:  # the recorded one
            where = f"{self.path / CONFIG_FILE}: inference.query_stride"
            try:
                query_stride = check_query_stride(inference["query_stride"], where)
            except ValueError as err:
                raise CheckpointError(str(err)) from None
        self.query_stride = self._query_stride(query_stride, where)
        chosen = inference.get("resolutions", [1.0])
        try:
            self.resolutions = check_resolutions(chosen)
        except ValueError:
            raise CheckpointError(
                f"{self.path / CONFIG_FILE}: inference.resolutions: expected a list of positive numbers, "
                f"got {chosen!r}"
            ) from None
        self.device = torch.device(device)
        self.model = trained.model.to(self.device).eval()
        self.model_kind = trained.saved["model"].get("kind", "?")

    def _query_stride(self, stride: int | None, where: str) -> int:
        """The stride of the task's depth evaluation (the depth toolkit's ``DepthEvaluation``: its queries
        are the centres of ``stride x stride`` blocks of each model size, which every model size of
        :func:`model_sizes`, a multiple of 8, divides), set to ``stride`` unless None; 1 for a task without
        one."""
        import dataclasses

        from equiperceiver.errors import CheckpointError

        evaluation = getattr(self.task, "evaluation", None)
        current = getattr(evaluation, "stride", None)
        strided = dataclasses.is_dataclass(evaluation) and isinstance(current, int)
        current = current if strided else 1
        if stride is None or stride == current:
            return current
        if not strided:
            raise CheckpointError(
                f"{where}: task {self.spec.name} predicts depth without the depth toolkit's DepthEvaluation, "
                f"so its queries have no stride to set (got {stride})"
            )
        self.task.evaluation = dataclasses.replace(evaluation, stride=stride)
        return stride

    def __repr__(self) -> str:
        stride = f", query_stride={self.query_stride}" if self.query_stride != 1 else ""
        return (
            f"DepthPredictor({self.path}, task={self.spec.name}, model={self.model_kind}, "
            f"size={self.size[0]}x{self.size[1]}{stride}, device={self.device})"
        )

    # --- public ----------------------------------------------------------------------------------
    def predict_depth(
        self,
        images,
        K,
        world_from_cam,
        *,
        pairs=None,
        partners: int = DEFAULT_PARTNERS,
        metres_per_unit: float = 1.0,
        resolutions=(1.0,),
        batch_size: int = 4,
        refine: bool = True,
        refine_options=None,
        depth_range=None,
        progress=None,
    ) -> DepthPrediction:
        """Per-view depth (and confidence) of two or more posed images of any size.

        Args:
            images: ``(V, H, W, 3)`` numpy uint8 or float in [0, 1] (or a list of ``(H, W, 3)`` views of
                one size), or ``(V, 3, H, W)`` torch float in [0, 1].
            K: ``(V, 3, 3)`` pinhole intrinsics of the images as given (numpy or torch).
            world_from_cam: ``(V, 4, 4)`` rigid camera-to-world poses, OpenCV axes (numpy or torch).
            pairs: view index pairs ``(i, j)`` to predict; default: each view with up to ``partners`` views
                chosen by pose (nearest centres among cameras looking the same way).
            metres_per_unit: metres per unit of the poses' translations (1: metric poses).
            resolutions: model resolutions as multiples of the training size; with several, each pair's
                depth is the per-pixel median over them (four: ~8x the time); ``"auto"``: the checkpoint's
                recommended ones.
            batch_size: pairs per forward pass; progress: an optional tqdm-like bar (``update(n)`` per pair).
            refine: refine each view's depth at the images' resolution against all its partners
                (:mod:`equiperceiver.stereo.refine`: a plane sweep of classical matching costs around the
                model's depth, aggregated semi-globally; where it is not reliable the model's depth,
                rescaled); False: the model's depth alone.
            refine_options: the refinement's :class:`~equiperceiver.stereo.refine.RefineOptions` (None: its
                defaults, e.g. an 11x11 ZNCC window).
            depth_range: ``(near, far)`` in the poses' units that the refinement searches instead of
                around the model's depth (e.g. the scene's known extent; a model's scale can be far off on
                photos unlike its training data); None: the range a coarse first sweep matches
                (:func:`~equiperceiver.stereo.refine.coarse_bounds`).
        """
        from equiperceiver.predict.inputs import check_pairs, views_from_arrays
        from equiperceiver.predict.pairs import partners_by_pose

        inputs = views_from_arrays(images, K, world_from_cam)
        views = inputs.views
        if pairs is None:
            if not (isinstance(partners, int) and partners >= 1):
                raise ValueError(f"partners: expected a positive integer, got {partners!r}")
            pairs = partners_by_pose(views.cam_from_world.double().numpy(), num=partners).pairs()
        else:
            pairs = check_pairs(pairs, views.num_views)
        if depth_range is not None:
            from equiperceiver.stereo.refine import check_bounds

            depth_range = [check_bounds(depth_range, "depth_range")] * views.num_views
        depth, confidence = self.predict_views(
            views,
            pairs,
            metres_per_unit=metres_per_unit,
            resolutions=resolutions,
            batch_size=batch_size,
            refine=refine,
            refine_options=refine_options,
            depth_bounds=depth_range,
            progress=progress,
        )
        if inputs.torch_out:
            depth = torch.from_numpy(depth).to(inputs.device)
            confidence = None if confidence is None else torch.from_numpy(confidence).to(inputs.device)
        return DepthPrediction(depth=depth, confidence=confidence, pairs=pairs)

    def predict_views(
        self,
        views: Views,
        pairs: list[tuple[int, int]],
        *,
        metres_per_unit: float = 1.0,
        resolutions=(1.0,),
        batch_size: int = 4,
        refine: bool = False,
        refine_options=None,
        depth_bounds=None,
        progress=None,
    ) -> tuple[np.ndarray, np.ndarray | None]:
        """Per view of ``views`` (``V`` unbatched views): the median depth ``(V, H, W)`` over its ``pairs``
        (views' units; 0 for a view in no pair) and the mean confidence ``(V, H, W)`` (None without a
        confidence output); ``refine``: then each view's depth refined against the views it is paired with
        and the confidence of the refined depth (:meth:`refine_views_with_confidence` with
        ``refine_options``; ``depth_bounds`` as there). ``progress``: a tqdm-like
        bar, ``update(n)`` per n pairs."""
        predictions = self.predict_pairs(
            views,
            pairs,
            batch_size=batch_size,
            metres_per_unit=metres_per_unit,
            resolutions=resolutions,
            progress=progress,
        )
        depth, confidence = depth_from_pairs(views.num_views, pairs, predictions)
        if refine:
            depth, confidence = self.refine_views_with_confidence(
                views,
                depth,
                confidence,
                pairs,
                metres_per_unit=metres_per_unit,
                depth_bounds=depth_bounds,
                options=refine_options,
            )
        return depth, confidence

    def refine_views(
        self,
        views: Views,
        depth: np.ndarray,
        pairs: list[tuple[int, int]],
        *,
        metres_per_unit: float = 1.0,
        depth_bounds=None,
        options=None,
        progress=None,
    ) -> np.ndarray:
        """``depth (V, H, W)`` (views' units, e.g. :func:`depth_from_pairs` of the model's pairs) refined at
        the views' size: each view in a pair against all the views it is paired with in ``pairs``
        (:func:`~equiperceiver.stereo.refine.refine_views`), a view in none as it is. In metres (so the
        planes do not depend on the poses' units); ``depth_bounds``: per view ``(near, far)`` in the views'
        units or None (e.g. its sparse points' depths), which the search covers instead of the model's
        range (None: a coarse sweep's); ``options``: a
        :class:`~equiperceiver.stereo.refine.RefineOptions` (None: its defaults); ``progress``: a tqdm-like
        bar (``update(1)`` per view)."""
        refined, _ = self._refine(views, depth, pairs, metres_per_unit, depth_bounds, options, progress)
        return refined

    def refine_views_with_confidence(
        self,
        views: Views,
        depth: np.ndarray,
        confidence: np.ndarray | None,
        pairs: list[tuple[int, int]],
        *,
        metres_per_unit: float = 1.0,
        depth_bounds=None,
        options=None,
        progress=None,
    ) -> tuple[np.ndarray, np.ndarray | None]:
        """:meth:`refine_views` of ``depth``, and the confidence ``(V, H, W)`` of the refined depth:
        :func:`refined_confidence` of the refinement's match weight and the model's ``confidence``
        ``(V, H, W)`` (None stays None: a model without confidence)."""
        refined, weight = self._refine(views, depth, pairs, metres_per_unit, depth_bounds, options, progress)
        return refined, None if confidence is None else refined_confidence(weight, confidence)

    def _refine(self, views, depth, pairs, metres_per_unit, depth_bounds, options, progress):
        """The refined depth ``(V, H, W)`` (views' units) and its match weight ``(V, H, W)`` (0 for a view in
        no pair), as :meth:`refine_views`."""
        from equiperceiver.predict.pairs import partners_of
        from equiperceiver.scenes.normalise import scale_translations
        from equiperceiver.stereo.refine import refine_views

        partners = [sorted(set(row)) for row in partners_of(pairs, views.num_views)]
        poses = scale_translations(views.cam_from_world.double(), metres_per_unit)
        metric = torch.from_numpy(np.ascontiguousarray(depth)).double() * metres_per_unit
        bounds = None
        if depth_bounds is not None:
            bounds = [
                None if b is None else (b[0] * metres_per_unit, b[1] * metres_per_unit) for b in depth_bounds
            ]
        refined, weight = refine_views(
            views.images, views.intrinsics, poses, metric.float(), partners, options, bounds, progress
        )
        return (refined.double() / metres_per_unit).float().numpy(), weight.float().numpy()

    def resolve_resolutions(self, resolutions) -> tuple[float, ...]:
        """``"auto"``: the checkpoint's :attr:`resolutions`; else ``resolutions`` checked, as floats."""
        if isinstance(resolutions, str):
            if resolutions != "auto":
                raise ValueError(f"resolutions: expected 'auto' or a list of numbers, got {resolutions!r}")
            return self.resolutions
        return check_resolutions(resolutions)

    # --- pairs -----------------------------------------------------------------------------------
    def _pair_views(
        self, views: Views, i: int, j: int, metres_per_unit: float, size: tuple[int, int] | None = None
    ) -> Views:
        """Views ``i, j`` squeezed to ``size`` (default: the training size), translations times
        ``metres_per_unit``; depth unknown."""
        from equiperceiver.data.transforms import resize_views
        from equiperceiver.scenes.normalise import scale_translations

        pair = Views(
            images=views.images[[i, j]],
            intrinsics=views.intrinsics[[i, j]],
            cam_from_world=views.cam_from_world[[i, j]],
        )
        size = self.size if size is None else size
        pair = resize_views(pair, size)
        poses = pair.cam_from_world
        if metres_per_unit != 1.0:
            poses = scale_translations(poses.double(), metres_per_unit).to(poses.dtype)
        th, tw = size
        return Views(
            images=pair.images,
            intrinsics=pair.intrinsics,
            cam_from_world=poses,
            depth=torch.zeros(2, th, tw),
            mask=torch.zeros(2, th, tw, dtype=torch.bool),
        )

    @torch.no_grad()
    def predict_pairs(
        self,
        views: Views,
        pairs: list[tuple[int, int]],
        *,
        batch_size: int = 4,
        metres_per_unit: float = 1.0,
        resolutions=(1.0,),
        progress=None,
    ) -> list[PairPrediction]:
        """Per pair ``(i, j)``: z-depth (and confidence, if the model has it) of views i and j at the views'
        size.

        The model sees the poses with translations times ``metres_per_unit``; depth comes back in the views'
        units. With several ``resolutions`` each pair is predicted at every model size of :func:`model_sizes`
        and gets the per-pixel median depth and mean confidence over them (the model alone: refined depth
        is :meth:`refine_views` of the views' depth).
        """
        if not (np.isfinite(metres_per_unit) and metres_per_unit > 0):
            raise ValueError(f"metres_per_unit: expected a positive number, got {metres_per_unit!r}")
        if not (isinstance(batch_size, int) and batch_size >= 1):
            raise ValueError(f"batch_size: expected a positive integer, got {batch_size!r}")
        if not pairs:
            raise ValueError("pairs: expected at least one pair of views")
        sizes = model_sizes(self.size, self.resolve_resolutions(resolutions))
        out = []
        for start in range(0, len(pairs), batch_size):
            chunk = pairs[start : start + batch_size]
            per_size = [self._predict_chunk(views, chunk, start, metres_per_unit, size) for size in sizes]
            for found in zip(*per_size):  # one pair's predictions at every size
                if len(found) == 1:
                    pair = found[0]
                else:
                    depth, confidence = median_depth_mean_confidence(
                        [p.depth for p in found], [p.confidence for p in found]
                    )
                    pair = PairPrediction(depth=depth, confidence=confidence)
                out.append(pair)
            if progress is not None:
                progress.update(len(chunk))
        return out

    def _predict_chunk(
        self,
        views: Views,
        chunk: list[tuple[int, int]],
        start: int,
        metres_per_unit: float,
        size: tuple[int, int],
    ) -> list[PairPrediction]:
        """The pairs of ``chunk`` (one forward pass) with the model at ``size``, back at the views' size."""
        h, w = views.image_size
        samples = [
            {"views": self._pair_views(views, i, j, metres_per_unit, size), "index": start + k}
            for k, (i, j) in enumerate(chunk)
        ]
        batch = self.task.collate(samples)
        batch["views"] = batch["views"].to(self.device)
        prediction = self.task.predict(self.model, batch)
        if "depth" not in prediction:
            raise ValueError(
                f"task {self.spec.name} of {self.path} predicts no 'depth' (keys: "
                f"{sorted(prediction)}): depth prediction needs a depth task such as stereo_depth"
            )
        depth = prediction["depth"].float().cpu() / metres_per_unit  # (B, 2, h', w') z-depth, views' units
        depth = F.interpolate(depth, size=(h, w), mode="bilinear", align_corners=False).numpy()
        confidence = prediction.get("confidence")
        if confidence is not None:
            confidence = F.interpolate(
                confidence.float().cpu(), size=(h, w), mode="bilinear", align_corners=False
            )
            confidence = confidence.clamp(0.0, 1.0).numpy()
        return [
            PairPrediction(depth=d, confidence=None if confidence is None else confidence[k])
            for k, d in enumerate(depth)
        ]


def depth_from_pairs(
    num_views: int, pairs: list[tuple[int, int]], predictions: list[PairPrediction]
) -> tuple[np.ndarray, np.ndarray | None]:
    """Per view over its pairs: the per-pixel median depth ``(V, H, W)`` (0 if none) and the per-pixel mean
    confidence ``(V, H, W)`` (0 if none; None when the predictions carry no confidence)."""
    per_view: list[list[np.ndarray]] = [[] for _ in range(num_views)]
    per_view_conf: list[list[np.ndarray]] = [[] for _ in range(num_views)]
    has_confidence = all(p.confidence is not None for p in predictions)
    for pair, p in zip(pairs, predictions):
        for k, v in enumerate(pair):
            per_view[v].append(p.depth[k])
            if has_confidence:
                per_view_conf[v].append(p.confidence[k])
    shape = predictions[0].depth.shape[1:]
    out = np.zeros((num_views,) + shape, dtype=np.float32)
    conf = np.zeros((num_views,) + shape, dtype=np.float32) if has_confidence else None
    for v, maps in enumerate(per_view):
        if maps:
            out[v], c = median_depth_mean_confidence(maps, per_view_conf[v] if has_confidence else None)
            if conf is not None:
                conf[v] = c
    return out, conf


def refined_confidence(weight: np.ndarray, confidence: np.ndarray) -> np.ndarray:
    """The confidence of a refined depth map: the mean of the refinement's match weight (1 for a distinct,
    good match that a partner agrees with, 0 where the model's depth was kept) and the model's own
    ``confidence``, both ``(V, H, W)`` in [0, 1]. Ranked by it, the most confident pixels of a refined depth
    are the matched ones, ordered among themselves by the model (``benchmarks/refined_confidence.py``)."""
    return (0.5 * (np.asarray(weight, np.float32) + np.asarray(confidence, np.float32))).astype(np.float32)


def median_depth_mean_confidence(depths: list[np.ndarray], confidences: list | None):
    """Several estimates of one depth map: the per-pixel median depth, and the per-pixel mean confidence
    (None when ``confidences`` is None or holds a None: the median depth need not be any one estimate's)."""
    depth = np.median(np.stack(depths), axis=0)
    if confidences is None or any(c is None for c in confidences):
        return depth, None
    return depth, np.mean(np.stack(confidences), axis=0)
