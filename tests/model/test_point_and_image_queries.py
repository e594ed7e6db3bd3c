"""Core pieces for non-depth tasks: point-cloud inputs, point queries and image (feature) queries.

EPIO stays invariant (and its frame equivariant) under world-frame changes with each of them; the
DeFiNe variants are the negative controls. Float64 for exactness."""

import dataclasses

import pytest
import torch

from equiperceiver.containers import FeatureQueries, ImageQueries, PointCloud, PointQueries, RayQueries, Views
from equiperceiver.geometry.se3 import random_se3
from equiperceiver.model import DepthHead, ModelConfig, ModelContract, build_model
from equiperceiver.model.config import BackboneConfig, DecoderConfig, EncodingConfig, PointInputConfig
from equiperceiver.model.neighbours import PointNeighbourFeatures
from equiperceiver.testing import random_views_and_queries, relative_change, world_frame_check

_head = DepthHead
SMALL = dict(
    num_latents=8,
    hidden_irreps="16x0e+8x1o+8x2e+8x4e+8x8e",
    num_self_attention=1,
    decoder=DecoderConfig(width=32),
)


def _change(model, inputs, other_inputs) -> float:
    """Relative change of the eval-mode prediction between two ``(inputs, queries)`` pairs."""
    with torch.no_grad():
        return relative_change(model.eval()(*inputs).prediction, model(*other_inputs).prediction)


def _cloud(gen, batch=2, n=96):
    points = torch.randn(batch, n, 3, generator=gen) * torch.tensor([0.5, 0.3, 0.2]) + torch.randn(
        batch, 1, 3, generator=gen
    )
    normals = torch.randn(batch, n, 3, generator=gen)
    return PointCloud(points, normals / normals.norm(dim=-1, keepdim=True))


@pytest.mark.parametrize("normals", [True, False])
@pytest.mark.parametrize("neighbours", [0, 8])
def test_point_model_is_invariant(float64, normals, neighbours):
    gen = torch.Generator().manual_seed(0)
    # without normals, radial bases give the tokens several type-1 channels (see PointInputConfig)
    cfg = ModelConfig(
        encoding=EncodingConfig(radial="power" if normals else "basis", num_radial=3),
        points=PointInputConfig(query_neighbours=neighbours),
        **SMALL,
    )
    contract = ModelContract(PointCloud, PointQueries, _head, point_normals=normals)
    cloud = _cloud(gen)
    if not normals:
        cloud = PointCloud(cloud.points)
    queries = PointQueries(torch.randn(2, 50, 3, generator=gen))
    model = build_model(cfg, contract).double()
    check = world_frame_check(model, cloud, queries, translation_scale=3.0, generator=gen)
    assert check["max_rel_change"] < 1e-9 and check["frame_error"] < 1e-9
    # not a constant: the cloud moved alone (queries fixed) gives other predictions
    moved = cloud.with_world_change(
        random_se3(translation_scale=0.5, dtype=torch.float64, generator=torch.Generator().manual_seed(9))
    )
    assert _change(model, (cloud, queries), (moved, queries)) > 1e-3
    control = world_frame_check(
        build_model(dataclasses.replace(cfg, kind="define"), contract).double(), cloud, queries, generator=gen
    )
    assert control["max_rel_change"] > 1e-3


def test_neighbour_features_are_distances_and_normal_offsets(float64):
    """A flat square of points with normals +z: a query above the centre sees its nearest point at the query's
    height, in units of the cloud's RMS radius, with the signed normal offset + above and - below."""
    u = torch.linspace(-1.0, 1.0, 11)
    grid = torch.stack(torch.meshgrid(u, u, indexing="ij"), dim=-1).reshape(-1, 2)
    points = torch.cat([grid, torch.zeros(len(grid), 1)], dim=-1)[None] + 5.0  # far from the origin
    normals = torch.tensor([0.0, 0.0, 1.0]).expand_as(points)
    rms = float((points - points.mean(1, keepdim=True)).square().sum(-1).mean().sqrt())
    queries = points[:, [60, 60]] + torch.tensor([[[0.0, 0.0, 0.1], [0.0, 0.0, -0.1]]])  # 60: the centre
    feats = PointNeighbourFeatures(4, normals=True)(points, normals, queries, points.mean(1))  # (1, 2, 8)
    dist, offset = feats[0, :, :4], feats[0, :, 4:]
    assert torch.allclose(dist[:, 0], torch.full((2,), 0.1 / rms))
    assert (dist[:, 1:] >= dist[:, :1]).all()  # nearest first
    assert torch.allclose(offset, torch.tensor([[0.1], [-0.1]]).expand(2, 4) / rms)
    with pytest.raises(ValueError, match="query_neighbours"):
        PointNeighbourFeatures(200, normals=True)(points, normals, queries, points.mean(1))


