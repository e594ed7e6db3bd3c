"""The README and docs/ stay a manual: the README is short, no line is over 200 characters, nothing carries a
date, every relative link points to a file that exists (and a heading, for a fragment), every command of the
README's quick tour is a command of the CLI, and docs/benchmarks.md is what benchmarks/report.py writes from
benchmarks/results/. Each checker also gets a bad input it must catch (negative controls)."""

from __future__ import annotations

import ast
import importlib.util
import json
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
PAGES = [README, *sorted((ROOT / "docs").glob("*.md"))]
README_MAX_LINES = 250
MAX_LINE = 200
DATE = re.compile(r"\b20\d\d-\d\d-\d\d\b")
LINK = re.compile(r"\[[^\]]*\]\(([^)\s]+)(?:\s+\"[^\"]*\")?\)")
FENCE = re.compile(r"^(```|~~~).*?^\1", re.S | re.M)


def long_lines(text: str) -> list[tuple[int, int]]:
    """``(line number, length)`` of every line over :data:`MAX_LINE` characters."""
    return [(i, len(line)) for i, line in enumerate(text.splitlines(), 1) if len(line) > MAX_LINE]


def dated_lines(text: str) -> list[tuple[int, str]]:
    """``(line number, date)`` of every ISO date in ``text``."""
    return [(i, m.group()) for i, line in enumerate(text.splitlines(), 1) for m in DATE.finditer(line)]


def anchors(text: str) -> set[str]:
    """GitHub's heading anchors: lower case, punctuation dropped, spaces as hyphens, repeats numbered."""
    seen: dict[str, int] = {}
    out = set()
    for line in FENCE.sub("", text).splitlines():
        if not re.match(r"#{1,6} ", line):
            continue
        slug = re.sub(r"[^\w\- ]", "", line.lstrip("#").strip().lower()).replace(" ", "-")
        out.add(slug if slug not in seen else f"{slug}-{seen[slug]}")
        seen[slug] = seen.get(slug, 0) + 1
    return out


def broken_links(path: Path, text: str) -> list[str]:
    """The relative links (and fragments) of ``text``, a page at ``path``, that point to nothing."""
    prose = re.sub(r"`[^`\n]*`", "", FENCE.sub("", text))
    broken = []
    for target in LINK.findall(prose):
        if re.match(r"[a-z][a-z0-9+.-]*:", target):  # http:, https:, mailto:
            continue
        file, _, fragment = target.partition("#")
        where = (path.parent / file).resolve() if file else path
        if not where.exists():
            broken.append(target)
        elif fragment and where.suffix == ".md" and fragment not in anchors(where.read_text()):
            broken.append(target)
    return broken


def section(text: str, heading: str) -> str:
    start = text.index(f"\n## {heading}\n")
    end = text.find("\n## ", start + 1)
    return text[start : end if end >= 0 else None]


def tour_commands(text: str) -> list[list[str]]:
    """The ``equiperceiver ...`` lines of the quick tour's shell blocks, as words (comments dropped)."""
    blocks = re.findall(r"^```bash\n(.*?)^```", section(text, "Quick tour"), re.S | re.M)
    return [
        line.split("#")[0].split()
        for block in blocks
        for line in block.splitlines()
        if line.startswith("equiperceiver")
    ]


def _literal_names(node: ast.AST, constants: dict[str, ast.AST]) -> set[str] | None:
    """The strings a ``choices=`` expression holds: a literal, a module-level constant, ``sorted(...)`` or
    ``list(...)`` of one (a dict gives its keys); None where it is anything else."""
    if isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id in ("sorted", "list"):
        return _literal_names(node.args[0], constants) if len(node.args) == 1 else None
    if isinstance(node, ast.Name) and node.id in constants:
        return _literal_names(constants[node.id], constants)
    items = node.keys if isinstance(node, ast.Dict) else getattr(node, "elts", None)
    if items is None or not all(isinstance(i, ast.Constant) and isinstance(i.value, str) for i in items):
        return None
    return {i.value for i in items}


