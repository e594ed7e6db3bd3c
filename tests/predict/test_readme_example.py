"""The README's "Predict depth for your own images" example runs as printed."""

from __future__ import annotations

import re
from pathlib import Path

README = Path(__file__).resolve().parents[2] / "README.md"


def test_readme_predict_example_runs(capsys):
    text = README.read_text()
    section = text[text.index("## Predict depth for your own images") :]
    code = re.search(r"```python\n(.*?)```", section, re.DOTALL).group(1)
    exec(compile(code, "README.md", "exec"), {})
    assert "(2, 120, 160) [(0, 1)]" in capsys.readouterr().out
