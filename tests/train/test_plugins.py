"""Plugin discovery by folder and entry point; broken plugins are reported by name and do not hide the
others."""

import importlib.metadata
import re
import textwrap

import pytest

from equiperceiver.cli import main
from equiperceiver.tasks import TaskLoadError, discover_tasks, load_task, registry

GOOD = """
from dataclasses import dataclass
from equiperceiver.tasks import TaskSpec

@dataclass
class Cfg:
    size: int = 1

TASK = TaskSpec(name="{name}", description="a {name} task", config_class=Cfg, build=lambda cfg: cfg)
"""


def _write(root, name, code):
    folder = root / name
    folder.mkdir()
    (folder / "task.py").write_text(textwrap.dedent(code))
    return folder


@pytest.fixture
def plugin_root(tmp_path):
    _write(tmp_path, "good_one", GOOD.format(name="good_one"))
    _write(tmp_path, "broken_import", "import does_not_exist_anywhere\n")
    _write(tmp_path, "not_a_spec", "TASK = 42\n")
    _write(tmp_path, "no_task", "x = 1\n")
    (tmp_path / "not_a_plugin").mkdir()  # no task.py: ignored
    return tmp_path


def test_folder_discovery_reports_broken_plugins_by_name(plugin_root):
    found, errors = discover_tasks([plugin_root])
    assert list(found) == ["good_one"]
    assert found["good_one"].description == "a good_one task"
    messages = {e.plugin.split("/")[-1]: e.cause for e in errors}
    assert (
        "ModuleNotFoundError" in messages["broken_import"]
        and "does_not_exist_anywhere" in messages["broken_import"]
    )
    assert "expected a TaskSpec, got int" in messages["not_a_spec"]
    assert "defines no TASK" in messages["no_task"]


def test_load_by_path_and_clear_error(plugin_root):
    assert load_task(plugin_root / "good_one").name == "good_one"
    with pytest.raises(TaskLoadError, match="broken_import: import failed: ModuleNotFoundError"):
        load_task(plugin_root / "broken_import")
    with pytest.raises(TaskLoadError, match="no such registered task"):
        load_task("no_task_by_this_name_anywhere")


def test_tasks_command_lists_good_and_errors(plugin_root, capsys):
    assert main(["tasks", "--folder", str(plugin_root)]) == 0
    out = capsys.readouterr().out
    assert "stereo_depth" in out and re.search(r"good_one +a good_one task", out)
    assert "ERROR task plugin" in out and "broken_import" in out


def test_entry_point_tasks(tmp_path, monkeypatch):
    pkg = tmp_path / "ep_task_pkg"
    pkg.mkdir()
    (pkg / "__init__.py").write_text(textwrap.dedent(GOOD.format(name="from_entry_point")))
    monkeypatch.syspath_prepend(str(tmp_path))
    eps = [
        importlib.metadata.EntryPoint("from_entry_point", "ep_task_pkg:TASK", registry.ENTRY_POINT_GROUP),
        importlib.metadata.EntryPoint(
            "bad_entry_point", "ep_task_pkg_missing:TASK", registry.ENTRY_POINT_GROUP
        ),
    ]
    monkeypatch.setattr(registry, "_entry_points", lambda: eps)
    found, errors = discover_tasks([])
    assert found["from_entry_point"].source == "entry point ep_task_pkg:TASK"
    assert len(errors) == 1 and errors[0].plugin.startswith("bad_entry_point")
    assert load_task("from_entry_point").name == "from_entry_point"


def test_builtin_tasks_are_found():
    found, errors = discover_tasks()
    assert "stereo_depth" in found, errors


MARKER_THEN_GOOD = (
    """
from pathlib import Path
Path({marker!r}).write_text("a folder in the cwd was imported")
"""
    + GOOD
)


def test_a_bare_name_is_the_registered_task_never_a_folder_in_the_cwd(tmp_path, monkeypatch):
    from pathlib import Path

    from equiperceiver.resources import BUILTIN_TASKS_DIR

    marker = tmp_path / "EXECUTED"
    for name in ("stereo_depth", "only_here"):
        _write(tmp_path, name, MARKER_THEN_GOOD.format(marker=str(marker), name=name))
    monkeypatch.chdir(tmp_path)
    assert Path(load_task("stereo_depth").source) == (BUILTIN_TASKS_DIR / "stereo_depth").resolve()
    with pytest.raises(TaskLoadError, match=r"no such registered task .*stereo_depth.*\./only_here"):
        load_task("only_here")
    assert not marker.exists()
    # written as a path, the folder is the user's choice
    assert load_task("./only_here").source == str((tmp_path / "only_here").resolve()) and marker.exists()
