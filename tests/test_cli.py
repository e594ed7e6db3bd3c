"""The command line: help and version; one grammar of common flags (``--quiet``, ``--overwrite``, ``--json``,
``--device``) taken from the shared group in ``commands/common.py`` by every command that has them; ``--json``
prints one parseable JSON object and nothing else."""

import argparse
import json
import math
import subprocess
import sys

import pytest

from equiperceiver import __version__
from equiperceiver.cli import build_parser, main
from equiperceiver.commands.common import COMMON_TITLE, print_json


def test_help_and_version(capsys):
    assert main([]) == 0
    assert "COMMAND" in capsys.readouterr().out
    out = subprocess.run(
        [sys.executable, "-m", "equiperceiver.cli", "--version"], capture_output=True, text=True, check=True
    )
    assert out.stdout.strip() == f"equiperceiver {__version__}"
    out = subprocess.run(["equiperceiver", "--help"], capture_output=True, text=True, check=True)
    assert "usage: equiperceiver" in out.stdout


COMMON_FLAGS = {"--quiet", "--no-progress", "--overwrite", "--json", "--device"}
# which common flags each command takes: progress bars -> --quiet, writes files -> --overwrite, prints
# results -> --json, runs a model on a device of the user's choice -> --device
EXPECTED = {
    "tasks": {"--json"},
    "run": {"--quiet", "--overwrite", "--device"},
    "eval": {"--quiet", "--overwrite", "--json", "--device"},
    "info": {"--json"},
    "check-equivariance": {"--json"},
    "bench": {"--json"},
    "synth": {"--quiet", "--overwrite"},
    "sfm": {"--quiet", "--overwrite"},
    "predict": {"--quiet", "--overwrite", "--json", "--device"},
    "reconstruct": {"--quiet", "--overwrite", "--json", "--device"},
    "export": {"--overwrite"},
    "visualize latents": {"--quiet", "--overwrite", "--json"},
    "visualize frame": {"--quiet", "--overwrite", "--json"},
}
PENDING = {}  # commands that still define a common flag themselves


def _commands(parser: argparse.ArgumentParser, prefix: str = "") -> dict[str, argparse.ArgumentParser]:
    """Every leaf command's parser by its words (``"eval"``, ``"visualize frame"``)."""
    found = {}
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                found.update(_commands(sub, f"{prefix}{name} ") or {f"{prefix}{name}": sub})
    return found


def _help_sections(text: str) -> dict[str, set[str]]:
    """The ``--flags`` each heading of a ``--help`` text lists (``"options"``, ``"common options"``)."""
    sections, heading = {}, None
    for line in text.splitlines():
        if line and not line[0].isspace() and line.endswith(":"):
            heading = line[:-1]
            sections[heading] = set()
        elif heading is not None and line.startswith("  -"):
            spec = line.strip().split("  ")[0]  # "--device auto|cpu|cuda" or "-h, --help"
            sections[heading] |= {word.strip(",") for word in spec.split() if word.startswith("--")}
    return sections


def _help(words: str, capsys) -> str:
    with pytest.raises(SystemExit) as exit_:
        main([*words.split(), "--help"])
    assert exit_.value.code == 0
    return capsys.readouterr().out


def test_every_command_is_in_the_table():
    assert set(_commands(build_parser())) == set(EXPECTED) | set(PENDING)


@pytest.mark.parametrize(
    "words",
    [
        *EXPECTED,
        *(pytest.param(w, marks=pytest.mark.xfail(strict=True, reason=r)) for w, r in PENDING.items()),
    ],
)
def test_common_flags_come_from_the_shared_group(words, capsys):
    """``--help`` lists the command's common flags under "common options" and nowhere else; the parser's
    actions for them are the group's (added by ``add_common_arguments`` / ``add_device_argument``)."""
    sections = _help_sections(_help(words, capsys))
    elsewhere = {flag for heading, flags in sections.items() if heading != COMMON_TITLE for flag in flags}
    assert not elsewhere & COMMON_FLAGS, sections
    parser = _commands(build_parser())[words]
    group = getattr(parser, "_equiperceiver_common", None)
    actions = group._group_actions if group is not None else []
    shown = {s for a in actions if a.help != argparse.SUPPRESS for s in a.option_strings}
    assert sections.get(COMMON_TITLE, set()) == shown == EXPECTED.get(words, shown)
    defined = {s for a in parser._actions for s in a.option_strings} & COMMON_FLAGS
    assert defined <= {s for a in actions for s in a.option_strings}


