"""`reconstruct --format ply|glb|obj` meshes re-load with trimesh (same vertices, vertex colours), and every
output of a reconstruction, a smoke run and an export is 0644 under umask 022 (folders 0755)."""

from __future__ import annotations

import json
import os
import stat

import numpy as np
import pytest
import trimesh

from equiperceiver.cli import main
from equiperceiver.reconstruct.synthetic import write_capture_colmap_model, write_synthetic_capture


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    root = tmp_path_factory.mktemp("formats")
    cap = write_synthetic_capture(root / "scene", num_views=5, height=96, width=128, seed=3)
    return cap, write_capture_colmap_model(cap, root / "scene" / "sparse")


@pytest.fixture
def umask_022():
    previous = os.umask(0o022)
    yield
    os.umask(previous)


def _modes(folder) -> dict[str, int]:
    return {str(p.relative_to(folder)): stat.S_IMODE(p.stat().st_mode) for p in [folder, *folder.rglob("*")]}


def _ordinary(modes: dict[str, int], folder) -> list[str]:
    return [
        f"{name} {oct(mode)}"
        for name, mode in modes.items()
        if mode != (0o755 if (folder / name).is_dir() else 0o644)
    ]


@pytest.mark.parametrize("file_format", ["ply", "glb", "obj"])
def test_mesh_formats_reload_with_the_same_vertices(file_format, scene, tmp_path, umask_022):
    cap, model_dir = scene
    out = tmp_path / file_format
    code = main(
        [
            "reconstruct",
            str(model_dir),
            "--images",
            str(cap.image_dir),
            "--depth-source",
            "gt",
            "--format",
            file_format,
            "--out",
            str(out),
            "--no-progress",
        ]
    )
    assert code == 0
    report = json.loads((out / "report.json").read_text())
    assert report["outputs"]["mesh"] == f"mesh.{file_format}" and report["outputs"]["points"] == "points.ply"
    assert sorted(p.name for p in out.glob("mesh.*")) == [f"mesh.{file_format}"]
    mesh = trimesh.load(out / f"mesh.{file_format}", force="mesh", process=False)
    assert len(mesh.vertices) == report["mesh"]["vertices"] > 0
    assert len(mesh.faces) == report["mesh"]["triangles"] > 0
    visual = (
        mesh.visual.to_color() if hasattr(mesh.visual, "to_color") else mesh.visual
    )  # glb may load textured
    colours = np.asarray(visual.vertex_colors)
    assert (
        colours.shape == (len(mesh.vertices), 4) and colours[:, :3].std() > 5
    )  # real colours, not one default
    # every output (points.ply, mesh, depth PNGs, preview, report.json) has ordinary permissions
    assert not _ordinary(_modes(out), out)


def test_smoke_run_and_export_outputs_are_0644(tmp_path, umask_022):
    run, exported = tmp_path / "run", tmp_path / "export"
    assert (
        main(["run", "stereo_depth", "--preset", "smoke", "--device", "cpu", "--out", str(run), "--quiet"])
        == 0
    )
    assert main(["export", str(run), "--out", str(exported)]) == 0
    modes = _modes(run)
    assert {"checkpoint/model.safetensors", "checkpoint/trainer.pt", "metrics.json", "config.yaml"} <= set(
        modes
    )
    assert any(name.startswith("previews/") and name.endswith(".png") for name in modes)
    assert not _ordinary(modes, run)
    assert "model.safetensors" in _modes(exported) and not _ordinary(_modes(exported), exported)
    assert "device: cpu" in (run / "config.yaml").read_text()  # --device reached train.device
