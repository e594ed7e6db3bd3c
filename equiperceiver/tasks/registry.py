"""Finding tasks: folders under ``tasks/`` (or any path) and the ``equiperceiver.tasks`` entry-point group.

A folder task is a directory with ``task.py`` (or ``__init__.py``) defining ``TASK`` (a
:class:`TaskSpec`); it is imported as a package of its own (relative imports work) under the module
name ``equiperceiver_task_<folder>_<hash of its path>`` (two folders of one name stay distinct): no
``sys.path`` changes. Every plugin is validated when it loads: a task class that lacks a method the run
loop calls is rejected with the names of what is missing. An entry point names a ``TaskSpec``
object (``my_pkg.task:TASK``) or a function returning one. A plugin that fails to import or is
malformed yields a :class:`TaskLoadError` naming the plugin and the cause; the others still load.

Users name a task by its registered name (``stereo_depth``: a built-in folder or an entry point) or by a
folder written as a path (``./stereo_depth``, ``tasks/stereo_depth``); a bare name never imports a folder
of that name in the current directory.
"""

from __future__ import annotations

import hashlib
import importlib.metadata
import importlib.util
import inspect
import os
import sys
import typing
import warnings
from pathlib import Path

from equiperceiver.resources import BUILTIN_TASKS_DIR
from equiperceiver.tasks.interface import TaskSpec, missing_members

ENTRY_POINT_GROUP = "equiperceiver.tasks"


class TaskLoadError(RuntimeError):
    """A task plugin could not be loaded; ``plugin`` names it, the message gives the cause."""

    def __init__(self, plugin: str, cause: str):
        super().__init__(f"task plugin {plugin}: {cause}")
        self.plugin = plugin
        self.cause = cause


def _check_spec(obj, plugin: str) -> TaskSpec:
    if callable(obj) and not isinstance(obj, TaskSpec):
        try:
            obj = obj()
        except Exception as err:  # noqa: BLE001 - report any plugin failure with its cause
            raise TaskLoadError(
                plugin, f"calling its task factory failed: {type(err).__name__}: {err}"
            ) from err
    if not isinstance(obj, TaskSpec):
        raise TaskLoadError(plugin, f"expected a TaskSpec, got {type(obj).__name__}")
    for name in ("name", "description"):
        if not isinstance(getattr(obj, name), str) or not getattr(obj, name):
            raise TaskLoadError(plugin, f"TaskSpec.{name} must be a non-empty string")
    if not callable(obj.build):
        raise TaskLoadError(plugin, "TaskSpec.build must be callable")
    task_class = _built_class(obj.build)
    if task_class is not None:
        check_task_class(task_class, plugin)
    return obj


def _built_class(build) -> type | None:
    """The class ``build`` makes: ``build`` itself when it is a class, else its return annotation (if a
    class)."""
    if inspect.isclass(build):
        return build
    try:
        hint = typing.get_type_hints(build).get("return")
    except Exception:  # noqa: BLE001 - unresolvable annotations: the task is checked when it is built
        return None
    return hint if inspect.isclass(hint) else None


def check_task_class(cls: type, plugin: str) -> None:
    """Raise :class:`TaskLoadError` naming ``plugin``, the class and every missing member."""
    missing = missing_members(cls)
    if missing:
        raise TaskLoadError(
            plugin,
            f"task class {cls.__name__} does not implement {', '.join(missing)} "
            "(see equiperceiver.tasks.Task)",
        )
    try:
        if inspect.isclass(cls) and hasattr(cls, "inputs") and hasattr(cls, "queries"):
            from equiperceiver.model.contract import INPUT_KINDS, QUERY_KINDS

            if cls.inputs not in INPUT_KINDS or cls.queries not in QUERY_KINDS:
                raise ValueError(
                    f"inputs {cls.inputs!r} / queries {cls.queries!r}: expected a model input "
                    f"({', '.join(t.__name__ for t in INPUT_KINDS)}) and a query type "
                    f"({', '.join(t.__name__ for t in QUERY_KINDS)})"
                )
    except ValueError as err:
        raise TaskLoadError(plugin, f"task class {cls.__name__}: {err}") from None


def load_task_folder(path: str | Path) -> TaskSpec:
    """Import the task in folder ``path`` and return its ``TASK``."""
    folder = Path(path).resolve()
    plugin = str(path)
    if not folder.is_dir():
        raise TaskLoadError(plugin, "not a folder")
    entry = folder / "task.py"
    init = folder / "__init__.py"
    if not entry.is_file() and not init.is_file():
        raise TaskLoadError(plugin, "no task.py or __init__.py in the folder")
    # the path's hash keeps two folders of one name apart (each its own module, its own TASK)
    package = f"equiperceiver_task_{folder.name}_{hashlib.sha1(str(folder).encode()).hexdigest()[:10]}"
    try:
        if package not in sys.modules:
            spec = importlib.util.spec_from_file_location(
                package, init if init.is_file() else entry, submodule_search_locations=[str(folder)]
            )
            module = importlib.util.module_from_spec(spec)
            sys.modules[package] = module
            try:
                spec.loader.exec_module(module)
            except BaseException:
                del sys.modules[package]
                raise
        module = sys.modules[package]
        if not hasattr(module, "TASK") and entry.is_file() and init.is_file():
            module = importlib.import_module(f"{package}.task")
    except Exception as err:  # noqa: BLE001
        raise TaskLoadError(plugin, f"import failed: {type(err).__name__}: {err}") from err
    if not hasattr(module, "TASK"):
        raise TaskLoadError(plugin, "defines no TASK (a TaskSpec)")
    spec_obj = _check_spec(module.TASK, plugin)
    default = spec_obj.default_config or (
        folder / "config.yaml" if (folder / "config.yaml").is_file() else None
    )
    return TaskSpec(
        spec_obj.name,
        spec_obj.description,
        spec_obj.config_class,
        spec_obj.build,
        default,
        source=str(folder),
    )


