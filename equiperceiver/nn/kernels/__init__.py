"""Fused CPU kernels as ``torch.library`` ops (``torch.ops.equiperceiver.*``, :mod:`.ops`): the equivariant
layer norm, the vector-neuron nonlinearity, the per-type products of an equivariant linear (matrix products or
row loops), the Wigner-D rotation of irreps features and the canonical frame, each with a backward op.

At the small presets' 128-row latents these layers are bound by the number of small PyTorch kernels they
launch (a linear about 15 forward and 25 backward, a norm 15 and 35), not by arithmetic; one C++ function
forward and one backward (loops over the rows, or a few ATen calls with no autograd graph) does the same work
1.5-4x faster. The modules ask :func:`fused` once per call: float32 and float64 CPU tensors take the ops
(also under ``torch.compile``, which traces them through their fake implementations); anything else (CUDA,
bfloat16, half; CPU autocast for the linears) takes the PyTorch code, which stays the reference.

Sources: one ``*.cpp`` per op (``norm``, ``vector_neuron``, ``linear``, ``small_linear``, ``rotate_irreps``,
``frame``; ``stereo`` and ``matching``: the inference-only ops of the classical refinement and of the
model's plane sweep), ``common.h`` shared by them, ``sampling.h`` the bilinear sampling of the last two,
``bindings.cpp`` the Python module around them. The op schemas, fake
implementations and autograd formulas are Python (:mod:`.ops`, defined at import, no build needed); the
extension, built on first use, registers the CPU implementations (``TORCH_LIBRARY_IMPL``) when imported.

Build. The extension is compiled with ``torch.utils.cpp_extension`` on first use (about a minute) into a
folder under ``TORCH_EXTENSIONS_DIR`` (by default ``~/.cache/torch_extensions``) named by a hash of the
sources, the torch and Python versions, the compiler (``CXX``, default ``c++``) and the flags. Builds are
serialised by an OS lock on ``<folder>.lock`` beside the folder (released when its holder dies, however it
dies) and run in a fresh scratch folder whose library is renamed into place, so a killed build leaves nothing
that later processes wait on or import. The ``ready`` file records the library's size and sha256; a library
that does not match (truncated, corrupt) is rebuilt, with a warning naming it, instead of being imported. A
process waits at most 15 minutes for another's build, then takes the PyTorch path.

Environment:

- ``EQUIPERCEIVER_FUSED_KERNELS=0``: the modules run their PyTorch code (nothing is built). That code stays
  the reference: the tests check the kernels against it. Without a C++ compiler, or where the build fails,
  the modules fall back to it with one warning line giving the reason.
- ``EQUIPERCEIVER_NATIVE_KERNELS=1``: compile for this CPU (``-march=native``), faster on CPUs with wider
  vectors, but float32 results then depend on the CPU that compiled the library (vector width of the
  reductions); the folder name says ``native`` and its key includes the CPU model. The default build is
  portable: baseline instructions of the architecture and ``-ffp-contract=off`` (no fused multiply-adds), so
  one cached build serves, and rounds the same on, every machine of one architecture.
"""

from __future__ import annotations

import contextlib
import hashlib
import importlib.util
import json
import logging
import os
import platform
import shlex
import shutil
import sys
import tempfile
import threading
import time
import warnings
from pathlib import Path

import torch

try:
    import fcntl
except ImportError:  # no flock (Windows): concurrent builds are still safe, only duplicated
    fcntl = None

ENV = "EQUIPERCEIVER_FUSED_KERNELS"
NATIVE_ENV = "EQUIPERCEIVER_NATIVE_KERNELS"
_FOLDER = Path(__file__).parent
_SOURCES = tuple(sorted(_FOLDER.glob("*.cpp")))  # one per op, and bindings.cpp
_HEADERS = tuple(sorted(_FOLDER.glob("*.h")))
_NAME = "equiperceiver_fused_kernels"
# -fno-math-errno / -fno-trapping-math change no result (no errno from sqrt, no trap flags): they let loops
# with a square root or a float-to-int conversion vectorise
_PORTABLE_FLAGS = ("-O3", "-ffp-contract=off", "-fno-math-errno", "-fno-trapping-math", "-fopenmp")
_NATIVE_FLAGS = ("-O3", "-march=native", "-fno-math-errno", "-fno-trapping-math", "-fopenmp")
_LOCK_WAIT_S = 900.0  # longest wait for another process's build before falling back
_state: dict = {}
_guard = threading.Lock()
log = logging.getLogger(__name__)


class KernelWarning(UserWarning):
    """The fused kernels can't be used (the PyTorch path serves) or their cached build was broken."""


class _Unavailable(Exception):
    """Why the kernels can't be built here, as one line."""


def enabled() -> bool:
    """Whether the kernels may be used (``EQUIPERCEIVER_FUSED_KERNELS`` is not ``0``)."""
    return os.environ.get(ENV, "1") != "0"


def native() -> bool:
    """Whether the build is for this CPU only (``EQUIPERCEIVER_NATIVE_KERNELS=1``)."""
    return os.environ.get(NATIVE_ENV, "0") == "1"


