"""The render benchmark script runs and prints its figures (tiny sizes: a smoke test, not a measurement)."""

from __future__ import annotations

import re
import runpy
import sys

from data_helpers import REPO_ROOT


def test_bench_synth_prints_views_per_second(monkeypatch, capsys):
    script = REPO_ROOT / "benchmarks" / "bench_synth.py"
    monkeypatch.setattr(
        sys, "argv", [str(script), "--size", "24x32", "--views", "3", "--scenes", "1", "--items", "1"]
    )
    runpy.run_path(str(script), run_name="__main__")
    out = capsys.readouterr().out
    match = re.search(r"rendered views per second at 24x32: ([\d.]+) shaded", out)
    assert match and float(match.group(1)) > 0
    assert "items/s" in out