def _entry_points():
    return list(importlib.metadata.entry_points(group=ENTRY_POINT_GROUP))


def load_entry_point(ep) -> TaskSpec:
    plugin = f"{ep.name} (entry point {ep.value})"
    try:
        obj = ep.load()
    except Exception as err:  # noqa: BLE001
        raise TaskLoadError(plugin, f"import failed: {type(err).__name__}: {err}") from err
    spec = _check_spec(obj, plugin)
    return TaskSpec(
        spec.name,
        spec.description,
        spec.config_class,
        spec.build,
        spec.default_config,
        source=f"entry point {ep.value}",
    )


def discover_tasks(folders: list[Path] | None = None) -> tuple[dict[str, TaskSpec], list[TaskLoadError]]:
    """All tasks found, by name, and the errors of those that failed (never raised here).

    Folder tasks come from each folder's sub-folders (default: the built-in ``tasks/``); entry-point
    tasks from installed packages. A name found twice keeps the first (folders first) and warns.
    """
    found: dict[str, TaskSpec] = {}
    errors: list[TaskLoadError] = []
    for root in folders if folders is not None else [BUILTIN_TASKS_DIR]:
        if not Path(root).is_dir():
            continue
        for sub in sorted(Path(root).iterdir()):
            if (
                not sub.is_dir()
                or sub.name.startswith((".", "_"))
                or not ((sub / "task.py").is_file() or (sub / "__init__.py").is_file())
            ):
                continue
            try:
                _add(found, load_task_folder(sub))
            except TaskLoadError as err:
                errors.append(err)
    for ep in _entry_points():
        try:
            _add(found, load_entry_point(ep))
        except TaskLoadError as err:
            errors.append(err)
    return found, errors


def _add(found: dict, spec: TaskSpec) -> None:
    if spec.name in found:
        warnings.warn(
            f"task {spec.name!r} from {spec.source} ignored: already registered from "
            f"{found[spec.name].source}",
            stacklevel=3,
        )
        return
    found[spec.name] = spec


def is_task_path(ref: str | Path) -> bool:
    """Whether ``ref`` names a task folder: a :class:`~pathlib.Path`, or text with a path separator or
    starting with ``.`` or ``~``. Anything else is a registered task name, whatever folders the cwd holds."""
    if isinstance(ref, Path):
        return True
    separators = {"/", os.sep} | ({os.altsep} if os.altsep else set())
    return ref.startswith((".", "~")) or any(sep in ref for sep in separators)


def _registered(name: str) -> tuple[TaskSpec | None, dict[str, TaskSpec], list[TaskLoadError]]:
    """The task registered as ``name`` (or None), and, when it is not found, every task found and the
    plugins that failed to load."""
    if name and BUILTIN_TASKS_DIR.is_dir() and (BUILTIN_TASKS_DIR / name).is_dir():
        return load_task_folder(BUILTIN_TASKS_DIR / name), {}, []
    for ep in _entry_points():
        if ep.name == name:
            return load_entry_point(ep), {}, []
    known, errors = discover_tasks()
    return known.get(name), known, errors


def load_task(name_or_path: str | Path) -> TaskSpec:
    """``stereo_depth`` (a registered name) or a folder written as a path (``tasks/stereo_depth``,
    ``./stereo_depth``, an absolute path, a :class:`~pathlib.Path`). A bare name never imports a folder of
    that name in the cwd (a cloned repo or unpacked data set there would run)."""
    if is_task_path(name_or_path):
        folder = Path(name_or_path).expanduser()
        if not folder.is_dir():
            known, _ = discover_tasks()
            raise TaskLoadError(
                str(name_or_path),
                f"no such folder (registered tasks, run by name: {', '.join(sorted(known)) or 'none'})",
            )
        return load_task_folder(folder)
    name = str(name_or_path)
    spec, known, errors = _registered(name)
    if spec is not None:
        return spec
    hint = f"registered: {', '.join(sorted(known)) or 'none'}"
    if errors:
        hint += "; plugins that failed to load: " + "; ".join(str(e) for e in errors)
    here = Path(name)
    if here.is_dir() and ((here / "task.py").is_file() or (here / "__init__.py").is_file()):
        hint += f"; for the task folder {name} here write it as a path: ./{name}"
    raise TaskLoadError(name, f"no such registered task ({hint})")


def load_registered_task(name: str) -> TaskSpec:
    """The task registered as ``name`` (a built-in task folder of this install or an installed entry point),
    never a folder named by a path: what loading a checkpoint uses, so a checkpoint cannot choose code to
    run."""
    name = str(name)
    if not name or not all(c.isalnum() or c in "_-" for c in name):
        raise TaskLoadError(
            name,
            "not a registered task name (a checkpoint names its task by name only; "
            "pass --task PATH to load a task folder you trust)",
        )
    spec, known, _ = _registered(name)
    if spec is not None:
        return spec
    raise TaskLoadError(
        name,
        "no such registered task (known: "
        + (", ".join(sorted(known)) or "none")
        + "); pass --task PATH to load a task folder you trust",
    )
