"""Photometric alignment of a camera to posed views with depth: it recovers a perturbed pose on rendered rooms
(ground-truth depth), moves exactly with the world frame (float64), and rejects bad input."""

import dataclasses

import pytest
import torch

from equiperceiver.geometry.photometric_alignment import AlignmentOptions, align_camera
from equiperceiver.geometry.se3 import invert_se3, make_se3, random_se3
from equiperceiver.metrics import rotation_error_deg
from equiperceiver.tasks.toolkit.camera_sets import CameraSetData, camera_sets


def _rendered_sets(count: int = 8):
    """``count`` rendered camera sets of 3 views (64x80, the pose task's), each from its own room: views 0-1
    are the references, view 2 the camera to align; stacked to a batch."""
    data = CameraSetData(
        height=64, width=80, num_extra_views=1, eval_scenes=count, eval_sets_per_scene=1, eval_seed=300_000
    )
    sets = [camera_sets(data, "eval")[i] for i in range(count)]
    stack = {
        f: torch.stack([getattr(s, f) for s in sets]) for f in ("images", "intrinsics", "cam_from_world")
    }
    depth = torch.stack([torch.where(s.mask, s.depth, 0.0) for s in sets])
    return stack, depth


def _perturbed(world_from_cam: torch.Tensor, degrees: float, metres: float, seed: int) -> torch.Tensor:
    """Each pose moved by a rotation of ``degrees`` about a random axis and ``metres`` in a random
    direction."""
    gen = torch.Generator().manual_seed(seed)
    b = world_from_cam.shape[0]
    axis = torch.nn.functional.normalize(torch.randn(b, 3, generator=gen, dtype=world_from_cam.dtype), dim=-1)
    from kornia.geometry.conversions import axis_angle_to_rotation_matrix

    turn = axis_angle_to_rotation_matrix(axis * torch.deg2rad(torch.tensor(degrees, dtype=axis.dtype)))
    shift = torch.nn.functional.normalize(torch.randn(b, 3, generator=gen, dtype=axis.dtype), dim=-1) * metres
    return make_se3(turn @ world_from_cam[:, :3, :3], world_from_cam[:, :3, 3] + shift)


def _align(stack, depth, init, options=None):
    return align_camera(
        init,
        stack["images"][:, 2],
        stack["intrinsics"][:, 2],
        stack["images"][:, :2],
        stack["intrinsics"][:, :2],
        stack["cam_from_world"][:, :2],
        depth[:, :2],
        options,
    )


def _errors(world_from_cam, gt):
    rot = rotation_error_deg(world_from_cam[:, :3, :3], gt[:, :3, :3])
    return rot, (world_from_cam[:, :3, 3] - gt[:, :3, 3]).norm(dim=-1)


def test_alignment_recovers_a_perturbed_pose():
    stack, depth = _rendered_sets()
    gt = invert_se3(stack["cam_from_world"][:, 2])
    init = _perturbed(gt, degrees=5.0, metres=0.15, seed=0)
    aligned = _align(stack, depth, init)
    rot, centre = _errors(aligned.world_from_cam, gt)
    # from 5 deg / 15 cm off to under a degree and a few cm: the median and most of the rooms (a local
    # method: where the rooms barely overlap it can fail)
    assert torch.allclose(_errors(init, gt)[0], torch.full((8,), 5.0, dtype=rot.dtype), atol=1e-3)
    assert rot.median() < 1.0 and centre.median() < 0.05, (rot, centre)
    assert int(((rot < 1.0) & (centre < 0.05)).sum()) >= 6, (rot, centre)
    assert (aligned.visible > 0.2).all() and (aligned.consistent.median() > 0.3), aligned


def test_alignment_keeps_a_correct_pose():
    stack, depth = _rendered_sets()
    gt = invert_se3(stack["cam_from_world"][:, 2])
    rot, centre = _errors(_align(stack, depth, gt).world_from_cam, gt)
    assert rot.median() < 0.5 and centre.median() < 0.02, (rot, centre)


