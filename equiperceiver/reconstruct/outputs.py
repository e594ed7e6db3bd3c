"""Writing the results: PLY files through Open3D, depth PNGs, the preview — each atomically (temp file, then
rename)."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import numpy as np

from equiperceiver.data.depth_preview import colorize_depth
from equiperceiver.data.errors import DataError
from equiperceiver.data.files import ordinary_permissions, write_bytes_atomic, write_png_atomic

MAX_UINT16 = 65535


def _atomic_open3d(path: Path, write, verify) -> Path:
    """``write(tmp)`` then ``verify(tmp)`` (read back: Open3D reports success on a full disk) before the
    rename; on any failure the temporary file is removed and OSError names ``path``."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=path.suffix, dir=path.parent)
    os.close(fd)
    try:
        if not write(tmp):
            raise OSError(f"{path}: Open3D could not write the file")
        problem = verify(tmp)
        if problem:
            raise OSError(f"{path}: writing failed, {problem} (disk full?); nothing was written")
        with open(tmp, "rb") as fh:
            os.fsync(fh.fileno())
        ordinary_permissions(tmp)  # mkstemp makes 0600 files
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


_PLY_TYPE_BYTES = {
    "char": 1,
    "uchar": 1,
    "int8": 1,
    "uint8": 1,
    "short": 2,
    "ushort": 2,
    "int16": 2,
    "uint16": 2,
    "int": 4,
    "uint": 4,
    "int32": 4,
    "uint32": 4,
    "float": 4,
    "float32": 4,
    "double": 8,
    "float64": 8,
}


def _ply_check(expected: dict[str, int], list_length: int = 3):
    """A ``verify`` for :func:`_atomic_open3d`: a binary PLY's header names ``expected`` element counts and
    the file is exactly as long as the header says (list properties hold ``list_length`` items, Open3D's
    triangles). Reading back is no check: Open3D returns the header's count of points even from a truncated
    file."""

    def verify(tmp: str) -> str | None:
        size = os.path.getsize(tmp)
        with open(tmp, "rb") as fh:
            head = fh.read(4096)
        end = head.find(b"end_header\n")
        if not head.startswith(b"ply\n") or end < 0:
            return f"no complete PLY header ({size} bytes)"
        total, counts, current = end + len(b"end_header\n"), {}, None
        for line in head[:end].decode("ascii", "replace").splitlines():
            words = line.split()
            if words[:1] == ["format"] and words[1] != "binary_little_endian":
                return None  # ascii/big-endian: not what we write, nothing to compute
            if words[:1] == ["element"]:
                current = words[1]
                counts[current] = int(words[2])
            elif words[:2] == ["property", "list"]:
                total += counts[current] * (
                    _PLY_TYPE_BYTES[words[2]] + list_length * _PLY_TYPE_BYTES[words[3]]
                )
            elif words[:1] == ["property"]:
                total += counts[current] * _PLY_TYPE_BYTES[words[1]]
        for what, n in expected.items():
            if counts.get(what, 0) != n:
                return f"the header holds {counts.get(what, 0):,} {what} of {n:,}"
        if size != total:
            return f"{size:,} of {total:,} bytes on disk"
        return None

    return verify


def write_point_cloud_ply(path: str | Path, cloud) -> Path:
    import open3d as o3d

    return _atomic_open3d(
        Path(path),
        lambda tmp: o3d.io.write_point_cloud(tmp, cloud, write_ascii=False),
        _ply_check({"vertex": len(cloud.points)}),
    )


EMPTY_MESH_PLY = (
    b"ply\nformat ascii 1.0\ncomment empty: no surface was extracted\nelement vertex 0\nproperty float x\n"
    b"property float y\nproperty float z\nelement face 0\nproperty list uchar int "
    b"vertex_indices\nend_header\n"
)


def write_mesh_ply(path: str | Path, mesh) -> Path:
    """Binary PLY with vertex colours and normals; a valid PLY with no elements when the mesh is empty
    (Open3D refuses to write those)."""
    import open3d as o3d

    if len(mesh.vertices) == 0:
        return write_bytes_atomic(path, EMPTY_MESH_PLY)
    return _atomic_open3d(
        Path(path),
        lambda tmp: o3d.io.write_triangle_mesh(tmp, mesh, write_ascii=False),
        _ply_check({"vertex": len(mesh.vertices), "face": len(mesh.triangles)}),
    )


MESH_FORMATS = ("ply", "glb", "obj")


def write_mesh(path: str | Path, mesh, *, file_format: str = "ply") -> Path:
    """The Open3D ``mesh`` as ``ply`` (:func:`write_mesh_ply`), or as ``glb``/``obj`` through trimesh, with
    vertex colours (``obj``: ``v x y z r g b`` lines) and normals; vertices and faces as they are (no
    merging)."""
    if file_format not in MESH_FORMATS:
        raise ValueError(f"mesh format: expected one of {', '.join(MESH_FORMATS)}, got {file_format!r}")
    if file_format == "ply":
        return write_mesh_ply(path, mesh)
    import trimesh

    vertices, faces = np.asarray(mesh.vertices), np.asarray(mesh.triangles)
    colours = None
    if mesh.has_vertex_colors():
        rgb = (np.clip(np.asarray(mesh.vertex_colors), 0.0, 1.0) * 255).round().astype(np.uint8)
        colours = np.concatenate([rgb, np.full((len(rgb), 1), 255, np.uint8)], axis=1)
    normals = np.asarray(mesh.vertex_normals) if mesh.has_vertex_normals() else None
    tri = trimesh.Trimesh(
        vertices=vertices, faces=faces, vertex_colors=colours, vertex_normals=normals, process=False
    )
    data = tri.export(file_type=file_format)
    return write_bytes_atomic(path, data if isinstance(data, bytes) else data.encode())


