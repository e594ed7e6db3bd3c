"""docs/benchmarks.md from the results files: every measured number of the project, one table per file.

    python benchmarks/report.py            # rewrite docs/benchmarks.md from benchmarks/results/*.json
    python benchmarks/report.py --check    # exit 1 if docs/benchmarks.md is not what it would write

A results file, ``benchmarks/results/<benchmark>.json``, is one JSON object:

- ``benchmark``: its name, the file's stem (the page's heading and anchor)
- ``title``: what it measures, one line
- ``script``: the script under ``benchmarks/`` that measures it, or null (a command of the CLI)
- ``command``: the command line that measured it, run from the repository root
- ``machine``: where it ran (CPU, cores, GPU)
- ``threads``: torch's intra-op threads per process (an integer), or a string saying how they were chosen
- ``columns``: the table's column names, in order
- ``rows``: one object per row, keyed by exactly those names; values are strings, numbers or null (shown as
  "—"); a row measured with other options than ``command`` names them in its first column
- ``note``: at most one sentence shown under the table ("" for none)

The benchmark scripts write such a file with ``--json PATH`` (:func:`write_results`, atomically). Re-run one
with ``--json benchmarks/results/NAME.json``, then this script; ``tests/test_docs.py`` fails when the page is
not what this script writes.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import re
import shlex
import sys
import tempfile
import textwrap
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results"
PAGE = ROOT / "docs" / "benchmarks.md"
FIELDS = ("benchmark", "title", "script", "command", "machine", "threads", "columns", "rows", "note")
#: scripts under benchmarks/ that measure nothing for the page
NOT_BENCHMARKS = {"report.py", "preview_synth.py", "prediction_fingerprint.py"}
#: environment variables that change what a benchmark measures, written before its command
ENVIRONMENT = ("OMP_NUM_THREADS", "EQUIPERCEIVER_FUSED_KERNELS", "EQUIPERCEIVER_NATIVE_KERNELS")
MAX_LINE = 200
WRAP = 110


class ResultsError(ValueError):
    """A results file that does not follow the schema (the message names the file)."""


def validate(data: dict, where: str) -> dict:
    """``data`` if it follows the schema, else :class:`ResultsError` naming ``where``."""
    if not isinstance(data, dict):
        raise ResultsError(f"{where}: expected a JSON object")
    missing = [f for f in FIELDS if f not in data]
    extra = sorted(set(data) - set(FIELDS))
    if missing or extra:
        raise ResultsError(f"{where}: missing fields {missing}, unknown fields {extra}")
    for key in ("benchmark", "title", "command", "machine", "note"):
        if not isinstance(data[key], str):
            raise ResultsError(f"{where}: {key} must be a string")
    if not re.fullmatch(r"[a-z0-9_]+", data["benchmark"]):
        raise ResultsError(f"{where}: benchmark {data['benchmark']!r} is not a lower_case name")
    if data["script"] is not None and not isinstance(data["script"], str):
        raise ResultsError(f"{where}: script must be a path under benchmarks/ or null")
    if isinstance(data["threads"], bool) or not isinstance(data["threads"], (int, str)):
        raise ResultsError(f"{where}: threads must be an integer or a string")
    if len(re.findall(r"[.!?](?:\s|$)", data["note"].strip())) > 1:
        raise ResultsError(f"{where}: note must be at most one sentence")
    columns = data["columns"]
    if not columns or not all(isinstance(c, str) and c for c in columns) or len(set(columns)) != len(columns):
        raise ResultsError(f"{where}: columns must be distinct non-empty strings")
    if not isinstance(data["rows"], list) or not data["rows"]:
        raise ResultsError(f"{where}: rows must be a non-empty list")
    for i, row in enumerate(data["rows"]):
        if not isinstance(row, dict) or list(row) != list(columns):
            raise ResultsError(f"{where}: row {i} must have exactly the columns {columns}, in order")
        for key, value in row.items():
            if value is not None and (isinstance(value, bool) or not isinstance(value, (str, int, float))):
                raise ResultsError(f"{where}: row {i}, {key}: {value!r} is not a string, number or null")
    return data


def read_results(folder: Path = RESULTS) -> list[dict]:
    """Every results file in ``folder``, by name."""
    out = []
    for path in sorted(folder.glob("*.json")):
        try:
            data = json.loads(path.read_text())
        except json.JSONDecodeError as err:
            raise ResultsError(f"{path}: not JSON ({err})") from None
        validate(data, str(path))
        if data["benchmark"] != path.stem:
            raise ResultsError(f"{path}: benchmark {data['benchmark']!r} is not the file's name")
        out.append(data)
    return out


def _decimals(value: float) -> int | None:
    text = repr(value)
    return None if "e" in text or "." not in text else len(text.split(".")[1])


def column_decimals(rows: list[dict]) -> dict[str, int | None]:
    """Per column, the most decimals of its floats (all shown with as many), or None (as written)."""
    out = {}
    for key in rows[0]:
        places = [_decimals(r[key]) for r in rows if isinstance(r[key], float)]
        out[key] = None if not places or None in places else max(places)
    return out


def cell(value, decimals: int | None = None) -> str:
    """A table cell: null as "—", integers with thousands separators, the floats of a column with one number
    of decimals."""
    if value is None:
        return "—"
    if isinstance(value, int):
        return f"{value:,}"
    if isinstance(value, float):
        return repr(value) if decimals is None else f"{value:.{decimals}f}"
    return str(value).replace("|", "\\|")


def paragraph(text: str) -> list[str]:
    return textwrap.wrap(text, WRAP, break_long_words=False, break_on_hyphens=False)


def section(data: dict) -> list[str]:
    threads = data["threads"]
    threads = (
        f"{threads} thread{'s' if threads != 1 else ''} per process" if isinstance(threads, int) else threads
    )
    lines = [
        f"## {data['benchmark']}",
        "",
        *paragraph(f"{data['title']}."),
        "",
        "```bash",
        data["command"],
        "```",
    ]
    lines += ["", *paragraph(f"Machine: {data['machine']}; {threads}."), ""]
    lines.append("| " + " | ".join(cell(c) for c in data["columns"]) + " |")
    lines.append("|" + "---|" * len(data["columns"]))
    places = column_decimals(data["rows"])
    lines += ["| " + " | ".join(cell(v, places[k]) for k, v in row.items()) + " |" for row in data["rows"]]
    if data["note"].strip():
        lines += ["", *paragraph(data["note"].strip())]
    return [*lines, ""]


def unmeasured(results: list[dict], folder: Path = ROOT / "benchmarks") -> list[str]:
    """Benchmark scripts that no results file comes from."""
    measured = {Path(r["script"]).name for r in results if r["script"]}
    return [
        p.name
        for p in sorted(folder.glob("*.py"))
        if not p.name.startswith("_") and p.name not in NOT_BENCHMARKS and p.name not in measured
    ]


def render(results: list[dict], scripts: list[str]) -> str:
    lines = [
        "# Benchmarks",
        "",
        "<!-- written by `python benchmarks/report.py` from benchmarks/results/*.json: edit those, not this "
        "page -->",
        "",
        *paragraph(
            "Every measured number of the project, one table per benchmark, each the latest measurement of "
            "the code as it is. `python benchmarks/report.py` writes this page from the results files in "
            "`benchmarks/results/` (their schema is in its docstring); a benchmark script given "
            "`--json benchmarks/results/NAME.json` writes its file. Benchmarks that compare two models time "
            "both in one process, interleaved: compare ratios, not absolute times across tables."
        ),
        "",
    ]
    lines += paragraph(
        "Contents: " + ", ".join(f"[{r['benchmark']}](#{r['benchmark']})" for r in results) + "."
    )
    lines.append("")
    for data in results:
        lines += section(data)
    if scripts:
        lines += ["## Not measured on the current code", ""]
        lines += paragraph("These scripts have no results file yet; run one with `--json` to add its table:")
        lines += ["", *(f"- `benchmarks/{name}`" for name in scripts), ""]
    text = "\n".join(lines).rstrip("\n") + "\n"
    for i, line in enumerate(text.splitlines(), 1):
        if len(line) > MAX_LINE:
            raise ResultsError(
                f"line {i} of the page would have {len(line)} characters (> {MAX_LINE}): {line[:80]}"
            )
    return text


def page_text(folder: Path = RESULTS) -> str:
    results = read_results(folder)
    return render(results, unmeasured(results))


# --- writing results files (the benchmark scripts' --json) ---


def add_json_argument(parser) -> None:
    parser.add_argument(
        "--json",
        metavar="PATH",
        help="also write the result to PATH in the schema of benchmarks/report.py (e.g. "
        "benchmarks/results/NAME.json, then python benchmarks/report.py)",
    )


def command_line(script: str, argv: list[str] | None = None) -> str:
    """How this process was started, as the page shows it: the environment variables of :data:`ENVIRONMENT`
    that are set, ``python benchmarks/SCRIPT`` and the arguments without ``--json PATH``."""
    args, skip = [], False
    for arg in sys.argv[1:] if argv is None else argv:
        if skip:
            skip = False
        elif arg == "--json":
            skip = True
        elif not arg.startswith("--json="):
            args.append(arg)
    env = [f"{k}={shlex.quote(os.environ[k])}" for k in ENVIRONMENT if k in os.environ]
    return " ".join([*env, "python", f"benchmarks/{Path(script).name}", *map(shlex.quote, args)])


def machine() -> str:
    """The CPU (model, usable cores) and the GPU when torch sees one."""
    model = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    try:
        cores = len(os.sched_getaffinity(0))
    except AttributeError:
        cores = os.cpu_count() or 1
    gpu = "no GPU"
    torch = sys.modules.get("torch")
    if torch is not None and torch.cuda.is_available():
        gpu = torch.cuda.get_device_name()
    return f"{model}, {cores} cores, {gpu}"


def write_results(
    path,
    *,
    title: str,
    script: str,
    columns: list[str],
    rows: list[dict],
    threads,
    note: str = "",
    command: str | None = None,
    machine_text: str | None = None,
) -> Path:
    """Write a results file (a temporary file beside ``path``, then renamed); its ``benchmark`` is ``path``'s
    stem. ``command`` defaults to :func:`command_line` of ``script``, the machine to :func:`machine`."""
    path = Path(path)
    data = {
        "benchmark": path.stem,
        "title": title,
        "script": f"benchmarks/{Path(script).name}",
        "command": command or command_line(script),
        "machine": machine_text or machine(),
        "threads": threads,
        "columns": list(columns),
        "rows": [{c: row.get(c) for c in columns} for row in rows],
        "note": note,
    }
    validate(data, str(path))
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w") as f:
            f.write(json.dumps(data, indent=1, ensure_ascii=False) + "\n")
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    print(f"results: {path}")
    return path


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--check", action="store_true", help="exit 1 if the page is not what it would write")
    parser.add_argument("--results", type=Path, default=RESULTS, help="the results folder")
    parser.add_argument("--page", type=Path, default=PAGE, help="the page")
    args = parser.parse_args(argv)
    try:
        text = page_text(args.results)
    except ResultsError as err:
        print(f"report.py: error: {err}", file=sys.stderr)
        return 1
    if args.check:
        current = args.page.read_text() if args.page.is_file() else None
        if current != text:
            print(f"{args.page} is out of date: run python benchmarks/report.py", file=sys.stderr)
            return 1
        return 0
    fd, tmp = tempfile.mkstemp(dir=args.page.parent, prefix=f".{args.page.name}.", suffix=".tmp")
    with os.fdopen(fd, "w") as f:
        f.write(text)
    os.chmod(tmp, 0o644)
    os.replace(tmp, args.page)
    print(f"{args.page}: {len(text.splitlines())} lines from {len(read_results(args.results))} results files")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