def test_alignment_moves_exactly_with_the_world(float64):
    stack, depth = _rendered_sets(2)
    stack = {k: v.double() for k, v in stack.items()}
    u, _, vh = torch.linalg.svd(stack["cam_from_world"][..., :3, :3])  # exactly orthonormal in float64
    stack["cam_from_world"] = make_se3(u @ vh, stack["cam_from_world"][..., :3, 3])
    depth = depth.double()
    init = _perturbed(invert_se3(stack["cam_from_world"][:, 2]), degrees=6.0, metres=0.2, seed=1)
    ref = _align(stack, depth, init).world_from_cam
    for seed in range(2):
        g = random_se3(
            translation_scale=3.0, dtype=torch.float64, generator=torch.Generator().manual_seed(seed)
        )
        moved = dict(stack, cam_from_world=stack["cam_from_world"] @ invert_se3(g))
        out = _align(moved, depth, g @ init).world_from_cam
        assert float((out - g @ ref).abs().max()) < 1e-9
        # negative control: the initial pose left in the old frame gives another answer
        stale = _align(moved, depth, init).world_from_cam
        assert float((stale - g @ ref).abs().max()) > 1e-3


def test_alignment_rejects_bad_input():
    stack, depth = _rendered_sets(1)
    init = invert_se3(stack["cam_from_world"][:, 2])
    with pytest.raises(ValueError, match="reference_depth"):
        _align(stack, depth[..., :-1], init)
    with pytest.raises(ValueError, match="sigmas"):
        AlignmentOptions(sigmas=())
    with pytest.raises(ValueError, match="iterations"):
        AlignmentOptions(iterations=0)
    with pytest.raises(ValueError, match="robust_scale"):
        dataclasses.replace(AlignmentOptions(), robust_scale=0.0)


def test_non_finite_pixels_of_the_image_are_skipped():
    """One NaN pixel in the unposed image: the pose is the one of that pixel masked out (and close to the
    clean image's); an image with no finite pixel is an error naming it."""
    stack, depth = _rendered_sets(2)
    gt = invert_se3(stack["cam_from_world"][:, 2])
    init = _perturbed(gt, degrees=3.0, metres=0.1, seed=2)
    clean = _align(stack, depth, init).world_from_cam
    holed = dict(stack, images=stack["images"].clone())
    holed["images"][:, 2, :, 20, 30] = float("nan")
    aligned = _align(holed, depth, init)
    assert torch.isfinite(aligned.world_from_cam).all() and torch.isfinite(aligned.visible).all()
    masked = dict(stack, images=stack["images"].clone())
    masked["images"][:, 2, :, 20, 30] = 0.25  # any value: the mask says it is unknown
    valid = torch.ones(2, 64, 80, dtype=torch.bool)
    valid[:, 20, 30] = False
    args = (
        stack["intrinsics"][:, 2],
        stack["images"][:, :2],
        stack["intrinsics"][:, :2],
        stack["cam_from_world"][:, :2],
        depth[:, :2],
    )
    by_mask = align_camera(init, masked["images"][:, 2], *args, image_mask=valid).world_from_cam
    assert torch.equal(aligned.world_from_cam, by_mask)
    rot, centre = _errors(aligned.world_from_cam, clean)
    assert rot.max() < 0.1 and centre.max() < 0.005, (rot, centre)
    # a non-finite reference colour: that reference pixel is not used
    references = stack["images"][:, :2].clone()
    references[:, 0, 1, 10, 10] = float("inf")
    spoilt = align_camera(init, stack["images"][:, 2], args[0], references, *args[2:]).world_from_cam
    assert torch.isfinite(spoilt).all()
    blank = torch.full_like(stack["images"][:, 2], float("nan"))
    with pytest.raises(ValueError, match="image: no finite pixel"):
        align_camera(init, blank, *args)