def flags() -> tuple[str, ...]:
    """The compiler flags of the build that :func:`load` uses."""
    return _NATIVE_FLAGS if native() else _PORTABLE_FLAGS


def _compiler() -> str:
    return os.environ.get("CXX", "c++")


def _build_directory() -> Path:
    """A folder per set of sources, torch and Python version, compiler and flags (and CPU model for a native
    build): a cached build is imported directly (a few ms; torch's ``load`` re-checks it with ninja, about
    2 s)."""
    root = Path(os.environ.get("TORCH_EXTENSIONS_DIR", Path.home() / ".cache" / "torch_extensions"))
    parts = [torch.__version__, str(sys.implementation.cache_tag), platform.machine(), _compiler(), *flags()]
    if native():
        parts.append(_cpu_model())  # -march=native: a build is this CPU's
    digest = hashlib.sha256("\0".join(parts).encode())
    for path in (*_SOURCES, *_HEADERS):  # every source and header, by name and content
        digest.update(f"\0{path.name}\0".encode() + path.read_bytes())
    key = digest.hexdigest()[:16]
    return root / f"{_NAME}_{'native_' if native() else ''}{key}"


def _cpu_model() -> str:
    try:
        info = Path("/proc/cpuinfo").read_text()
    except OSError:
        return platform.processor()
    lines = [line for line in info.splitlines() if line.startswith(("model name", "flags"))]
    return " ".join(sorted(set(lines)))


