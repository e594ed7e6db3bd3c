"""The comparison benchmarks run end to end (smoke preset, seconds) and write their tables; a second call
reads the finished runs instead of retraining them."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

BENCHMARKS = Path(__file__).resolve().parents[2] / "benchmarks"
SCRIPTS = {
    "stereo_ablation.py": (["--variants", "full", "lmax1", "no_camera_latent"], "ablation.md", "l_max = 1"),
    "novel_view_compare.py": (["--views", "2", "--seeds", "0", "1"], "compare.md", "DeFiNe + CCJ"),
    "stereo_default_runs.py": (["--models", "epio_small"], "default_runs.md", "| epio_small |"),
}


def run_script(script: str, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, str(BENCHMARKS / script), *args], capture_output=True, text=True, timeout=600
    )


@pytest.mark.parametrize("script", sorted(SCRIPTS))
def test_benchmark_script_writes_its_table(script, tmp_path):
    args, table, row = SCRIPTS[script]
    first = run_script(script, "--out", str(tmp_path), "--preset", "smoke", *args)
    assert first.returncode == 0, first.stderr[-2000:]
    text = (tmp_path / table).read_text()
    assert row in text and "constant depth" in text
    again = run_script(script, "--out", str(tmp_path), "--preset", "smoke", *args)
    assert again.returncode == 0, again.stderr[-2000:]
    assert "read " in again.stdout and (tmp_path / table).read_text() == text


def test_stereo_resolutions_writes_its_table(tmp_path):
    done = run_script(
        "stereo_resolutions.py",
        *("--out", str(tmp_path), "--pairs", "1", "--render", "96x128", "--factors", "1,1.5"),
        *("--model", "EPIO=pretrained:stereo-epio"),
    )
    assert done.returncode == 0, done.stderr[-2000:]
    text = (tmp_path / "resolutions.md").read_text()
    assert "| EPIO | 96x128 | 1 |" in text and "| EPIO | 96x128 | median 1,1.5 |" in text
    assert "1.000x" in text


def test_query_stride_writes_its_table(tmp_path):
    done = run_script(
        "query_stride.py",
        *("--out", str(tmp_path), "--pairs", "1", "--strides", "1,2", "--repeats", "1"),
        *("--model", "EPIO=pretrained:stereo-epio"),
    )
    assert done.returncode == 0, done.stderr[-2000:]
    text = (tmp_path / "query_stride.md").read_text()
    assert "| EPIO | 1 |" in text and "| EPIO | 2 |" in text and "(1.00x) |" in text


def test_refined_confidence_writes_its_table(tmp_path):
    done = run_script(
        "refined_confidence.py",
        "--out",
        str(tmp_path),
        "--pairs",
        "1",
        "--model",
        "EPIO=pretrained:stereo-epio",
    )
    assert done.returncode == 0, done.stderr[-2000:]
    text = (tmp_path / "refined_confidence.md").read_text()
    assert "| EPIO | Motorcycle | refined_confidence (returned) |" in text and "| EPIO | 1 generated" in text


def test_model_overrides_reach_every_compared_model(tmp_path):
    """``key=value`` overrides of model keys are applied after each model's preset (and keep the smoke
    preset's model keys), so a compared option really is on in both models."""
    import yaml

    done = run_script(
        "novel_view_compare.py",
        *("--out", str(tmp_path), "--preset", "smoke", "--views", "3", "--seeds", "0"),
        *("--", "model.matching.hypotheses=4", "model.matching.channels=8"),
    )
    assert done.returncode == 0, done.stderr[-2000:]
    for folder, kind in (("epio_3views_seed0", "epio"), ("define_ccj_3views_seed0", "define")):
        saved = yaml.safe_load((tmp_path / folder / "checkpoint" / "config.yaml").read_text())
        model = saved["model"]
        assert model["kind"] == kind, folder
        assert model["matching"]["channels"] == 8 and model["matching"]["hypotheses"] == 4, folder
        assert model["num_latents"] == 8, folder  # the smoke preset's model keys survive


def test_novel_view_mixed_trains_one_model_per_seed_and_evaluates_every_count(tmp_path):
    import json

    import yaml

    args = ("--out", str(tmp_path), "--preset", "smoke", "--views", "2", "3", "--seeds", "0", "--mixed")
    done = run_script("novel_view_compare.py", *args, "--models", "EPIO")
    assert done.returncode == 0, done.stderr[-2000:]
    run = tmp_path / "epio_mixed_seed0"
    saved = yaml.safe_load((run / "checkpoint" / "config.yaml").read_text())
    task = saved["run"]["task"]
    assert task["train_num_inputs"] == [2, 3] and task["num_inputs"] == 3
    assert sorted(p.name for p in tmp_path.iterdir() if p.is_dir()) == ["epio_mixed_seed0"]
    scores = [json.loads((run / f"eval_{n}views" / "metrics.json").read_text()) for n in (2, 3)]
    assert scores[0]["dataset"]["abs_rel"] != scores[1]["dataset"]["abs_rel"]  # 2 and 3 input views
    assert "| EPIO |" in (tmp_path / "compare.md").read_text()
    again = run_script("novel_view_compare.py", *args, "--models", "EPIO")
    assert again.returncode == 0 and "read " in again.stdout, again.stderr[-2000:]


def test_ablation_merge_replaces_only_the_variants_it_ran(tmp_path):
    """``--merge`` writes the new variant's row into an existing results file and keeps the other rows (and
    the constant row last) as they were; without an existing file it is refused."""
    import json

    results = tmp_path / "results" / "stereo_ablation.json"
    smoke = ("--out", str(tmp_path), "--preset", "smoke", "--seeds", "0")
    first = run_script("stereo_ablation.py", *smoke, "--variants", "full", "lmax1", "--json", str(results))
    assert first.returncode == 0, first.stderr[-2000:]
    before = json.loads(results.read_text())
    refused = run_script(
        "stereo_ablation.py", *smoke, "--variants", "lmax2", "--json", str(tmp_path / "no.json"), "--merge"
    )
    assert refused.returncode != 0 and "--merge needs --json" in refused.stderr
    merged = run_script(
        "stereo_ablation.py", *smoke, "--variants", "lmax2", "--json", str(results), "--merge"
    )
    assert merged.returncode == 0, merged.stderr[-2000:]
    after = json.loads(results.read_text())
    labels = [r["variant"] for r in after["rows"]]
    assert labels == ["Full model (l_max 8)", "l_max = 1", "l_max = 2", "constant depth (train median)"]
    assert after["rows"][:2] == before["rows"][:2] and after["rows"][-1] == before["rows"][-1]
    assert after["command"].startswith(before["command"] + "\n") and "lmax2" in after["command"]
    assert after["title"] == before["title"] and after["note"] == before["note"]
