"""PLY files written through Open3D: atomically, and checked on disk before they take the final name.

Open3D reports success on a full disk, and reading a truncated file back returns the header's count of
points, so a binary PLY is checked by its length: the header's element counts times the property sizes.
"""

from __future__ import annotations

import os
from pathlib import Path

from equiperceiver.files import atomic_path


def write_open3d_ply(path: str | Path, write, verify) -> Path:
    """``write(tmp)`` (an Open3D writer: True on success) then ``verify(tmp)`` (None, or what is wrong) on a
    temporary file ending in ``path``'s suffix (Open3D picks the format by it), renamed over ``path`` only
    when both pass; otherwise OSError naming ``path``, and nothing is written."""
    path = Path(path)
    with atomic_path(path, suffix=f".tmp{path.suffix}") as tmp:
        if not write(tmp):
            raise OSError(f"{path}: Open3D could not write the file")
        problem = verify(tmp)
        if problem:
            raise OSError(f"{path}: writing failed, {problem} (disk full?); nothing was written")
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


def ply_length_check(expected: dict[str, int], list_length: int = 3):
    """A ``verify`` for :func:`write_open3d_ply`: a binary PLY's header names ``expected`` element counts and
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
    """The Open3D point ``cloud`` as binary PLY (positions, and colours and normals where it has them)."""
    import open3d as o3d

    return write_open3d_ply(
        path,
        lambda tmp: o3d.io.write_point_cloud(tmp, cloud, write_ascii=False),
        ply_length_check({"vertex": len(cloud.points)}),
    )
