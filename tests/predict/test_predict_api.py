"""`equiperceiver.load(...).predict_depth(...)`: the shipped stereo model on a rendered pair at a size it was
not trained at (120x160; it trains at 192x256 and 0.75, 0.5 of that) gives the task's own evaluation path's
depth, for numpy and torch inputs, for three views (the per-pixel median over partners), and refuses bad
inputs and checkpoints in one line."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
import torch
import torch.nn.functional as F

import equiperceiver
from equiperceiver.containers import Views
from equiperceiver.data.synthetic.dataset import SyntheticDataset
from equiperceiver.data.synthetic.generate import photo_synth_config
from equiperceiver.data.transforms import resize_views
from equiperceiver.metrics import depth_metrics
from equiperceiver.predict.inputs import views_from_arrays
from equiperceiver.stereo.refine import RefineOptions
from equiperceiver.testing import partner_shift
from equiperceiver.train.checkpoint import (
    FORMAT_VERSION,
    MANIFEST_FILE,
    CheckpointError,
)

SIZE = (120, 160)


@pytest.fixture(scope="module")
def predictor():
    return equiperceiver.load("pretrained:stereo-epio", device="cpu")


@pytest.fixture(scope="module")
def scene():
    """Three views of a scene no shipped model trained on; views 0 and 1 are the stereo pair."""
    return SyntheticDataset(
        config=photo_synth_config(height=SIZE[0], width=SIZE[1], num_extra_views=1),
        num_scenes=1,
        seed=987_700,
    )[0]


def _arrays(views: Views):
    return views.images.permute(0, 2, 3, 1).numpy(), views.intrinsics.numpy(), views.world_from_cam.numpy()


def _task_evaluation(predictor, views: Views):
    """The task's own path: the pair squeezed to the training size, task.predict, depth upsampled back."""
    small = resize_views(
        Views(images=views.images, intrinsics=views.intrinsics, cam_from_world=views.cam_from_world),
        predictor.size,
    )
    h, w = predictor.size
    small = Views(
        images=small.images,
        intrinsics=small.intrinsics,
        cam_from_world=small.cam_from_world,
        depth=torch.zeros(2, h, w),
        mask=torch.zeros(2, h, w, dtype=torch.bool),
    )
    with torch.no_grad():
        pred = predictor.task.predict(predictor.model, predictor.task.collate([{"views": small, "index": 0}]))
    up = {
        k: F.interpolate(pred[k], size=views.image_size, mode="bilinear", align_corners=False)[0].numpy()
        for k in ("depth", "confidence")
    }
    return up["depth"], up["confidence"]


