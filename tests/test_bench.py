"""Every script under ``bench/`` runs to its printed figures at a tiny size, so that none can rot unseen
(``bench/record_loop.py`` once failed on a changed recorder hook and nothing noticed). The figures
themselves are not judged here: tests never assert timings."""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from kpam2_data.lerobot_export import main as export_main

pytestmark = pytest.mark.slow
BENCH = Path(__file__).resolve().parents[1] / "bench"
NUMBER = r"[0-9][0-9,]*\.?[0-9]*"


def run_bench(script: str, *args: str) -> str:
    """``python bench/SCRIPT ARGS`` from the repository root; its stdout (stderr on failure)."""
    done = subprocess.run([sys.executable, str(BENCH / script), *args], cwd=BENCH.parent, capture_output=True,
                          text=True, timeout=600)
    assert done.returncode == 0, f"{script}: exit {done.returncode}\n{done.stderr[-3000:]}"
    return done.stdout


def figures(out: str, *patterns: str) -> None:
    for pattern in patterns:
        assert re.search(pattern, out), f"no line matching {pattern!r} in:\n{out}"


def test_record_loop_bench():
    out = run_bench("record_loop.py", "--trials", "1", "--seconds", "1")
    figures(out, rf"record loop : +{NUMBER} steps/s", rf"bare DART +: +{NUMBER} steps/s",
            rf"ratio record/bare: {NUMBER}")


@pytest.mark.xdist_group("ray")  # beside the Ray tests, not at the same time: one Ray session at once here
def test_scaling_bench():
    out = run_bench("scaling.py", "--trials", "2", "--seconds", "1", "--rounds", "1", "--spin-steps", "300000")
    figures(out, rf"\| 1 \| {NUMBER} \|", rf"median speedup 2 workers / 1 worker: {NUMBER}; "
            rf"over the machine's ceiling of its round: {NUMBER}", rf"median speedup ray on 2 CPUs / 1 worker: {NUMBER}",
            "same files from every run: True", rf"median share of 2 workers' time in trials: {NUMBER}",
            rf"median share of ray on 2 CPUs' time in trials: {NUMBER}", rf"\| 1 \| 2 workers \| [12] \| \d+% \| \d+% \| \d+% \| \d+% \| {NUMBER} \|")


def test_scaling_time_shares():
    """The split of a run's workers x wall time, on a batch log written by hand: two workers over 10 s,
    one running trials at 1-4 s and 4-9 s, the other at 2-8 s."""
    sys.path.insert(0, str(BENCH))
    try:
        from scaling import time_shares
    finally:
        sys.path.remove(str(BENCH))
    log = [{"host": "a", "pid": 1, "started": 101.0, "wall_s": 3.0, "cpu_s": 2.0},
           {"host": "a", "pid": 1, "started": 104.0, "wall_s": 5.0, "cpu_s": 4.0},
           {"host": "a", "pid": 2, "started": 102.0, "wall_s": 6.0, "cpu_s": 5.0}]
    t = time_shares(log, 100.0, 110.0)
    assert t["workers"] == 2 and t["trial_cpu_s"] == 11.0
    assert t["trials"] == pytest.approx(14 / 20) and t["start"] == pytest.approx(3 / 20)
    assert t["tail"] == pytest.approx(3 / 20) and t["between"] == pytest.approx(0.0, abs=1e-12)


def test_report_1000_bench(tmp_path):
    out = run_bench("report_1000.py", "--files", "12", "--decode-files", "3", "--trials-each", "1",
                    "--time-limit", "1", "--workers", "1", "--data", str(tmp_path))
    figures(out, rf"report, 12 fresh files .*: +{NUMBER} s", rf"report, 3 older files decoded .*: +{NUMBER} s",
            rf"fresh report / decoding report, per file: +{NUMBER}")


@pytest.fixture
def printed_runs(printed_successes, tmp_path) -> Path:
    runs = tmp_path / "runs"
    runs.mkdir()
    for path in printed_successes:
        shutil.copy(path, runs)
    return runs


def test_imitation_bench(printed_runs):
    out = run_bench("imitation.py", "--runs", str(printed_runs), "--steps", "2", "--batch-size", "4", "--ticks", "5")
    figures(out, rf"export: 3 trials, {NUMBER} frames in {NUMBER} s", rf"export / writer floor time ratio {NUMBER}",
            rf"export / stock writer time ratio {NUMBER}", rf"train \(ACT, batch 4, 2 steps\): numpy windows {NUMBER} steps/s, .* ratio {NUMBER}",
            rf"inference \(ACT, one thread, 5 ticks\): .* ratio {NUMBER}; the same numbers: True")


def test_train_beside_bench(printed_runs, tmp_path):
    dataset = tmp_path / "dataset"
    assert export_main([str(printed_runs), "--out", str(dataset), "--repo-id", "local/bench", "--quiet"]) == 0
    out = run_bench("train_beside.py", str(dataset), "--steps", "2")
    figures(out, *(rf"{what}.*{NUMBER} s.*x{NUMBER}" for what in ("alone", "two at once", "spinning")))


def test_import_rate_bench(tmp_path):
    out = run_bench("import_rate.py", "--sizes-mb", "1,3", "--seconds", "2", "--data", str(tmp_path))
    figures(out, rf"\| {NUMBER} MB \| {NUMBER} \|", rf"ratio import/bare at the largest bag: {NUMBER}",
            rf"peak memory of the import, largest bag / smallest: {NUMBER}")
