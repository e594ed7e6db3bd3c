"""Where the project's resources are: the model presets (``configs/``), the built-in task folders
(``tasks/``) and the benchmark scripts (``benchmarks/``). Today they sit beside the package in a source
checkout; this is the one place that knows."""

from __future__ import annotations

from pathlib import Path

#: the source checkout holding the package
PROJECT_ROOT = Path(__file__).resolve().parents[1]
#: model presets: ``configs/model/*.yaml`` and ``configs/model/ablations/*.yaml``
CONFIGS_DIR = PROJECT_ROOT / "configs"
#: built-in task plugins, one folder each (``tasks/stereo_depth``)
BUILTIN_TASKS_DIR = PROJECT_ROOT / "tasks"
#: benchmark scripts run by ``equiperceiver bench``
BENCHMARKS_DIR = PROJECT_ROOT / "benchmarks"
