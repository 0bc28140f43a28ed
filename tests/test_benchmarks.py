"""The benchmarks run from a checkout of the repository alone: the speed benchmark's plain baseline is
carried in ``benchmarks/``, and it solves the mission's own problem."""
from __future__ import annotations

import importlib.util
import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
BENCH = ROOT / "benchmarks"


def load(name: str):
    spec = importlib.util.spec_from_file_location(f"bench_{name}", BENCH / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_the_speed_benchmark_compares_with_a_baseline_of_the_repository():
    speed = load("abstract_speed")
    assert speed.BASELINE.is_file()
    assert ROOT in speed.BASELINE.resolve().parents


def test_no_benchmark_reads_a_file_outside_the_repository():
    # each script finds its files from its own place: benchmarks/ (HERE) or the repository (ROOT)
    for script in sorted(BENCH.glob("*.py")):
        text = script.read_text(encoding="utf-8")
        for outside in ("HERE.parent.parent", "parent.parent.parent", "../"):
            assert outside not in text, (script.name, outside)


def run(*args, timeout=600):
    return subprocess.run([sys.executable, *map(str, args)], cwd=ROOT, capture_output=True, text=True,
                          timeout=timeout)


@pytest.mark.slow
def test_the_baseline_solves_the_missions_problem(tmp_path):
    done = run(BENCH / "naive_baseline.py", BENCH / "missions" / "grid4.yaml", "--pairs", "R1:R2,R2:R1")
    assert done.returncode == 0, done.stderr
    line = json.loads(done.stdout.strip().splitlines()[-1])
    assert line["pairs"] == 2 and line["reached"] == 2 and line["failed_solves"] == 0
    assert line["solves"] > 10 and line["median_solve_ms"] > 0
    baseline = {(t["source"], t["target"]): t["duration"] for t in line["transitions"]}
    wts = tmp_path / "wts.json"
    done = subprocess.run([sys.executable, "-m", "tubeplan", "abstract", "-q", str(BENCH / "missions" / "grid4.yaml"),
                           "--pairs", "R1:R2,R2:R1", "-o", str(wts), "--workers", "1"], capture_output=True, text=True,
                          timeout=600)
    assert done.returncode == 0, done.stderr
    mine = {(t["source"], t["target"]): t["duration"] for t in json.loads(wts.read_text())["transitions"]}
    # the same problem: Algorithm 1's stop and tubeplan's docking end the moves a few steps apart
    for pair, duration in baseline.items():
        assert abs(duration - mine[pair]) <= 0.5, (pair, duration, mine[pair])


@pytest.mark.slow
def test_the_speed_benchmark_runs_its_short_check():
    done = run(BENCH / "abstract_speed.py", "--no-scaling", "--repeat", "1", "--pairs", "R1:R2", timeout=1200)
    assert done.returncode == 0, done.stderr
    assert "1 ordered pairs" in done.stdout and "baseline" in done.stdout
    assert "1 pairs reached by both" in done.stdout