def _sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with path.open("rb") as file:
        for block in iter(lambda: file.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def _write_atomic(path: Path, text: str) -> None:
    tmp = path.with_name(f"{path.name}.{os.getpid()}.tmp")
    tmp.write_text(text)
    tmp.replace(path)


def _verified(directory: Path) -> tuple[Path | None, str | None]:
    """``(library, None)`` for a complete build that matches its ``ready`` record; ``(None, None)`` where
    nothing was built; ``(None, problem)`` where the record or the library is broken."""
    ready = directory / "ready"
    try:
        record = json.loads(ready.read_text())
        library = directory / record["library"]
        size, sha256 = int(record["size"]), str(record["sha256"])
    except FileNotFoundError:
        return None, None
    except (OSError, ValueError, KeyError, TypeError) as error:
        return None, f"{ready} is not a build record (expected JSON with library, size, sha256: {error})"
    try:
        actual = library.stat().st_size
    except OSError:
        return None, f"{library} is missing (expected {size} bytes, recorded in {ready})"
    if actual != size:
        return None, f"{library} is {actual} bytes, expected {size} (truncated or corrupt)"
    if _sha256(library) != sha256:
        return None, f"{library} does not match the sha256 recorded in {ready} (corrupt)"
    return library, None


def _import(path: Path):
    spec = importlib.util.spec_from_file_location(_NAME, path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _check_tools() -> None:
    compiler = _compiler()
    program = (shlex.split(compiler) or [""])[0]
    if not program or shutil.which(program) is None:
        hint = "" if "CXX" in os.environ else "; set CXX to choose one"
        raise _Unavailable(f"no C++ compiler found ({compiler or 'CXX is empty'}{hint})")
    if shutil.which("ninja") is None:
        raise _Unavailable("ninja not found on PATH (pip install ninja)")


def missing_tools() -> str | None:
    """Why the kernels can't be built here (no compiler, no ninja), or None when they can."""
    try:
        _check_tools()
    except _Unavailable as problem:
        return str(problem)
    return None


@contextlib.contextmanager
def _exclusive(lock: Path):
    """Holds ``lock`` against other processes (an flock: released when the holder exits or is killed)."""
    if fcntl is None:
        yield
        return
    with lock.open("a") as file:
        start = time.monotonic()
        try:
            fcntl.flock(file, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            log.warning("equiperceiver: waiting for another process compiling the fused kernels (%s)", lock)
            while True:
                time.sleep(0.2)
                try:
                    fcntl.flock(file, fcntl.LOCK_EX | fcntl.LOCK_NB)
                    break
                except BlockingIOError:
                    if time.monotonic() - start > _LOCK_WAIT_S:
                        raise _Unavailable(
                            f"timed out after {_LOCK_WAIT_S:.0f} s waiting for {lock} (held by another build)"
                        ) from None
        try:
            yield
        finally:
            fcntl.flock(file, fcntl.LOCK_UN)


def _clean(directory: Path) -> None:
    """Removes what killed builds left (only called under the lock, so nothing here is in use)."""
    (directory / "lock").unlink(missing_ok=True)  # torch's FileBaton of a build in this folder itself
    for scratch in directory.glob("build.*"):
        if scratch.is_dir():
            shutil.rmtree(scratch, ignore_errors=True)


def _first_error(text: str) -> str:
    lines = [line.strip() for line in text.splitlines() if line.strip()]
    for marker in ("error:", "error", "FAILED"):
        for line in lines:
            if marker in line and not line.startswith("[") and "Error building extension" not in line:
                return line
    return lines[0] if lines else "no output"


def _compile(scratch: Path, log_file: Path):
    """torch's ``load`` in ``scratch``, its warnings and log kept out of the console (written to ``log_file``
    if the build fails)."""
    from torch.utils.cpp_extension import load as load_extension

    torch_log = logging.getLogger("torch.utils.cpp_extension")
    disabled, torch_log.disabled = torch_log.disabled, True
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            try:
                return load_extension(
                    name=_NAME,
                    sources=[str(path) for path in _SOURCES],
                    extra_cflags=list(flags()),
                    extra_ldflags=["-fopenmp"],
                    build_directory=str(scratch),
                    verbose=False,
                )
            except Exception as error:
                text = "\n".join([str(error), *(str(w.message) for w in caught)])
                with contextlib.suppress(OSError):
                    _write_atomic(log_file, text)
                raise _Unavailable(f"build failed: {_first_error(text)} (full log: {log_file})") from error
    finally:
        torch_log.disabled = disabled


def _build(directory: Path, problem: str | None):
    _check_tools()
    try:
        directory.mkdir(parents=True, exist_ok=True)
        lock = directory.with_name(directory.name + ".lock")
        lock.touch()
    except OSError as error:
        reason = f"{type(error).__name__}: {error}"
        raise _Unavailable(f"can't write the build folder {directory} ({reason})") from None
    with _exclusive(lock):
        library, _ = _verified(directory)
        if library is not None:  # another process built it while this one waited
            return _import(library)
        if fcntl is not None:  # without the OS lock, another build may be running in its scratch folder
            _clean(directory)
        if problem is not None:  # (the record stays: if this build dies too, the next one says so again)
            warnings.warn(f"equiperceiver: {problem}; rebuilding the fused CPU kernels", KernelWarning, 2)
        log.warning("equiperceiver: compiling the fused CPU kernels in %s (about a minute, once)", directory)
        scratch = Path(tempfile.mkdtemp(prefix="build.", dir=directory))
        try:
            module = _compile(scratch, directory / "build.log")
            built = Path(module.__file__)
            library = directory / built.name
            os.replace(built, library)  # atomic: a process importing it sees the old file or the new one
            module.__file__ = module.__spec__.origin = str(library)  # where later processes import it
            record = {"library": library.name, "size": library.stat().st_size, "sha256": _sha256(library)}
            record.update(flags=list(flags()), torch=torch.__version__, compiler=_compiler())
            _write_atomic(directory / "ready", json.dumps(record, indent=1))
        finally:
            shutil.rmtree(scratch, ignore_errors=True)
    return module


def _load():
    directory = _build_directory()
    library, problem = _verified(directory)
    if library is not None:
        return _import(library)
    try:
        return _build(directory, problem)
    except _Unavailable as error:
        raise _Unavailable(f"{problem}, and rebuilding failed: {error}" if problem else str(error)) from None


def load():
    """The compiled extension (building it on first use), or None where it can't be built (warns once, one
    line)."""
    if "module" in _state:
        return _state["module"]
    with _guard:
        if "module" not in _state:
            module = None
            try:
                module = _load()
            except Exception as error:  # no compiler, no headers, unwritable cache: the PyTorch path serves
                if isinstance(error, _Unavailable):
                    reason = " ".join(str(error).split())
                else:  # its first line: one line in all
                    reason = f"{type(error).__name__}: {(str(error).strip().splitlines() or [''])[0]}"
                warnings.warn(
                    f"equiperceiver: fused CPU kernels unavailable: {reason}; using the PyTorch "
                    f"implementations (set {ENV}=0 to silence this)",
                    KernelWarning,
                    stacklevel=2,
                )
            _state["module"] = module
    return _state["module"]


_DTYPES = (torch.float32, torch.float64)


@torch.compiler.assume_constant_result
def available() -> bool:
    """Whether the ops can run here: enabled and the extension built (it is built on the first call). Under
    ``torch.compile`` read once, at tracing."""
    return enabled() and load() is not None


def fused(x: torch.Tensor, *others: torch.Tensor | None, allow_autocast: bool = True) -> bool:
    """Whether a module's call on ``x`` takes the fused ops: ``x`` a float32 or float64 CPU tensor, ``others``
    (parameters; None: absent) of its dtype and device, the ops :func:`available`, and with
    ``allow_autocast=False`` (products that CPU autocast would run in its dtype) no autocast."""
    if x.device.type != "cpu" or x.dtype not in _DTYPES:
        return False
    for t in others:
        if t is not None and (t.dtype != x.dtype or t.device.type != "cpu"):
            return False
    if not allow_autocast and torch.is_autocast_enabled("cpu"):
        return False
    return available()


def fused_float32(*tensors: torch.Tensor) -> bool:
    """Whether the inference-only ops (float32 only: ``stereo.cpp``, ``matching.cpp``) take ``tensors``: all
    float32 and :func:`fused`."""
    return all(t.dtype == torch.float32 for t in tensors) and fused(*tensors)


def usable(x: torch.Tensor):
    """The extension when ``x`` may run through the ops (:func:`fused`), else None."""
    return load() if fused(x) else None


from equiperceiver.nn.kernels import ops  # noqa: E402, F401  (the op definitions; no build)
