"""What a task feeds the model and what it reads back, declared once by the task (its ``inputs``,
``queries`` and ``head_factory``); the model builds its encoder, decoder and head from it."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

from torch import nn

from equiperceiver.containers import ImageQueries, PointCloud, PointQueries, RayQueries, Views

#: model input container -> encoder kind
INPUT_KINDS = {Views: "views", PointCloud: "points"}
#: query container -> decoder query kind
QUERY_KINDS = {RayQueries: "rays", PointQueries: "points", ImageQueries: "image"}


@dataclass(frozen=True)
class ModelContract:
    """``inputs``: :class:`Views` (posed images) or :class:`PointCloud`; ``queries``: :class:`RayQueries`,
    :class:`PointQueries` or :class:`ImageQueries` (invariant features of images whose pose is unknown);
    ``head(width) -> nn.Module`` maps the decoder features ``(B, Q, width)`` to the task's output;
    ``point_normals``: the point clouds carry normals (``inputs = PointCloud`` only)."""

    inputs: type
    queries: type
    head: Callable[[int], nn.Module]
    point_normals: bool = False

    def __post_init__(self) -> None:
        if self.inputs not in INPUT_KINDS:
            raise ValueError(
                f"task inputs: expected one of {', '.join(t.__name__ for t in INPUT_KINDS)}, got "
                f"{self.inputs!r}"
            )
        if self.queries not in QUERY_KINDS:
            raise ValueError(
                f"task queries: expected one of {', '.join(t.__name__ for t in QUERY_KINDS)}, got "
                f"{self.queries!r}"
            )
        if not callable(self.head):
            raise ValueError(
                f"task head: expected a callable head_factory(width) -> nn.Module, got {self.head!r}"
            )
        if self.point_normals and self.inputs is not PointCloud:
            raise ValueError(
                "task point_normals: only point-cloud inputs (inputs = PointCloud) carry normals"
            )
        if self.queries is ImageQueries and self.inputs is not Views:
            raise ValueError("task queries: ImageQueries use the image backbone, which needs inputs = Views")

    @property
    def input_kind(self) -> str:
        """``"views"`` or ``"points"``."""
        return INPUT_KINDS[self.inputs]

    @property
    def query_kind(self) -> str:
        """``"rays"``, ``"points"`` or ``"image"``."""
        return QUERY_KINDS[self.queries]


def check_contract(cfg, contract: ModelContract) -> None:
    """Raise ``ValueError`` naming the model key when the model config ``cfg`` cannot serve ``contract``."""
    if cfg.decoder.kind == "equivariant" and contract.query_kind != "rays":
        raise ValueError(
            f"model.decoder.kind: the equivariant decoder answers ray queries only, the task asks "
            f"{contract.queries.__name__}"
        )
    if cfg.matching.hypotheses and (contract.input_kind != "views" or contract.query_kind != "rays"):
        raise ValueError(
            "model.matching: plane-sweep costs need posed views as inputs and ray queries, the task has "
            f"{contract.inputs.__name__} and {contract.queries.__name__}"
        )
    if cfg.points.query_neighbours and (contract.input_kind != "points" or contract.query_kind != "points"):
        raise ValueError(
            "model.points.query_neighbours: neighbour features need a point cloud as input and point "
            f"queries, the task has {contract.inputs.__name__} and {contract.queries.__name__}"
        )
    if cfg.matching.correspondence_cells and contract.query_kind != "image":
        raise ValueError(
            "model.matching.correspondence_cells: correspondences are for image queries, the task asks "
            f"{contract.queries.__name__}"
        )
    if cfg.kind == "epio" and cfg.decoder.frame == "cameras" and contract.input_kind != "views":
        raise ValueError(
            f"model.decoder.frame: 'cameras' is the mean input camera's rotation, the task's inputs are "
            f"{contract.inputs.__name__}"
        )


#: keys an older checkpoint or run config may hold that the task's contract now states
LEGACY_MODEL_KEYS = ("inputs", "decoder.query", "points.normals")


def drop_legacy_model_keys(
    model: dict, contract: ModelContract | None = None, *, where: str = "model"
) -> dict:
    """``model`` without the keys the task's contract replaced (``inputs``, ``decoder.query``,
    ``points.normals``). With a ``contract``, a legacy value that contradicts it is a ``ValueError`` naming
    ``where`` and the key (e.g. a checkpoint trained on point clouds loaded into an image task)."""
    out = dict(model)
    expected = (
        {}
        if contract is None
        else {
            "inputs": contract.input_kind,
            "decoder.query": contract.query_kind,
            "points.normals": contract.point_normals,
        }
    )
    for key in LEGACY_MODEL_KEYS:
        section, _, leaf = key.rpartition(".")
        holder = out
        if section:
            if not isinstance(out.get(section), dict) or leaf not in out[section]:
                continue
            holder = out[section] = dict(out[section])
        elif leaf not in out:
            continue
        value = holder.pop(leaf)
        # a cloud without normals fits a model of either setting only when they agree; inputs other than
        # points ignore it
        if key == "points.normals" and expected.get("inputs") != "points":
            continue
        if key in expected and value != expected[key]:
            raise ValueError(
                f"{where}.{key}: {value!r} contradicts the task, which declares {expected[key]!r}"
            )
    return out


def _depth_head(width: int) -> nn.Module:
    from equiperceiver.model.heads import DepthHead

    return DepthHead(width)


#: posed images in, rays out, depth per ray: what the model-only tools (info, check-equivariance,
#: benchmarks, model tests) build when no task is involved
RAY_DEPTH = ModelContract(inputs=Views, queries=RayQueries, head=_depth_head)
