"""The minimal task in docs/tasks.md is real: written to a folder as it stands there, it runs its smoke
preset through the CLI and is listed by ``equiperceiver tasks --folder``."""

import json
import re
from pathlib import Path

from equiperceiver.cli import main

DOC = Path(__file__).resolve().parents[2] / "docs" / "tasks.md"


def test_minimal_example_from_the_docs_runs(tmp_path, capsys):
    text = DOC.read_text()
    code = re.search(r"```python\n(.*?)```", text, re.S).group(1)
    config = re.search(r"```yaml\n(.*?)```", text, re.S).group(1)
    folder = tmp_path / "my_tasks" / "my_depth"
    folder.mkdir(parents=True)
    (folder / "task.py").write_text(code)
    (folder / "config.yaml").write_text(config)
    assert main(["tasks", "--folder", str(tmp_path / "my_tasks")]) == 0
    assert "my_depth" in capsys.readouterr().out
    out = tmp_path / "run"
    assert main(["run", str(folder), "--preset", "smoke", "--out", str(out), "--quiet"]) == 0
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["task"] == "my_depth" and metrics["steps"] == 2 and "abs_rel" in metrics["dataset"]
    assert list((out / "previews").glob("*.png"))