@pytest.mark.parametrize("words", [w for w, flags in EXPECTED.items() if "--quiet" in flags])
def test_no_progress_is_a_hidden_alias_of_quiet(words, capsys):
    assert "--no-progress" not in _help(words, capsys)
    parser = _commands(build_parser())[words]
    quiet = next(a for a in parser._actions if "--quiet" in a.option_strings)
    alias = next(a for a in parser._actions if "--no-progress" in a.option_strings)
    assert alias.dest == quiet.dest == "quiet" and alias.help == argparse.SUPPRESS


def test_print_json_is_strict(capsys):
    import numpy as np
    import torch

    print_json({"a": float("nan"), "b": [np.float32(1.5), torch.tensor([2.0])], "c": math.inf, 3: True})
    assert json.loads(capsys.readouterr().out) == {"a": None, "b": [1.5, [2.0]], "c": None, "3": True}


def _not_strict(constant: str):
    raise AssertionError(f"{constant} is not JSON")


def _json(argv: list[str], capsys) -> dict:
    """Run ``argv`` (exit 0) and parse its whole stdout as one strict JSON object (no NaN, nothing else)."""
    assert main(argv) == 0
    out = json.loads(capsys.readouterr().out, parse_constant=_not_strict)
    assert isinstance(out, dict)
    return out


@pytest.fixture(scope="module")
def colmap_scene(tmp_path_factory):
    from equiperceiver.reconstruct.synthetic import write_capture_colmap_model, write_synthetic_capture

    root = tmp_path_factory.mktemp("cli")
    capture = write_synthetic_capture(root / "scene", num_views=3, height=48, width=64, seed=3)
    return write_capture_colmap_model(capture, root / "scene" / "sparse" / "0", units_per_metre=4.0)


def test_json_of_the_listing_and_model_commands(capsys):
    tasks = _json(["tasks", "--json"], capsys)
    assert "stereo_depth" in tasks["tasks"] and tasks["tasks"]["stereo_depth"]["description"]
    assert isinstance(tasks["errors"], list) and isinstance(tasks["shipped"], dict)
    info = _json(["info", "--json", "--model", "epio_small"], capsys)
    assert info["kind"] == "epio" and info["parameters"] == sum(s["parameters"] for s in info["stages"]) > 0
    check = _json(["check-equivariance", "--json", "--trials", "1", "--size", "16x16"], capsys)
    assert check["epio"]["passed"] is True and set(check) == {"epio", "define"}
    tiny = ["--irreps", "4x0e+2x1o", "--tokens", "8", "--batch", "1", "--heads", "2", "--repeats", "1"]
    bench = _json(["bench", "--json", "layers", *tiny], capsys)
    assert bench["args"] == tiny and any(line.startswith("ratio ") for line in bench["output"])


def test_json_of_predict_and_reconstruct(colmap_scene, tmp_path, capsys):
    model = str(colmap_scene)
    common = ["--quiet", "--json", "--device", "cpu"]
    predicted = _json(["predict", model, "--out", str(tmp_path / "p"), "--resolutions", "1", *common], capsys)
    assert predicted["report"]["inputs"]["num_views"] == 3
    assert all(type(path) is str for path in predicted["outputs"].values())
    rebuilt = _json(
        [
            "reconstruct",
            model,
            "--depth-source",
            "gt",
            "--mesh",
            "none",
            "--out",
            str(tmp_path / "r"),
            *common,
        ],
        capsys,
    )
    assert rebuilt["report"]["num_views"] == 3 and rebuilt["outputs"]["mesh"] is None
    assert (tmp_path / "r" / "points.ply").is_file()


def test_json_of_eval_and_its_overwrite(tmp_path, capsys):
    argv = ["eval", "pretrained:pointcloud-field-epio", "task.data.eval_shapes=1", "eval.random_frames=1"]
    argv += ["--out", str(tmp_path / "ev"), "--quiet", "--json"]
    metrics = _json(argv, capsys)
    assert metrics["num_images"] >= 1 and metrics["dataset"] and metrics["task"] == "pointcloud_field"
    # a second evaluation into the same folder is refused without --overwrite, then replaces it
    with pytest.raises(SystemExit) as exit_:
        main(argv)
    assert exit_.value.code == 1 and "--overwrite" in capsys.readouterr().err
    assert _json([*argv, "--overwrite"], capsys)["num_images"] == metrics["num_images"]
