"""The fused kernels' build (``equiperceiver/nn/kernels/__init__.py``) survives what kills or breaks it: a
build killed mid-way leaves no lock that later processes wait on, concurrent processes build once and agree, a
truncated cached library is rebuilt instead of crashing the importing process, a missing compiler costs one
warning line; portable and native builds are cached apart.

Each case runs in subprocesses with their own ``TORCH_EXTENSIONS_DIR``; the cases that need a real build
(about a minute here) share one, made by a module-scoped fixture after everything that can go wrong before it.
"""

import hashlib
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

from equiperceiver.nn import kernels

REQUIRE = "EQUIPERCEIVER_REQUIRE_KERNELS"

# load() in a fresh process; where it returns a module, one kernel is checked against the PyTorch code
CHECK = """
import os, torch
from equiperceiver.nn import kernels
module = kernels.load()
print("MODULE", None if module is None else module.__file__, flush=True)
if module is not None:
    from e3nn import o3
    from equiperceiver.nn.norm import EquivariantLayerNorm
    irreps = o3.Irreps("8x0e+4x1o+4x2e")  # (fewer channels a group make the norm ill-conditioned)
    norm = EquivariantLayerNorm(irreps).double()
    x = torch.randn(7, irreps.dim, dtype=torch.float64)
    ys = []
    for flag in ("0", "1"):
        os.environ[kernels.ENV] = flag
        ys.append(norm(x))
    print("WORKS", bool((ys[0] - ys[1]).abs().max() < 1e-9), flush=True)
"""


def _env(cache: Path, **extra: str) -> dict:
    env = {k: v for k, v in os.environ.items() if not k.startswith("EQUIPERCEIVER_") and k != "CXX"}
    env["TORCH_EXTENSIONS_DIR"] = str(cache)
    env.update(extra)
    return env


def _run(cache: Path, timeout: float, code: str = CHECK, **extra: str) -> subprocess.CompletedProcess:
    command = [sys.executable, "-c", code]
    return subprocess.run(command, env=_env(cache, **extra), capture_output=True, text=True, timeout=timeout)


def _module_path(result) -> str:
    lines = [line for line in result.stdout.splitlines() if line.startswith("MODULE ")]
    assert len(lines) == 1, f"expected one MODULE line in the output, got:\n{result.stdout}\n{result.stderr}"
    return lines[0].split(" ", 1)[1]


def _works(result) -> bool:
    return "WORKS True" in result.stdout.splitlines()


def _has_compiler() -> bool:
    return shutil.which(os.environ.get("CXX", "c++")) is not None and shutil.which("ninja") is not None


def _need_compiler():
    if not _has_compiler():
        if os.environ.get(REQUIRE) == "1":
            pytest.fail(f"{REQUIRE}=1 but no C++ compiler or ninja found: the fused kernels can't be built")
        pytest.skip("no C++ compiler or ninja: the fused kernels can't be built here")


def _folder(cache: Path, native: bool = False) -> Path:
    """The build folder that a subprocess with ``_env(cache)`` uses."""
    with pytest.MonkeyPatch.context() as m:
        m.setenv("TORCH_EXTENSIONS_DIR", str(cache))
        m.delenv("CXX", raising=False)
        m.setenv(kernels.NATIVE_ENV, "1" if native else "0")
        return kernels._build_directory()