def test_predict_depth_matches_the_task_evaluation_at_another_size(predictor, scene):
    pair = scene.select([0, 1])
    out = predictor.predict_depth(*_arrays(pair), refine=False)  # the model alone: the task's evaluation
    assert isinstance(out.depth, np.ndarray) and out.depth.shape == (2, *SIZE) and out.pairs == [(0, 1)]
    # the task path on the views the API makes of the arrays (it inverts world_from_cam: the same float32
    # poses, not ones that differ from pair.cam_from_world by rounding)
    ref_depth, ref_conf = _task_evaluation(predictor, views_from_arrays(*_arrays(pair)).views)
    np.testing.assert_allclose(out.depth, ref_depth, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(out.confidence, ref_conf, rtol=1e-5, atol=1e-6)
    assert ((out.confidence > 0) & (out.confidence <= 1)).all()
    # and it is depth: better than the training set's median depth as a constant, at the input resolution,
    # with the refinement too (the default)
    refined = predictor.predict_depth(*_arrays(pair))
    median = predictor.saved["train_statistics"]["median_depth"]
    for v in range(2):
        gt, valid = pair.depth[v], pair.mask[v]
        constant = depth_metrics(torch.full_like(gt, median), gt, valid)["abs_rel"]
        for found in (out, refined):
            assert depth_metrics(torch.from_numpy(found.depth[v]), gt, valid)["abs_rel"] < 0.8 * constant


def test_numpy_and_torch_inputs_agree(predictor, scene):
    pair = scene.select([0, 1])
    images, k, pose = _arrays(pair)
    as_uint8 = (images * 255).round().astype(np.uint8)
    from_numpy = predictor.predict_depth(as_uint8, k, pose)
    from_torch = predictor.predict_depth(
        torch.from_numpy(as_uint8).permute(0, 3, 1, 2).float() / 255.0,
        torch.from_numpy(k),
        torch.from_numpy(pose),
    )
    assert isinstance(from_torch.depth, torch.Tensor) and isinstance(from_torch.confidence, torch.Tensor)
    assert from_torch.depth.shape == (2, *SIZE)
    np.testing.assert_allclose(from_torch.depth.numpy(), from_numpy.depth, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(from_torch.confidence.numpy(), from_numpy.confidence, rtol=1e-5, atol=1e-6)


def test_three_views_take_the_median_over_partners_then_refine_against_both(predictor, scene):
    """The model's depth of a view is the median over its pairs; the refined depth matches each view against
    both partners at once (``stereo.refine.refine_views`` of that median, in metres), and its confidence is
    the mean of that refinement's match weight and the model's confidence."""
    from equiperceiver.predict.inputs import views_from_arrays
    from equiperceiver.stereo.refine import refine_views

    images, k, pose = _arrays(scene)
    model = predictor.predict_depth(images, k, pose, refine=False)  # 2 partners each: all three pairs
    assert model.depth.shape == (3, *SIZE) and model.pairs == [(0, 1), (0, 2), (1, 2)]
    a = predictor.predict_depth(images[[0, 1]], k[[0, 1]], pose[[0, 1]], refine=False).depth[0]
    b = predictor.predict_depth(images[[0, 2]], k[[0, 2]], pose[[0, 2]], refine=False).depth[0]
    np.testing.assert_allclose(model.depth[0], (a + b) / 2, rtol=1e-5, atol=1e-6)  # median of two = mean
    out = predictor.predict_depth(images, k, pose)
    views = views_from_arrays(images, k, pose).views  # as predict_depth reads them
    expected, weight = refine_views(
        views.images,
        views.intrinsics,
        views.cam_from_world.double(),
        torch.from_numpy(model.depth),
        [[1, 2], [0, 2], [0, 1]],
    )
    np.testing.assert_allclose(out.depth, expected.numpy(), rtol=1e-5, atol=1e-6)
    assert not np.allclose(out.depth, model.depth, rtol=1e-3)
    # the refined depth's confidence: the mean of the match weight and the model's confidence
    np.testing.assert_allclose(out.confidence, (weight.numpy() + model.confidence) / 2, rtol=1e-5, atol=1e-6)
    assert ((out.confidence > 0) & (out.confidence <= 1)).all()
    assert not np.allclose(out.confidence, model.confidence, atol=1e-2)
    one = predictor.predict_depth(images, k, pose, partners=1)
    assert all(any(v in p for p in one.pairs) for v in range(3)) and len(one.pairs) < 3
    # metres_per_unit: poses in centimetres give the same depth in centimetres
    cm = pose.copy()
    cm[:, :3, 3] *= 100.0
    scaled = predictor.predict_depth(images[:2], k[:2], cm[:2], metres_per_unit=0.01, refine=False)
    np.testing.assert_allclose(
        scaled.depth / 100.0,
        predictor.predict_depth(images[:2], k[:2], pose[:2], refine=False).depth,
        rtol=1e-4,
    )
    # refined (in metres either way): the same to float32 rounding, which can move a pixel's match to a
    # neighbouring plane where two planes' costs tie, i.e. by at most one plane (plane_step_px) in the partner
    scaled = predictor.predict_depth(images[:2], k[:2], cm[:2], metres_per_unit=0.01).depth / 100.0
    metres = predictor.predict_depth(images[:2], k[:2], pose[:2]).depth
    change = np.abs(scaled - metres) / metres
    shift = partner_shift(scaled, metres, k[:2], np.linalg.inv(pose[:2]))
    assert np.median(change) <= 1e-5 and shift <= RefineOptions().plane_step_px, (np.median(change), shift)


@pytest.mark.parametrize(
    "change, message",
    [
        (lambda i, k, p: (i[:1], k[:1], p[:1]), r"images: expected two or more views, got 1"),
        (
            lambda i, k, p: (i, k[0], p),
            r"K: expected \(V, 3, 3\) = \(2, 3, 3\) for 2 images, got shape \(3, 3\)",
        ),
        (
            lambda i, k, p: (i, k, p * np.array([2.0, 2.0, 2.0, 1.0])[:, None]),  # scaled: not rigid
            r"world_from_cam\[0\]: pose is not a rotation",
        ),
        (lambda i, k, p: (i * 255.0, k, p), r"images: float images must lie in \[0, 1\]"),
        (lambda i, k, p: (i.transpose(0, 3, 1, 2), k, p), r"images: expected a numpy array \(V, H, W, 3\)"),
        (lambda i, k, p: (i, -k, p), r"K\[0\]: focal length must be positive"),
    ],
)
def test_bad_inputs_are_one_line_errors(predictor, scene, change, message):
    with pytest.raises(ValueError, match=message) as err:
        predictor.predict_depth(*change(*_arrays(scene.select([0, 1]))))
    assert "\n" not in str(err.value)


def test_bad_pairs_and_cameras(predictor, scene):
    images, k, pose = _arrays(scene)
    with pytest.raises(ValueError, match=r"pairs: views \[2\] are in no pair"):
        predictor.predict_depth(images, k, pose, pairs=[(0, 1)])
    with pytest.raises(ValueError, match=r"pairs\[0\]: expected two different view indices"):
        predictor.predict_depth(images, k, pose, pairs=[(1, 1)])
    same = np.repeat(pose[:1], 2, axis=0)
    with pytest.raises(ValueError, match=r"world_from_cam\[0\]: every other camera has the same centre"):
        predictor.predict_depth(images[:2], k[:2], same)


def test_wrong_checkpoint_format_version_is_one_line(tmp_path):
    folder = tmp_path / "ckpt"
    shutil.copytree(equiperceiver.load("pretrained:stereo-epio", device="cpu").path, folder)
    manifest = json.loads((folder / MANIFEST_FILE).read_text())
    manifest["format_version"] = FORMAT_VERSION + 1
    (folder / MANIFEST_FILE).write_text(json.dumps(manifest))
    with pytest.raises(CheckpointError) as err:
        equiperceiver.load(folder, device="cpu")
    assert str(err.value) == (
        f"{folder / MANIFEST_FILE}: checkpoint format version {FORMAT_VERSION + 1}, this "
        f"equiperceiver reads version {FORMAT_VERSION} "
        "(written by a newer equiperceiver: upgrade it)"
    )


def test_checkpoints_record_their_format_version(tmp_path):
    from equiperceiver.train.checkpoint import save_checkpoint

    save_checkpoint(tmp_path / "c", model=torch.nn.Linear(2, 2), config={"task": "x", "model": {}, "run": {}})
    assert json.loads((tmp_path / "c" / MANIFEST_FILE).read_text())["format_version"] == FORMAT_VERSION


def test_import_is_cheap():
    import subprocess
    import sys

    code = "import sys, equiperceiver; assert 'torch' not in sys.modules; print(callable(equiperceiver.load))"
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=False)
    assert done.returncode == 0 and done.stdout.strip() == "True", done.stderr


def test_model_sizes_round_to_multiples_of_8_and_refuse_bad_factors():
    from equiperceiver.predict.resolutions import model_sizes

    assert model_sizes((96, 128), (1, 1.25, 1.5, 1.75)) == [(96, 128), (120, 160), (144, 192), (168, 224)]
    assert model_sizes((96, 128), (0.01,)) == [(8, 8)]
    for bad in [(), (0.0,), (-1.0,), (float("nan"),), (True,), ("1",)]:
        with pytest.raises(ValueError, match=r"resolutions: expected one or more positive numbers"):
            model_sizes((96, 128), bad)


def test_several_resolutions_give_the_per_pixel_median(predictor, scene):
    pair = scene.select([0, 1])
    factors = (1.0, 1.25, 1.5)
    singles = [predictor.predict_pairs(pair, [(0, 1)], resolutions=(f,))[0] for f in factors]
    # each size really is a different forward pass
    assert np.abs(singles[0].depth - singles[2].depth).max() > 1e-3
    both = predictor.predict_pairs(pair, [(0, 1)], resolutions=factors)[0]
    np.testing.assert_allclose(both.depth, np.median(np.stack([s.depth for s in singles]), axis=0), rtol=1e-6)
    np.testing.assert_allclose(
        both.confidence, np.mean(np.stack([s.confidence for s in singles]), axis=0), rtol=1e-6
    )
    with pytest.raises(ValueError, match=r"resolutions: expected 'auto' or a list of numbers, got 'best'"):
        predictor.predict_pairs(pair, [(0, 1)], resolutions="best")


def test_multi_resolution_depth_is_invariant_to_the_world_frame(predictor, scene):
    """Every size is the invariant model, so the median is too, and so is the refinement of it; DeFiNe +
    CCJ (absolute coordinates) is the control that must change."""
    from equiperceiver.geometry.se3 import random_se3

    images, k, pose = _arrays(scene.select([0, 1]))
    g = random_se3(1, generator=torch.Generator().manual_seed(3), translation_scale=2.0)[0].double().numpy()
    moved = (g @ pose.astype(np.float64)).astype(np.float32)
    control = equiperceiver.load("pretrained:stereo-define-ccj", device="cpu")
    for model, invariant in ((predictor, True), (control, False)):
        a = model.predict_depth(images, k, pose, resolutions=(1.0, 1.5)).depth
        b = model.predict_depth(images, k, moved, resolutions=(1.0, 1.5)).depth
        change = np.abs(a - b) / a
        if invariant:  # to float32 rounding; a rounding flip moves a match by one plane at most
            shift = partner_shift(a, b, k, np.linalg.inv(pose))
            assert np.median(change) < 1e-5 and shift <= RefineOptions().plane_step_px, shift
        else:
            assert np.median(change) > 1e-2
            assert partner_shift(a, b, k, np.linalg.inv(pose)) > RefineOptions().plane_step_px


def _copied_checkpoint(predictor, folder):
    """A copy of ``predictor``'s checkpoint at ``folder`` and its config.yaml as a dict."""
    import yaml

    from equiperceiver.train.checkpoint import CONFIG_FILE

    shutil.copytree(predictor.path, folder)
    return folder, yaml.safe_load((folder / CONFIG_FILE).read_text())


def _rewrite_config(folder, config: dict) -> None:
    """``config`` written as the checkpoint's config.yaml, its manifest renewed."""
    import yaml

    from equiperceiver.train.checkpoint import CONFIG_FILE, _write_manifest

    (folder / CONFIG_FILE).write_text(yaml.safe_dump(config, sort_keys=False))
    _write_manifest(folder)


def test_auto_takes_the_checkpoints_recorded_resolutions(tmp_path, predictor, scene):
    from equiperceiver.train.checkpoint import CONFIG_FILE

    assert predictor.resolutions == (1.0,)  # the shipped EPIO records one pass (measured)
    folder, config = _copied_checkpoint(predictor, tmp_path / "ckpt")
    config["inference"] = {"resolutions": [1.0, 0.75]}
    _rewrite_config(folder, config)
    recorded = equiperceiver.load(folder, device="cpu")
    assert recorded.resolutions == (1.0, 0.75)
    pair = scene.select([0, 1])
    auto = recorded.predict_pairs(pair, [(0, 1)], resolutions="auto")[0].depth
    given = recorded.predict_pairs(pair, [(0, 1)], resolutions=(1.0, 0.75))[0].depth
    one = recorded.predict_pairs(pair, [(0, 1)], resolutions=(1.0,))[0].depth
    np.testing.assert_array_equal(auto, given)
    assert not np.array_equal(auto, one)

    del config["inference"]
    _rewrite_config(folder, config)
    assert equiperceiver.load(folder, device="cpu").resolutions == (1.0,)  # none recorded: one pass
    config["inference"] = {"resolutions": [1.0, -2.0]}
    _rewrite_config(folder, config)
    with pytest.raises(CheckpointError) as err:
        equiperceiver.load(folder, device="cpu")
    assert str(err.value) == (
        f"{folder / CONFIG_FILE}: inference.resolutions: expected a list of positive numbers, got [1.0, -2.0]"
    )


def test_a_recorded_model_size_is_what_pairs_are_squeezed_to(tmp_path, predictor, scene):
    """``inference.size`` (``export --size``, for a model trained on windows of larger renders) replaces the
    training size as the size pairs are squeezed to and resolutions scale: recording half the training size
    gives exactly the original's predictions at 0.5; a size that is no multiple of 8 is refused naming the
    file and the field."""
    from equiperceiver.train.checkpoint import CONFIG_FILE

    folder, config = _copied_checkpoint(predictor, tmp_path / "ckpt")
    half = [predictor.size[0] // 2, predictor.size[1] // 2]
    config["inference"] = {**config["inference"], "size": half, "resolutions": [1.0]}  # the stride kept
    _rewrite_config(folder, config)
    recorded = equiperceiver.load(folder, device="cpu")
    assert recorded.size == tuple(half)
    pair = scene.select([0, 1])
    got = recorded.predict_pairs(pair, [(0, 1)])[0].depth
    np.testing.assert_array_equal(got, predictor.predict_pairs(pair, [(0, 1)], resolutions=(0.5,))[0].depth)
    assert not np.array_equal(got, predictor.predict_pairs(pair, [(0, 1)])[0].depth)

    config["inference"] = {"size": [100, 256]}
    _rewrite_config(folder, config)
    with pytest.raises(CheckpointError) as err:
        equiperceiver.load(folder, device="cpu")
    assert str(err.value) == (
        f"{folder / CONFIG_FILE}: inference.size: expected [height, width], multiples of 8 of at least 32, "
        "got [100, 256]"
    )


def test_a_recorded_query_stride_decodes_block_centres_and_upsamples(tmp_path, predictor):
    """``inference.query_stride`` 2 (``export --query-stride``): the decoder is asked for a quarter of the
    model size's pixels per view, and the upsampled depth of a pair at the model size lines up with the depth
    decoded at every pixel (stride 1 recorded) better than that depth moved by half a pixel does (a misplaced
    upsampling, half a pixel or more off, would not); a stride that does not divide every model size is
    refused naming the file and the field."""
    from equiperceiver.train.checkpoint import CONFIG_FILE

    loaded = {}
    for stride in (1, 2):
        folder, config = _copied_checkpoint(predictor, tmp_path / f"stride{stride}")
        config["inference"] = {**config.get("inference", {}), "query_stride": stride}
        _rewrite_config(folder, config)
        loaded[stride] = equiperceiver.load(folder, device="cpu")
    recorded = loaded[2]
    assert recorded.query_stride == 2 and "query_stride=2" in repr(recorded)
    assert loaded[1].query_stride == 1 and "query_stride=" not in repr(loaded[1])
    h, w = recorded.size
    pair = SyntheticDataset(config=photo_synth_config(height=h, width=w), num_scenes=1, seed=987_701)[0]
    seen = []
    hook = recorded.model.register_forward_pre_hook(lambda m, args: seen.append(args[1].origins.shape[1]))
    got = recorded.predict_pairs(pair, [(0, 1)])[0].depth
    hook.remove()
    assert seen == [2 * (h // 2) * (w // 2)]
    full = loaded[1].predict_pairs(pair, [(0, 1)])[0].depth
    assert got.shape == full.shape == (2, h, w)
    half = 0.5 * (full[..., 1:] + full[..., :-1])  # the full depth half a pixel to the right
    moved = np.abs(half - full[..., :-1]) / full[..., :-1]
    off = np.abs(got - full) / full
    assert np.median(off) < np.median(moved), (np.median(off), np.median(moved))

    config["inference"] = {"query_stride": 3}
    _rewrite_config(folder, config)
    with pytest.raises(CheckpointError) as err:
        equiperceiver.load(folder, device="cpu")
    assert (
        str(err.value) == f"{folder / CONFIG_FILE}: inference.query_stride: expected one of 1, 2, 4, 8, got 3"
    )


def test_refine_views_matches_each_view_only_against_its_pairs(predictor, scene):
    """``refine_views(depth, pairs)``: a view in no pair keeps its depth as given; a view in one pair is
    refined against that partner alone, as the pair's own refinement does (``stereo.refine.refine_pair``);
    adding a pair of that view changes its depth and refines the new partner."""
    from equiperceiver.predict.predictor import depth_from_pairs
    from equiperceiver.stereo.refine import refine_pair

    pairs = [(0, 1), (0, 2), (1, 2)]
    model, _ = depth_from_pairs(3, pairs, predictor.predict_pairs(scene, pairs))
    one = predictor.refine_views(scene, model, [(0, 1)])
    np.testing.assert_array_equal(one[2], model[2])
    pair, _ = refine_pair(
        scene.images[:2], scene.intrinsics[:2], scene.cam_from_world[:2].double(), torch.from_numpy(model[:2])
    )
    np.testing.assert_allclose(one[:2], pair.numpy(), rtol=1e-6)
    assert not np.allclose(one[:2], model[:2], rtol=1e-3), "the refinement changed the pair's views"
    two = predictor.refine_views(scene, model, [(0, 1), (0, 2)])
    assert not np.allclose(two[0], one[0], rtol=1e-3) and not np.allclose(two[2], model[2], rtol=1e-3)


def test_depth_range_widens_the_refinement_in_the_poses_units(predictor, scene):
    """``depth_range`` reaches the refinement's planes (the depth changes), is read in the poses' units
    (centimetre poses with a centimetre range give the metric result in centimetres, to the refinement's
    float32 rounding as above), and a bad range is a one-line error."""
    images, k, pose = _arrays(scene)
    images, k, pose = images[:2], k[:2], pose[:2]
    plain = predictor.predict_depth(images, k, pose).depth
    wide = predictor.predict_depth(images, k, pose, depth_range=(0.3, 9.0)).depth
    assert not np.allclose(wide, plain, rtol=1e-3), "the range changed the planes"
    assert (
        partner_shift(wide, plain, k, np.linalg.inv(pose)) > RefineOptions().plane_step_px
    )  # the bound below can fail
    cm = pose.copy()
    cm[:, :3, 3] *= 100.0
    scaled = predictor.predict_depth(images, k, cm, metres_per_unit=0.01, depth_range=(30.0, 900.0)).depth
    change = np.abs(scaled / 100.0 - wide) / wide
    shift = partner_shift(scaled / 100.0, wide, k, np.linalg.inv(pose))
    assert np.median(change) <= 1e-5 and shift <= RefineOptions().plane_step_px, (np.median(change), shift)
    with pytest.raises(ValueError, match=r"depth_range: expected 0 < near <= far, got \(2.0, 1.0\)"):
        predictor.predict_depth(images, k, pose, depth_range=(2.0, 1.0))
    with pytest.raises(ValueError, match=r"depth_range: expected \(near, far\), got 'far'"):
        predictor.predict_depth(images, k, pose, depth_range="far")


def test_load_takes_a_query_stride_over_the_recorded_one(predictor):
    """``load(..., query_stride=n)`` replaces the checkpoint's recorded stride (the shipped stereo models
    record 2); a value that is not one of 1, 2, 4, 8 is a one-line ValueError naming the argument."""
    assert predictor.query_stride == 2
    assert equiperceiver.load("pretrained:stereo-epio", device="cpu", query_stride=1).query_stride == 1
    assert (
        equiperceiver.load("pretrained:stereo-epio", device="cpu", query_stride=4).task.evaluation.stride == 4
    )
    with pytest.raises(ValueError, match=r"^query_stride: expected one of 1, 2, 4, 8, got 0$"):
        equiperceiver.load("pretrained:stereo-epio", device="cpu", query_stride=0)