def test_image_queries_are_invariant_features(float64):
    gen = torch.Generator().manual_seed(1)
    cfg = ModelConfig(
        backbone=BackboneConfig(widths=(8, 8, 8, 8), norm="group"),
        decoder=DecoderConfig(width=32, query_pool=2),
        **{k: v for k, v in SMALL.items() if k != "decoder"},
    )
    views, _ = random_views_and_queries(batch=2, height=32, width=32, generator=gen)
    queries = ImageQueries(torch.rand(2, 3, 3, 32, 32, generator=gen))
    assert queries.with_world_change(torch.eye(4)) is queries
    contract = ModelContract(Views, ImageQueries, _head)
    model = build_model(cfg, contract).double()
    check = world_frame_check(model, views, queries, generator=gen)
    assert check["max_rel_change"] < 1e-9 and check["frame_error"] < 1e-9
    # the query carries the image: another image gives another answer
    with torch.no_grad():
        a = model.eval()(views, queries).prediction
        b = model(views, ImageQueries(torch.rand(2, 3, 3, 32, 32, generator=gen))).prediction
    assert (a - b).abs().max() > 1e-4
    # and the views matter too: other views, the same query images
    other_views, _ = random_views_and_queries(
        batch=2, height=32, width=32, generator=torch.Generator().manual_seed(9)
    )
    assert _change(model, (views, queries), (other_views, queries)) > 1e-3
    control = world_frame_check(
        build_model(dataclasses.replace(cfg, kind="define"), contract).double(), views, queries, generator=gen
    )
    assert control["max_rel_change"] > 1e-3


def test_query_and_input_types_are_checked():
    with pytest.raises(ValueError, match="ImageQueries use the image backbone"):
        ModelContract(PointCloud, ImageQueries, _head)
    with pytest.raises(ValueError, match="only point-cloud inputs"):
        ModelContract(Views, RayQueries, _head, point_normals=True)
    with pytest.raises(ValueError, match="query_neighbours"):
        build_model(
            ModelConfig(points=PointInputConfig(query_neighbours=4), **SMALL),
            ModelContract(Views, RayQueries, _head),
        )
    with pytest.raises(ValueError, match="equivariant decoder answers ray queries only"):
        build_model(
            ModelConfig(decoder=DecoderConfig(kind="equivariant")),
            ModelContract(PointCloud, PointQueries, _head),
        )
    model = build_model(
        ModelConfig(**SMALL), ModelContract(PointCloud, PointQueries, _head, point_normals=True)
    )
    cloud = _cloud(torch.Generator().manual_seed(0))
    with pytest.raises(TypeError, match="expected PointQueries, got FeatureQueries"):
        model(cloud, FeatureQueries(torch.zeros(2, 4, 8)))
    views, rays = random_views_and_queries(height=32, width=32)
    with pytest.raises(TypeError, match="the task declares PointCloud, got Views"):
        model(views, rays)
    with pytest.raises(ValueError, match="batch 1 does not match"):
        model(cloud, PointQueries(torch.zeros(1, 4, 3)))


def test_point_structures_move_with_the_world(float64):
    gen = torch.Generator().manual_seed(2)
    cloud, g = _cloud(gen), random_se3(dtype=torch.float64, generator=gen)
    moved = cloud.with_world_change(g)
    torch.testing.assert_close(moved.points, cloud.points @ g[:3, :3].T + g[:3, 3])
    torch.testing.assert_close(moved.normals, cloud.normals @ g[:3, :3].T)
    q = PointQueries(cloud.points)
    centre, frame = (
        torch.randn(2, 3, generator=gen),
        random_se3(2, dtype=torch.float64, generator=gen)[:, :3, :3],
    )
    torch.testing.assert_close(
        q.canonical(centre, frame).points, torch.einsum("bji,bnj->bni", frame, cloud.points - centre[:, None])
    )
    with pytest.raises(ValueError, match="normals"):
        PointCloud(torch.zeros(5, 3), torch.zeros(4, 3))