def _plant_truncated(cache: Path) -> Path:
    """A cached build whose library lost its second half after the build recorded it: the ``ready`` record of
    the whole file, the file cut short (a real extension module, torch's own, stands in for the kernels')."""
    folder = _folder(cache)
    folder.mkdir(parents=True)
    whole = Path(torch._C.__file__).read_bytes()
    library = folder / "equiperceiver_fused_kernels.so"
    library.write_bytes(whole[: len(whole) // 2])
    record = {"library": library.name, "size": len(whole), "sha256": hashlib.sha256(whole).hexdigest()}
    (folder / "ready").write_text(json.dumps(record))
    return library


@pytest.fixture(scope="module")
def shared_build(tmp_path_factory):
    """One real build, after all that can go wrong before it: a cache holding a truncated library, a build
    of it killed (SIGKILL to its whole process group) once torch's ``lock`` file exists, then two processes
    started together, then a third. ``(cache, truncated library, stale locks, [the three results])``."""
    _need_compiler()
    cache = tmp_path_factory.mktemp("shared")
    library = _plant_truncated(cache)
    victim = subprocess.Popen(
        [sys.executable, "-c", CHECK],
        env=_env(cache),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
    )
    deadline = time.monotonic() + 180
    while not list(cache.rglob("lock")):
        assert victim.poll() is None, f"the build to kill ended (exit {victim.returncode}) before locking"
        assert time.monotonic() < deadline, f"no torch lock file appeared under {cache} within 180 s"
        time.sleep(0.1)
    os.killpg(victim.pid, signal.SIGKILL)
    victim.wait()
    stale = list(cache.rglob("lock"))
    (library.parent / "lock").touch()  # also where torch's load would leave it building in the folder itself
    command = [sys.executable, "-c", CHECK]
    processes = [
        subprocess.Popen(command, env=_env(cache), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        for _ in range(2)
    ]
    results = []
    for process in processes:
        try:
            out, err = process.communicate(timeout=400)
        except subprocess.TimeoutExpired:
            for p in processes:
                p.kill()
            pytest.fail(f"load() after a killed build did not finish within 400 s (stale locks: {stale})")
        results.append(subprocess.CompletedProcess(process.args, process.returncode, out, err))
    results.append(_run(cache, timeout=120))  # the rebuilt library, imported as it is
    return cache, library, stale, results


@pytest.mark.slow
@pytest.mark.timeout(900)
def test_killed_build_does_not_block_and_concurrent_processes_build_once(shared_build):
    cache, library, stale, results = shared_build
    assert stale, "the killed build left no lock file: the case was not simulated"
    for result in results:
        assert result.returncode == 0, f"the process died (exit {result.returncode}): {result.stderr}"
        assert _works(result), result.stdout + result.stderr
    assert {_module_path(result) for result in results} == {str(library)}
    compiles = sum("compiling the fused CPU kernels" in result.stderr for result in results)
    assert compiles == 1, [result.stderr for result in results]
    assert not list(cache.rglob("lock")), "stale lock files remain"
    assert not [p for p in cache.rglob("build.*") if p.is_dir()], "scratch folders of builds remain"


@pytest.mark.slow
@pytest.mark.timeout(900)
def test_truncated_library_is_rebuilt_not_imported(shared_build):
    cache, library, _, results = shared_build
    warned = [line for result in results for line in result.stderr.splitlines() if str(library) in line]
    assert len(warned) == 1, [result.stderr for result in results]
    assert "truncated" in warned[0] and "rebuilding" in warned[0], warned[0]
    assert results[2].stderr.strip() == "", f"the rebuilt library should import silently: {results[2].stderr}"


@pytest.mark.slow
@pytest.mark.timeout(900)
def test_portable_build_is_the_default_and_recorded(shared_build):
    folder = shared_build[1].parent
    record = json.loads((folder / "ready").read_text())
    assert record["flags"] == list(kernels._PORTABLE_FLAGS)
    assert "-march=native" not in record["flags"] and "-ffp-contract=off" in record["flags"]
    library = folder / record["library"]
    assert record["size"] == library.stat().st_size and record["sha256"] == kernels._sha256(library)


def test_truncated_library_without_compiler_falls_back_in_one_line(tmp_path):
    cache = tmp_path / "cache"
    library = _plant_truncated(cache)
    result = _run(cache, timeout=120, PATH=str(tmp_path / "empty"))  # (CXX would change the build folder)
    assert result.returncode == 0, f"the process died (exit {result.returncode}): {result.stderr}"
    assert _module_path(result) == "None"
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, f"expected one warning line, got {len(lines)}:\n{result.stderr}"
    assert str(library) in lines[0] and "truncated" in lines[0] and "no C++ compiler found" in lines[0]


@pytest.mark.parametrize("how", ["CXX", "PATH"])
def test_no_compiler_costs_exactly_one_warning_line(tmp_path, how):
    cache = tmp_path / "cache"
    extra = {"CXX": "/nonexistent"} if how == "CXX" else {"PATH": str(tmp_path / "empty")}
    result = _run(cache, timeout=120, **extra)
    assert result.returncode == 0, result.stderr
    assert _module_path(result) == "None"
    lines = result.stderr.strip().splitlines()
    expected = "/nonexistent" if how == "CXX" else "c++; set CXX to choose one"
    assert len(lines) == 1, f"expected one warning line, got {len(lines)}:\n{result.stderr}"
    assert f"no C++ compiler found ({expected}" in lines[0] and kernels.ENV in lines[0], lines[0]
    assert "compiling" not in lines[0]
    assert not cache.exists(), "nothing should be written without a compiler"


def test_build_error_is_reported_by_its_first_error_line(tmp_path):
    _need_compiler()
    compiler = tmp_path / "broken-c++"  # answers torch's version checks, fails every compile
    compiler.write_text(
        '#!/bin/sh\ncase "$1" in --version|-v|-dumpversion|-dumpfullversion) exec c++ "$@";; esac\n'
        'echo "In file included from here.h:1," >&2\n'
        'echo "equivariant.cpp:1:1: error: broken on purpose" >&2\nexit 1\n'
    )
    compiler.chmod(0o755)
    cache = tmp_path / "cache"
    result = _run(cache, timeout=120, CXX=str(compiler))
    assert result.returncode == 0, result.stderr
    assert _module_path(result) == "None"
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 2 and "compiling the fused CPU kernels" in lines[0], lines  # and the warning
    assert "build failed: equivariant.cpp:1:1: error: broken on purpose (full log: " in lines[1], lines[1]
    assert "broken on purpose" in next(cache.glob("*/build.log")).read_text()


def test_unwritable_cache_falls_back_in_one_line(tmp_path):
    _need_compiler()
    (tmp_path / "file").write_text("")
    cache = tmp_path / "file" / "cache"  # a file in the way: the folder can't be created (also as root)
    result = _run(cache, timeout=120)
    assert result.returncode == 0, result.stderr
    assert _module_path(result) == "None"
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and "can't write the build folder" in lines[0] and str(cache) in lines[0], lines


def test_portable_and_native_builds_live_in_different_folders(tmp_path, monkeypatch):
    portable = _folder(tmp_path)
    native = _folder(tmp_path, native=True)
    assert portable != native and "native" in native.name and "native" not in portable.name
    monkeypatch.setenv(kernels.NATIVE_ENV, "1")
    assert "-march=native" in kernels.flags()
    monkeypatch.setenv(kernels.NATIVE_ENV, "0")
    assert "-march=native" not in kernels.flags() and "-ffp-contract=off" in kernels.flags()
    # a portable build is the same on every CPU of one kind; a native one is the CPU model's
    monkeypatch.setattr(kernels, "_cpu_model", lambda: "another CPU")
    assert _folder(tmp_path) == portable
    assert _folder(tmp_path, native=True) != native


def test_disabled_kernels_take_the_pytorch_path_without_building(tmp_path):
    cache = tmp_path / "cache"
    code = """
import torch
from e3nn import o3
from equiperceiver.nn import kernels
from equiperceiver.nn.norm import EquivariantLayerNorm
irreps = o3.Irreps("4x0e+2x1o")
x = torch.randn(5, irreps.dim, requires_grad=True)
EquivariantLayerNorm(irreps)(x).sum().backward()
print("LOADED", "module" in kernels._state, kernels.usable(x) is None)
"""
    result = _run(cache, timeout=120, code=code, **{kernels.ENV: "0"})
    assert result.returncode == 0, result.stderr
    assert "LOADED False True" in result.stdout, result.stdout + result.stderr
    assert "compiling" not in result.stderr and "KernelWarning" not in result.stderr, result.stderr
    assert not cache.exists(), "nothing should be built with the kernels disabled"