def cli_commands() -> dict[str, set[str]]:
    """``equiperceiver``'s subcommands (what ``--help`` lists), each with the names its first positional
    argument takes where they are a fixed set (``bench NAME``, ``visualize VIEW``), read from the sources
    of ``cli.py``'s ``COMMAND_MODULES`` without importing them (importing a command may import torch)."""
    cli = ast.parse((ROOT / "equiperceiver" / "cli.py").read_text())
    modules = next(
        ast.literal_eval(n.value)
        for n in cli.body
        if isinstance(n, ast.Assign) and getattr(n.targets[0], "id", None) == "COMMAND_MODULES"
    )
    out = {}
    for module in modules:
        tree = ast.parse((ROOT / (module.replace(".", "/") + ".py")).read_text())
        constants = {
            t.id: n.value
            for n in tree.body
            if isinstance(n, ast.Assign)
            for t in n.targets
            if isinstance(t, ast.Name)
        }
        add_parser = next(f for f in tree.body if isinstance(f, ast.FunctionDef) and f.name == "add_parser")
        top = add_parser.args.args[0].arg  # the subparsers argument
        names, nested, choices = [], set(), None
        for call in ast.walk(add_parser):
            if not isinstance(call, ast.Call) or not isinstance(call.func, ast.Attribute) or not call.args:
                continue
            first = call.args[0]
            if not isinstance(first, ast.Constant) or not isinstance(first.value, str):
                continue
            if call.func.attr == "add_parser" and getattr(call.func.value, "id", None) == top:
                names.append(first.value)
            elif call.func.attr == "add_parser":  # a nested subcommand (visualize VIEW)
                nested.add(first.value)
            elif call.func.attr == "add_argument" and not first.value.startswith("-") and choices is None:
                keyword = next((k.value for k in call.keywords if k.arg == "choices"), None)
                if keyword is not None:
                    choices = _literal_names(keyword, constants)
        assert len(names) == 1, (
            f"{module}: expected one subparsers.add_parser(NAME) in add_parser, got {names}"
        )
        out[names[0]] = nested or choices or set()
    return out


def unknown_commands(commands: list[list[str]], known: dict[str, set[str]]) -> list[str]:
    bad = []
    for words in commands:
        if len(words) < 2 or words[1].startswith("-"):
            continue  # `equiperceiver --help`
        name = words[1]
        if name not in known:
            bad.append(name)
        elif known[name] and (len(words) < 3 or words[2] not in known[name]):
            bad.append(" ".join(words[1:3]))
    return bad


