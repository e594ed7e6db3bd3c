"""Files in and out: checked reads (:class:`~equiperceiver.errors.DataError` naming the file) and atomic
writes.

Every write goes through :func:`atomic_path`: a temporary file in the destination folder, synced and renamed
over the target, so an interrupted run never leaves a half-written file under the final name. Written files
get the mode a plain ``open()`` gives (umask-respecting: 0644 under umask 022), not ``mkstemp``'s 0600.
Images are refused above :data:`MAX_IMAGE_PIXELS` before they are decoded.
"""

from __future__ import annotations

import json
import os
import re
import tempfile
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np
from PIL import Image, UnidentifiedImageError

from equiperceiver.errors import ConfigError, DataError


# --- atomic writes ------------------------------------------------------------------------------
def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def ordinary_permissions(path: str | Path) -> Path:
    """Give ``path`` the mode a plain ``open()``/``mkdir()`` would: 0666 (folders 0777) minus the umask.

    For files made by ``tempfile.mkstemp`` (0600) or by libraries that write like it (safetensors)."""
    path = Path(path)
    os.chmod(path, (0o777 if path.is_dir() else 0o666) & ~_umask())
    return path


@contextmanager
def atomic_path(path: str | Path, *, suffix: str = ".tmp") -> Iterator[str]:
    """The name of a new temporary file beside ``path``, ending in ``suffix`` (a writer that picks the format
    by the name needs the target's): what the block writes there is synced and renamed over ``path`` when
    the block ends; on any failure the temporary file is removed and ``path`` is left as it was."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=suffix, dir=path.parent)
    os.close(fd)
    try:
        yield tmp
        with open(tmp, "rb") as fh:
            os.fsync(fh.fileno())
        ordinary_permissions(tmp)  # mkstemp makes 0600 files
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def write_bytes_atomic(path: str | Path, data: bytes) -> Path:
    """Write ``data`` to ``path`` through :func:`atomic_path`."""
    with atomic_path(path) as tmp, open(tmp, "wb") as f:
        f.write(data)
    return Path(path)


def write_json_atomic(path: str | Path, obj: Any) -> Path:
    """Indented JSON whose innermost lists of numbers (matrix rows) stay on one line."""
    return write_bytes_atomic(path, (compact_json(obj) + "\n").encode())


def compact_json(obj: Any) -> str:
    text = json.dumps(obj, indent=1)
    # Collapse "[\n  1.0,\n  2.0\n ]" (a list holding only numbers) onto one line.
    return re.sub(
        r"\[\s*((?:-?[\d.eE+-]+|null|NaN|-?Infinity)(?:,\s*(?:-?[\d.eE+-]+|null|NaN|-?Infinity))*)\s*\]",
        lambda m: "[" + re.sub(r",\s*", ", ", m.group(1)) + "]",
        text,
    )


def write_text_atomic(path: str | Path, text: str) -> Path:
    return write_bytes_atomic(path, text.encode())


def write_png_atomic(path: str | Path, array: np.ndarray) -> Path:
    """PNG from ``(H, W, 3)`` uint8, ``(H, W)`` uint8 or ``(H, W)`` uint16 (16-bit greyscale)."""
    import io

    if array.dtype == np.uint16 and array.ndim == 2:
        image = Image.fromarray(array)  # mode I;16
    elif array.dtype == np.uint8 and array.ndim in (2, 3):
        image = Image.fromarray(array)
    else:
        raise ValueError(f"write_png_atomic: unsupported array {array.dtype} {array.shape}")
    buffer = io.BytesIO()
    image.save(buffer, format="PNG")
    return write_bytes_atomic(path, buffer.getvalue())


def write_npy_atomic(path: str | Path, array: np.ndarray) -> Path:
    import io

    buffer = io.BytesIO()
    np.save(buffer, array, allow_pickle=False)
    return write_bytes_atomic(path, buffer.getvalue())


def check_writable_dir(path: str | Path, what: str = "output folder") -> Path:
    """ConfigError unless ``path`` is a writable folder or can be created as one (checked without writing)."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise ConfigError(f"{what} {path}: exists and is not a folder")
    probe = path
    while not probe.exists():
        if probe.parent == probe:
            break
        probe = probe.parent
    if not probe.is_dir():
        raise ConfigError(f"{what} {path}: {probe} is not a folder")
    if not os.access(probe, os.W_OK | os.X_OK):
        raise ConfigError(f"{what} {path}: {probe} is not writable")
    return path


def check_absent(paths: Iterable[str | Path], *, hint: str) -> None:
    """DataError naming the first of ``paths`` that exists (a run would replace it), then ``hint`` (how to
    allow that). Checked before a run starts, so that a refused run has written nothing."""
    for path in map(Path, paths):
        if path.exists() or path.is_symlink():
            raise DataError(path, f"already exists (an earlier result?); {hint}")


# --- reading ------------------------------------------------------------------------------------
def require_file(path: str | Path, what: str = "file") -> Path:
    path = Path(path)
    if not path.is_file():
        raise DataError(path, f"{what} not found" if not path.exists() else f"{what} is not a regular file")
    return path


def require_dir(path: str | Path, what: str = "folder") -> Path:
    path = Path(path)
    if not path.is_dir():
        raise DataError(path, f"{what} not found" if not path.exists() else f"{what} is not a folder")
    return path


# The most pixels an image may have: PIL's default Image.MAX_IMAGE_PIXELS (about 9460x9460), above which PIL
# warns of a decompression bomb (and refuses past twice this). Larger photos are refused before decoding.
MAX_IMAGE_PIXELS = 89_478_485