def depth_png_units(depths: np.ndarray, preferred: float) -> float:
    """PNG units per depth unit: ``preferred``, divided by 10 until the largest depth fits 16 bits."""
    units = preferred
    top = float(depths.max(initial=0.0))
    while top * units > MAX_UINT16:
        units /= 10.0
    return units


def colour_bar(
    height: int,
    *,
    cmap: str = "viridis",
    width: int = 56,
    labels=(1.0, 0.5, 0.0),
    texts: list[str] | None = None,
) -> np.ndarray:
    """``(height, width, 3)`` uint8: a vertical colour bar, value 1 at the top, 0 at the bottom, with
    ``labels`` (positions in [0, 1]) marked beside it and written as ``texts`` (default: the positions)."""
    from matplotlib import colormaps
    from PIL import Image, ImageDraw

    bar_w = max(6, width // 4)
    t = np.linspace(1.0, 0.0, height)[:, None].repeat(bar_w, axis=1)
    out = np.full((height, width, 3), 255, dtype=np.uint8)
    out[:, 2 : 2 + bar_w] = (colormaps[cmap](t)[..., :3] * 255).round().astype(np.uint8)
    image = Image.fromarray(out)
    draw = ImageDraw.Draw(image)
    for value, text in zip(labels, texts if texts is not None else [f"{v:.1f}" for v in labels]):
        y = round((1.0 - value) * (height - 1))
        draw.line([(2 + bar_w, y), (6 + bar_w, y)], fill=(0, 0, 0))
        draw.text((8 + bar_w, min(max(y - 5, 0), height - 11)), text, fill=(0, 0, 0))
    return np.asarray(image)


def write_confidence_pngs(
    out_dir: Path, names: list[str], confidence: np.ndarray, valid: np.ndarray
) -> list[Path]:
    """Per view ``depth/<stem>.confidence.png``: confidence ``(V, H, W)`` in [0, 1] colour-mapped (viridis,
    fixed 0-1 scale, black where ``valid`` is False) with a colour bar on the right."""
    paths = []
    for name, conf, ok in zip(names, confidence, valid):
        picture = colorize_depth(conf, valid=ok, vmin=0.0, vmax=1.0, cmap="viridis")
        picture = np.concatenate([picture, colour_bar(picture.shape[0])], axis=1)
        paths.append(write_png_atomic(out_dir / "depth" / f"{view_file_stem(name)}.confidence.png", picture))
    return paths


def view_file_stem(name: str) -> str:
    """A flat file stem for an image name (sub-folders joined with ``__``, suffix dropped)."""
    return Path(name).with_suffix("").as_posix().replace("/", "__")


def check_distinct_stems(names: list[str], source: str | Path) -> None:
    """DataError naming ``source`` when two image names have one :func:`view_file_stem` (``a.png`` and
    ``a.jpg``): their views would write the same output files, the first view's lost."""
    first: dict[str, str] = {}
    for name in names:
        stem = view_file_stem(name)
        if stem not in first:
            first[stem] = name
        elif first[stem] == name:
            raise DataError(source, f"two images share the file name {name} (output files are named by it)")
        else:
            raise DataError(
                source,
                f"images {first[stem]} and {name} would write the same output files ({stem}.*: output files "
                "are named without the suffix); rename one",
            )


def write_depth_pngs(
    out_dir: Path, names: list[str], depths: np.ndarray, *, units: float, bar: bool = False
) -> list[Path]:
    """Per view ``depth/<stem>.png`` (16 bit, ``depth * units``, 0 = none) and ``depth/<stem>.color.png``
    (turbo, one scale for all views: the 2nd-98th percentile of the depths; ``bar``: with a colour bar in
    depth units)."""
    values = depths[depths > 0]
    lo, hi = (
        (float(np.percentile(values, 2)), float(np.percentile(values, 98))) if values.size else (0.0, 1.0)
    )
    paths = []
    for name, depth in zip(names, depths):
        stem = view_file_stem(name)
        raw = np.round(depth.astype(np.float64) * units).clip(0, MAX_UINT16).astype(np.uint16)
        paths.append(write_png_atomic(out_dir / "depth" / f"{stem}.png", raw))
        picture = colorize_depth(depth, vmin=lo, vmax=hi)
        if bar:
            texts = [f"{hi:.3g}", f"{(lo + hi) / 2:.3g}", f"{lo:.3g}"]
            picture = np.concatenate(
                [picture, colour_bar(picture.shape[0], cmap="turbo", texts=texts)], axis=1
            )
        write_png_atomic(out_dir / "depth" / f"{stem}.color.png", picture)
    return paths
