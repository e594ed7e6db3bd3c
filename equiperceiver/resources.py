"""Where the project's resources are: the model presets (``configs/``), the built-in task folders
(``tasks/``) and the benchmark scripts (``benchmarks/``). In a source checkout (and an editable install)
they sit beside the package; a wheel or a plain ``pip install .`` carries copies in
``equiperceiver/_bundled/`` (made by ``setup.py``). This is the one place that knows."""

from __future__ import annotations

from pathlib import Path

_PACKAGE_DIR = Path(__file__).resolve().parent
#: copies bundled into an installed (non-editable) package
BUNDLED_DIR = _PACKAGE_DIR / "_bundled"
#: the source checkout holding the package (meaningful only when nothing is bundled)
PROJECT_ROOT = _PACKAGE_DIR.parent


def _locate(name: str) -> Path:
    bundled = BUNDLED_DIR / name
    return bundled if bundled.is_dir() else PROJECT_ROOT / name


#: model presets: ``configs/model/*.yaml`` and ``configs/model/ablations/*.yaml``
CONFIGS_DIR = _locate("configs")
#: built-in task plugins, one folder each (``tasks/stereo_depth``)
BUILTIN_TASKS_DIR = _locate("tasks")
#: benchmark scripts run by ``equiperceiver bench``
BENCHMARKS_DIR = _locate("benchmarks")