def load_report():
    spec = importlib.util.spec_from_file_location("benchmarks_report", ROOT / "benchmarks" / "report.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


# --- the checkers, on bad input ---


def test_the_checkers_catch_bad_lines():
    bad = "fine\n" + "x" * (MAX_LINE + 1) + "\nmeasured on 2026-12-18 in a slow phase\n"
    assert long_lines(bad) == [(2, MAX_LINE + 1)]
    assert dated_lines(bad) == [(3, "2026-12-18")]
    assert long_lines("x" * MAX_LINE) == []
    assert dated_lines("version 2026-12, id 12026-12-180, 2026-1-1") == []


def test_the_link_checker_catches_a_missing_file_and_heading(tmp_path):
    page = tmp_path / "page.md"
    (tmp_path / "other.md").write_text("# Other\n\n## A `code` heading\n")
    text = (
        "[ok](other.md) [ok](other.md#a-code-heading) [ok](#page) [web](https://example.com/x.md)\n"
        "[gone](missing.md) [no heading](other.md#nothing) `[in code](missing2.md)`\n"
        "```\n[in a block](missing3.md)\n```\n# Page\n"
    )
    page.write_text(text)
    assert broken_links(page, text) == ["missing.md", "other.md#nothing"]


def test_the_command_checker_catches_unknown_commands():
    known = {"run": set(), "bench": {"model"}}
    tour = "## Quick tour\n\n```bash\nequiperceiver --help\nequiperceiver run x  # y\nequiperceiver frob\n"
    tour += "equiperceiver bench model\nequiperceiver bench nothing\n```\n\n## Next\n"
    assert unknown_commands(tour_commands("\n" + tour), known) == ["frob", "bench nothing"]


# --- the pages ---


def test_readme_is_short():
    lines = README.read_text().splitlines()
    assert len(lines) <= README_MAX_LINES, f"README.md has {len(lines)} lines (at most {README_MAX_LINES})"


@pytest.mark.parametrize("path", PAGES, ids=lambda p: p.relative_to(ROOT).as_posix())
def test_pages_have_short_lines_no_dates_and_working_links(path):
    text = path.read_text()
    assert not long_lines(text), f"{path.name}: lines over {MAX_LINE} characters: {long_lines(text)}"
    assert not dated_lines(text), f"{path.name}: dates (history belongs in git log): {dated_lines(text)}"
    assert not broken_links(path, text), f"{path.name}: links to nothing: {broken_links(path, text)}"


def test_quick_tour_commands_exist():
    commands = tour_commands(README.read_text())
    assert len(commands) >= 5
    assert not unknown_commands(commands, cli_commands())


# --- docs/benchmarks.md and its results files ---


def test_benchmarks_page_is_what_report_writes(tmp_path, capsys):
    report = load_report()
    assert report.main(["--check"]) == 0, "docs/benchmarks.md is out of date: run python benchmarks/report.py"
    stale = tmp_path / "benchmarks.md"
    stale.write_text(report.PAGE.read_text().replace("| EPIO |", "| EPIO (edited) |", 1))
    assert report.main(["--check", "--page", str(stale)]) == 1  # negative control
    assert "out of date" in capsys.readouterr().err


def test_results_files_follow_the_schema(tmp_path):
    report = load_report()
    results = report.read_results()
    assert {r["benchmark"] for r in results} == {p.stem for p in report.RESULTS.glob("*.json")}
    good = json.loads((report.RESULTS / "bench_model.json").read_text())
    for broken, message in (
        ({**good, "rows": [{"model": "EPIO"}]}, "exactly the columns"),
        ({**good, "note": "One sentence. Two sentences."}, "one sentence"),
        ({k: v for k, v in good.items() if k != "machine"}, "missing fields"),
        ({**good, "benchmark": "other"}, "the file's name"),
    ):
        (tmp_path / "bench_model.json").write_text(json.dumps(broken))
        with pytest.raises(report.ResultsError, match=message):
            report.read_results(tmp_path)


def test_write_results_writes_a_file_the_page_reads(tmp_path, monkeypatch):
    report = load_report()
    monkeypatch.delenv("OMP_NUM_THREADS", raising=False)
    monkeypatch.setenv("EQUIPERCEIVER_FUSED_KERNELS", "0")
    command = report.command_line(
        "benchmarks/bench_layers.py", ["--tokens", "8", "--json", "x.json", "--json=y"]
    )
    assert command == "EQUIPERCEIVER_FUSED_KERNELS=0 python benchmarks/bench_layers.py --tokens 8"
    report.write_results(
        tmp_path / "bench_layers.json",
        title="a block",
        script="bench_layers.py",
        columns=["irreps", "ms", "ratio"],
        rows=[{"irreps": "8x0e", "ms": 1.5, "ratio": "0.5x"}, {"irreps": "4x1o", "ms": 12.25, "ratio": None}],
        threads=2,
        command=command,
    )
    assert [p.name for p in tmp_path.iterdir()] == ["bench_layers.json"]  # no temporary file left
    (data,) = report.read_results(tmp_path)
    assert data["script"] == "benchmarks/bench_layers.py" and data["machine"] == report.machine()
    text = report.render([data], [])
    assert "| 8x0e | 1.50 | 0.5x |" in text and "| 4x1o | 12.25 | — |" in text
    assert command in text and "2 threads per process" in text
