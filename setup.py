"""Bundles the built-in task plugins (``tasks/``), the model presets (``configs/``) and the benchmark scripts
(``benchmarks/``) into the wheel as ``equiperceiver/_bundled/``. In the source tree they sit beside the
package, where an editable install reads them directly; ``equiperceiver/resources.py`` finds either.
Everything else is in pyproject.toml."""

import shutil
from pathlib import Path

from setuptools import setup
from setuptools.command.build_py import build_py

BUNDLED = ("tasks", "configs", "benchmarks")


class BuildPyWithResources(build_py):
    def run(self):
        super().run()
        if getattr(self, "editable_mode", False):
            return
        root = Path(__file__).resolve().parent
        target = Path(self.build_lib) / "equiperceiver" / "_bundled"
        for name in BUNDLED:
            shutil.copytree(
                root / name,
                target / name,
                dirs_exist_ok=True,
                ignore=shutil.ignore_patterns("__pycache__", "*.pyc", "runs", "outputs"),
            )


setup(cmdclass={"build_py": BuildPyWithResources})