def _header_size(path: Path) -> tuple[int, int] | None:
    """``(W, H)`` from the image header, read by the format plugins without PIL's decompression bomb check
    (which raises before the size is returned); None if no plugin reads it."""
    with open(path, "rb") as fh:
        prefix = fh.read(16)
        for name in Image.ID:
            factory, accept = Image.OPEN[name]
            found = accept is None or accept(prefix)  # as Image.open: a str is a reason to skip
            if not found or isinstance(found, str):
                continue
            fh.seek(0)
            try:
                return factory(fh, str(path)).size
            except Exception:  # noqa: BLE001 - not this format after all
                continue
    return None


def _too_large(path: Path, pixels: str) -> DataError:
    return DataError(path, f"image too large ({pixels} pixels, at most {MAX_IMAGE_PIXELS:,})")


def _open_image(path: Path) -> Image.Image:
    """The opened image (header read, pixels not yet decoded); DataError naming ``path`` when it is not an
    image or has more than :data:`MAX_IMAGE_PIXELS` pixels."""
    import warnings

    require_file(path, "image")
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", Image.DecompressionBombWarning)  # the check below decides
            image = Image.open(path)
    except Image.DecompressionBombError as exc:  # beyond twice PIL's limit: its message counts the pixels
        size = _header_size(path)
        counted = re.search(r"\((\d+) pixels\)", str(exc))
        shown = f"{size[0]}x{size[1]}" if size else f"{int(counted[1]):,}" if counted else "too many"
        raise _too_large(path, shown) from None
    except (UnidentifiedImageError, OSError) as exc:
        raise DataError(path, f"unreadable image ({exc.__class__.__name__}: {exc})") from exc
    width, height = image.size
    if width * height > MAX_IMAGE_PIXELS:
        image.close()
        raise _too_large(path, f"{width}x{height}")
    return image


def image_size(path: str | Path) -> tuple[int, int]:
    """``(H, W)`` of an image file, read from its header only."""
    with _open_image(Path(path)) as image:
        width, height = image.size
    return height, width


def read_rgb(path: str | Path) -> np.ndarray:
    """``(H, W, 3)`` uint8 RGB (greyscale and RGBA are converted; 16-bit greyscale is scaled by 255/65535,
    not clipped as PIL's ``convert("RGB")`` does)."""
    path = Path(path)
    with _open_image(path) as image:
        try:
            if image.mode in ("I;16", "I;16B", "I;16L", "I"):
                raw = np.asarray(image).astype(np.float64)
                if raw.min(initial=0) < 0 or raw.max(initial=0) > 65535:
                    raise DataError(
                        path,
                        f"32-bit integer image with values outside 0..65535 ({image.mode}); "
                        "expected an 8- or 16-bit photo",
                    )
                grey = np.round(raw * (255.0 / 65535.0)).astype(np.uint8)
                return np.repeat(grey[..., None], 3, axis=-1)
            return np.asarray(image.convert("RGB"))
        except (OSError, ValueError) as exc:
            if isinstance(exc, DataError):
                raise
            raise DataError(path, f"unreadable image data ({exc})") from exc


def read_depth_png(path: str | Path, *, units_per_metre: float) -> np.ndarray:
    """``(H, W)`` float32 metric depth from a 16-bit PNG storing ``metres * units_per_metre``; 0 = unknown."""
    path = Path(path)
    with _open_image(path) as image:
        if image.mode not in ("I;16", "I;16B", "I;16L", "I"):
            raise DataError(path, f"expected a 16-bit depth PNG, got image mode {image.mode}")
        try:
            raw = np.asarray(image).astype(np.float32)
        except (OSError, ValueError) as exc:
            raise DataError(path, f"unreadable depth data ({exc})") from exc
    if raw.ndim != 2:
        raise DataError(path, f"expected a single-channel depth image, got shape {raw.shape}")
    return raw / np.float32(units_per_metre)


def read_depth_npy(path: str | Path) -> np.ndarray:
    """``(H, W)`` float32 metric depth from ``.npy``; 0 (or non-finite) = unknown, returned as 0."""
    path = require_file(path, "depth file")
    try:
        depth = np.load(path, allow_pickle=False)
    except (OSError, ValueError) as exc:
        raise DataError(path, f"unreadable depth array ({exc})") from exc
    if depth.ndim != 2 or not np.issubdtype(depth.dtype, np.floating):
        raise DataError(path, f"expected a (H, W) float depth array, got {depth.dtype} {depth.shape}")
    depth = depth.astype(np.float32)
    depth[~np.isfinite(depth)] = 0.0
    return depth


def read_text_lines(path: str | Path, what: str = "text file") -> list[str]:
    """The lines of a text file; :class:`DataError` naming the file when it is missing or unreadable."""
    path = require_file(path, what)
    try:
        return path.read_text().splitlines()
    except (OSError, UnicodeDecodeError) as exc:
        raise DataError(path, f"unreadable {what} ({exc})") from exc


def read_json(path: str | Path) -> Any:
    path = require_file(path, "JSON file")
    try:
        return json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise DataError(path, f"unreadable JSON ({exc})") from exc


def read_matrix_txt(path: str | Path, shape: tuple[int, int]) -> np.ndarray:
    """A whitespace-separated numeric matrix of exactly ``shape`` (``inf``/``nan`` are parsed, not
    rejected)."""
    path = require_file(path, "matrix file")
    try:
        values = np.array(path.read_text().split(), dtype=np.float64)
    except (OSError, UnicodeDecodeError, ValueError) as exc:
        raise DataError(path, f"unreadable matrix file ({exc})") from exc
    if values.size != shape[0] * shape[1]:
        raise DataError(
            path,
            f"expected a {shape[0]}x{shape[1]} matrix ({shape[0] * shape[1]} numbers), got {values.size} "
            "numbers",
        )
    return values.reshape(shape)
