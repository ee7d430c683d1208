"""kpam2-report on real short trials: counts agree with the files' own metadata, damaged files are
listed, the tables load with pandas, the metrics cache is used and invalidated, and the HTML renders
in headless Chromium. Also the --perception-error sweep of kpam2-record."""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from mcap.reader import make_reader
from rosbags.highlevel import AnyReader

from kpam2_data.mcap_format import read_trial_info
from kpam2_data.trial_metrics import SURFACE_BAND_M
from recorders.cli import main as record_main
from reports.cli import main as report_main
from reports.metrics import cache_path
from reports.report import build_report
from reports.summary import wilson_interval
from reports.trials_table import flatten

SHORT = ["--time-limit", "1.5", "--quiet", "--no-table", "--seed", "0"]
SWEEP = ["--category", "printed", "--agent", "kpam2", "--trials", "4", "--perception-error", "0,4"]


@pytest.fixture(scope="module")
def runs(tmp_path_factory) -> Path:
    """A runs folder of 6 real trials: a 0/4 mm sweep with kpam2 and two open-loop lego trials (in a subfolder)."""
    out = tmp_path_factory.mktemp("runs")
    assert record_main([*SHORT, *SWEEP, "--out", str(out)]) == 0
    assert record_main([*SHORT, "--category", "lego", "--agent", "open_loop", "--trials", "2",
                        "--out", str(out / "baseline")]) == 0
    return out


@pytest.fixture(scope="module")
def landed(tmp_path_factory) -> Path:
    """Two open-loop printed trials of 4 s that fail with the peg tip down at the fixture (on the plate or
    in the hole): the short trials of ``runs`` never get there."""
    out = tmp_path_factory.mktemp("landed")
    assert record_main(["--time-limit", "4", "--quiet", "--no-table", "--seed", "0", "--category", "printed",
                        "--agent", "open_loop", "--trials", "2", "--out", str(out)]) == 0
    return out


def _copy(runs: Path, dest: Path) -> Path:
    shutil.copytree(runs, dest, ignore=shutil.ignore_patterns("*.metrics.json"))
    return dest


def _metadata_table_one(files) -> dict[tuple, tuple[int, int]]:
    """(task, category, agent) -> (failures, trials), read straight from the MCAP metadata records."""
    counts: dict[tuple, list[int]] = {}
    for path in files:
        with open(path, "rb") as f:
            meta = {m.name: m.metadata for m in make_reader(f).iter_metadata()}
        if "kpam2.outcome" not in meta:
            continue
        trial = meta["kpam2.trial"]
        key = tuple(json.loads(trial[k]) for k in ("task", "category", "agent"))
        c = counts.setdefault(key, [0, 0])
        c[0] += json.loads(meta["kpam2.outcome"]["success"]) is not True
        c[1] += 1
    return {k: (f, n) for k, (f, n) in counts.items()}


@pytest.mark.slow
def test_sweep_spreads_the_errors_over_the_trials(runs):
    files = sorted(runs.glob("peg_hole_printed_kpam2_*.mcap"))
    assert [f.name for f in files] == [f"peg_hole_printed_kpam2_s0_{i:04d}.mcap" for i in range(4)]
    errors = [read_trial_info(f).trial["config"]["perception"]["error"] for f in files]
    assert errors == pytest.approx([0.0, 0.004, 0.0, 0.004])
    detected = [read_trial_info(f).trial["hole_detection_error_m"] for f in files]
    assert detected == pytest.approx(errors, abs=1e-9)
    # the same command again resumes: nothing is re-run
    before = [f.stat().st_mtime_ns for f in files]
    assert record_main([*SHORT, *SWEEP, "--out", str(runs)]) == 0
    assert [f.stat().st_mtime_ns for f in files] == before


@pytest.mark.slow
def test_report_counts_equal_the_metadata(runs, tmp_path):
    out = tmp_path / "report"
    assert report_main([str(runs), "--out", str(out), "--quiet"]) == 0
    expected = _metadata_table_one(sorted(runs.rglob("*.mcap")))
    assert set(expected) == {("peg_hole", "printed", "kpam2"), ("peg_hole", "lego", "open_loop")}
    md = (out / "report.md").read_text()
    table_one = md.split("## Table I")[1].split("## ")[0]
    for (task, category, agent), (k, n) in expected.items():
        if category != "printed":
            assert f"| {task} | {category} | {agent} | {k}/{n} ({k / n:.0%}) |" in table_one
            continue
        # the 0/4 mm sweep: Table I has a row per error, their trials adding up to the metadata's
        rows = re.findall(rf"\| {task} \| {category} \((\d+) mm\) \| {agent} \| (\d+)/(\d+) ", table_one)
        assert [r[0] for r in rows] == ["0", "4"]
        assert sum(int(r[1]) for r in rows) == k and sum(int(r[2]) for r in rows) == n
    # the sweep's 0 and 4 mm each hold 2 of the printed trials
    sweep = md.split("## Failure rate vs perception error")[1].split("## ")[0]
    assert re.search(r"\| peg_hole \| printed \| kpam2 \| 0 \| \d/2 ", sweep)
    assert re.search(r"\| peg_hole \| printed \| kpam2 \| 4 \| \d/2 ", sweep)
    html = (out / "index.html").read_text()
    assert "data:image/png;base64," in html and not re.search(r"(src|href)=['\"]?(https?:|//)", html)
    assert (out / "plots" / "failure_vs_perception_error.png").stat().st_size > 1000


@pytest.mark.slow
def test_damaged_files_are_listed_and_the_exit_code_stays_0(runs, tmp_path):
    folder = _copy(runs, tmp_path / "runs")
    whole = folder / "peg_hole_printed_kpam2_s0_0000.mcap"
    data = whole.read_bytes()
    (folder / "half.mcap").write_bytes(data[: len(data) // 2])
    (folder / "zero.mcap").write_bytes(b"")
    (folder / "notes.mcap.part").write_text("not an mcap file\n")
    out = tmp_path / "report"
    assert report_main([str(folder), "--out", str(out), "--quiet"]) == 0
    md = (out / "report.md").read_text()
    problems = md.split("## Incomplete trials and unreadable files")[1]
    incomplete = problems.split("**Unreadable files**")[0]
    unreadable = problems.split("**Unreadable files**")[1]
    assert "| half.mcap |" in incomplete
    assert "| zero.mcap | empty file (0 bytes), not an MCAP file |" in unreadable
    assert "| notes.mcap.part | not an MCAP file (bad magic bytes) |" in unreadable
    df = pd.read_csv(out / "trials.csv")
    assert len(df) == 7  # 6 trials + the half file, which still has its start metadata
    assert df.loc[df["file"].str.endswith("half.mcap"), "status"].tolist() == ["incomplete"]


def test_no_readable_trial_or_bad_arguments_are_one_line(tmp_path, capsys):
    (tmp_path / "junk.mcap").write_bytes(b"junk")
    assert report_main([str(tmp_path), "--out", str(tmp_path / "r"), "--quiet"]) == 1
    assert report_main([str(tmp_path / "missing"), "--out", str(tmp_path / "r")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2 and "no readable trial among 1 trial file(s)" in err[0] and "no such folder" in err[1]
    proc = subprocess.run([sys.executable, "-m", "reports.cli", str(tmp_path)], capture_output=True, text=True)
    assert proc.returncode == 2 and "--out" in proc.stderr and "Traceback" not in proc.stderr


@pytest.mark.slow
def test_csv_and_parquet_have_one_row_per_trial(runs, tmp_path):
    out = tmp_path / "report"
    folder = _copy(runs, tmp_path / "runs")  # no caches yet: the metrics are computed by 2 worker processes
    assert report_main([str(folder), "--out", str(out), "--quiet", "--workers", "2"]) == 0
    files = sorted(str(p) for p in folder.rglob("*.mcap"))
    for df in (pd.read_csv(out / "trials.csv"), pd.read_parquet(out / "trials.parquet")):
        assert sorted(df["file"]) == files
        for col in ("config.perception.error", "instance.instance_id", "instance.split", "q_start.6",
                    "outcome.reason", "metrics.peak_contact_force_n", "metrics.contact_time_s"):
            assert col in df.columns, col
        by_file = df.set_index("file")
        for f in files:
            trial = read_trial_info(f).trial
            assert by_file.at[f, "config.perception.error"] == pytest.approx(trial["config"]["perception"]["error"])
            assert by_file.at[f, "instance.instance_id"] == trial["instance"]["instance_id"]


@pytest.mark.slow
def test_metrics_cache_is_used_and_invalidated(runs, tmp_path, monkeypatch):
    # As for files recorded before the recorder wrote its metrics (or of another metrics version).
    monkeypatch.setattr("reports.metrics.recorded_metrics", lambda outcome: None)
    folder = _copy(runs, tmp_path / "runs")
    out = tmp_path / "report"
    assert build_report([folder], out, progress=False).metrics_computed == 6
    assert build_report([folder], out, progress=False).metrics_computed == 0
    target = folder / "peg_hole_printed_kpam2_s0_0001.mcap"
    true_value = pd.read_csv(out / "trials.csv").set_index("file").at[str(target), "metrics.contact_time_s"]
    # a cached value is what the report shows, as long as the file is unchanged
    cached = json.loads(cache_path(target).read_text())
    cached["metrics"]["contact_time_s"] = 1234.5
    cache_path(target).write_text(json.dumps(cached))
    assert build_report([folder], out, progress=False).metrics_computed == 0
    assert pd.read_csv(out / "trials.csv").set_index("file").at[str(target), "metrics.contact_time_s"] == 1234.5
    # the file changes (new mtime): recomputed
    st = target.stat()
    os.utime(target, ns=(st.st_atime_ns, st.st_mtime_ns + 1_000_000_000))
    assert build_report([folder], out, progress=False).metrics_computed == 1
    assert pd.read_csv(out / "trials.csv").set_index("file").at[str(target), "metrics.contact_time_s"] == true_value
    # a corrupt cache is recomputed
    cache_path(target).write_text("{not json")
    assert build_report([folder], out, progress=False).metrics_computed == 1
    assert json.loads(cache_path(target).read_text())["metrics"]["contact_time_s"] == true_value


CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")


@pytest.mark.slow
@pytest.mark.skipif(CHROMIUM is None and not os.environ.get("CI"), reason="chromium not installed (required in CI)")
def test_html_renders_in_headless_chromium(runs, tmp_path):
    assert CHROMIUM, "chromium must be installed in CI (.ci/run installs it)"
    out = tmp_path / "report"
    assert report_main([str(runs), "--out", str(out), "--quiet"]) == 0
    url = (out / "index.html").resolve().as_uri()
    flags = [CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
             "--disable-background-networking", "--disable-component-update", "--disable-sync",
             f"--user-data-dir={tmp_path / 'chromium'}"]
    dom = subprocess.run([*flags, "--dump-dom", url], capture_output=True, text=True, timeout=120).stdout
    for (task, category, agent), (k, n) in _metadata_table_one(sorted(runs.rglob("*.mcap"))).items():
        if category == "printed":  # the 0/4 mm sweep: a row per error
            for error in (0, 4):
                assert f"<td>{task}</td><td>{category} ({error} mm)</td><td>{agent}</td>" in dom
            continue
        row = "".join(f"<td>{c}</td>" for c in (task, category, agent, f"{k}/{n} ({k / n:.0%})"))
        assert row in dom, row
    shot = tmp_path / "shot.png"
    subprocess.run([*flags, f"--screenshot={shot}", "--window-size=1280,2000", url], capture_output=True, timeout=120)
    import matplotlib.pyplot as plt

    image = plt.imread(shot)
    assert image.shape[:2] == (2000, 1280) and shot.stat().st_size > 20_000
    pixels = image[..., :3].reshape(-1, 3)
    assert len(np.unique((pixels[::7] * 255).astype(np.uint8), axis=0)) > 50  # text, tables and plots, not blank
    assert (pixels.mean(axis=1) < 0.5).mean() > 0.005  # some dark ink on the page


def test_wilson_interval_known_values():
    assert wilson_interval(5, 10) == pytest.approx((0.2366, 0.7634), abs=1e-4)
    assert wilson_interval(0, 10) == pytest.approx((0.0, 0.2775), abs=1e-4)
    assert wilson_interval(10, 10) == pytest.approx((0.7225, 1.0), abs=1e-4)
    assert all(np.isnan(wilson_interval(0, 0)))
    # exact at the ends (6/6 used to give a high end a hair below 1: a negative error bar in the plot)
    for n in range(1, 60):
        assert wilson_interval(0, n)[0] == 0.0 and wilson_interval(n, n)[1] == 1.0


def test_failure_rate_plots_take_all_and_none_failed():
    from reports.plots import failure_rate_bars, failure_rate_vs_error
    from reports.summary import failure_rates

    df = pd.DataFrame({"task": "peg_hole", "category": ["usb"] * 12, "agent": ["open_loop"] * 6 + ["kpam2"] * 6,
                       "status": ["failed"] * 6 + ["success"] * 6, "success": [False] * 6 + [True] * 6,
                       "perception_error_mm": [2.0, 4.0] * 6})
    rates = failure_rates(df, ["task", "category", "agent"])
    assert rates["#failure/#trial (rate)"].tolist() == ["0/6 (0%)", "6/6 (100%)"]
    assert failure_rate_bars(rates)[:4] == b"\x89PNG"
    sweep = failure_rates(df, ["task", "category", "agent", "perception_error_mm"])
    assert failure_rate_vs_error(sweep)[:4] == b"\x89PNG"


def test_flatten_gives_dotted_scalar_columns():
    assert flatten({"config": {"perception": {"error": 0.004}}, "q": [1, 2], "x": [{"a": 1}], "s": None}) == {
        "config.perception.error": 0.004, "q.0": 1, "q.1": 2, "x": '[{"a": 1}]', "s": None}


def test_agent_label_names_checkpoints_and_options():
    from reports.trials_table import agent_label

    assert agent_label({"agent": "kpam2", "config": {"agent_options": {}}}) == "kpam2"
    assert agent_label({"agent": "kpam2", "config": {"agent_options": {"tilt_deg": 6}}}) == "kpam2 (tilt_deg=6)"
    assert agent_label({"agent": "lerobot:runs/act/checkpoints/last/pretrained_model", "config": {}}) == "lerobot:act/last"
    assert agent_label({"agent": "lerobot:runs/act/checkpoints/002000/pretrained_model", "config": {}}) == "lerobot:act/002000"
    assert agent_label({"agent": "lerobot:/some/model", "config": {}}) == "lerobot:/some/model"
    assert agent_label({"agent": "handover:runs/act/checkpoints/last/pretrained_model",
                        "config": {"agent_options": {"from_phase": "lock"}}}) == "handover:act/last (from_phase=lock)"
    # the virtual sensor from eq. (1) instead of the wrist F/T: another agent, simulated or imported
    assert agent_label({"agent": "kpam2", "config": {"sensor": "joint_torque"}}) == "kpam2 [joint_torque]"
    assert agent_label({"agent": "teleop", "imported": {"wrench_source": "joint_torque"}}) == "teleop [joint_torque]"
    assert agent_label({"agent": "teleop", "imported": {"wrench_source": "ft"}}) == "teleop"


def test_a_cache_left_by_a_finished_part_file_is_dropped(tmp_path):
    from reports.collect import find_trial_files

    (tmp_path / "a.mcap").write_bytes(b"x")
    (tmp_path / "a.mcap.metrics.json").write_text("{}")
    (tmp_path / "a.mcap.part.metrics.json").write_text("{}")  # its trial finished: a.mcap.part became a.mcap
    assert find_trial_files([tmp_path]) == [tmp_path / "a.mcap"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.mcap", "a.mcap.metrics.json"]


def test_a_part_file_renamed_away_during_the_report_is_no_crash(tmp_path):
    from reports.metrics import compute_metrics

    gone = tmp_path / "trial.mcap.part"  # listed, then finished (renamed) before its metrics were computed
    assert "gone while the report ran" in compute_metrics(gone)["error"]
    assert not list(tmp_path.iterdir())


def _quat_rot(q) -> np.ndarray:
    """Rotation matrix of a unit quaternion [x, y, z, w] (written out here, not kpam2_data.se3)."""
    x, y, z, w = np.asarray(q, dtype=float) / np.linalg.norm(q)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def _raw_tip_in_hole(path: Path) -> tuple[np.ndarray, str | None]:
    """The true peg tip in the true hole frame per /tf tick, straight from the raw messages (rosbags):
    hand pose from /tf, the true grasp panda_hand -> p_peg_end from /tf_static, the hole from the metadata's
    ``hole_pose``; and the last /agent/phase."""
    hand, grasp, phase = [], None, None
    with AnyReader([path]) as reader:
        for conn, _, raw in reader.messages():
            if conn.topic not in ("/tf", "/tf_static", "/agent/phase"):
                continue
            msg = reader.deserialize(raw, conn.msgtype)
            if conn.topic == "/agent/phase":
                phase = msg.phase
                continue
            for tf in msg.transforms:
                p, r = tf.transform.translation, tf.transform.rotation
                pose = (np.array([p.x, p.y, p.z]), _quat_rot([r.x, r.y, r.z, r.w]))
                if conn.topic == "/tf" and tf.child_frame_id == "panda_hand":
                    hand.append(pose)
                elif (tf.header.frame_id, tf.child_frame_id) == ("panda_hand", "p_peg_end"):
                    grasp = pose[0]
    hole = read_trial_info(path).trial["hole_pose"]
    p_hole, R_hole = np.array(hole["position"]), _quat_rot(hole["quaternion_xyzw"])
    tips_world = np.array([p + R @ grasp for p, R in hand])
    return (tips_world - p_hole) @ R_hole, phase


def _section(md: str, title: str) -> str:
    return md.split(f"## {title}\n")[1].split("\n## ")[0]


def _table_rows(text: str, caption: str = "") -> list[list[str]]:
    """The body rows of the markdown table under ``**caption**`` (no caption: the text's first table)."""
    lines = (text.split(f"**{caption}**")[1] if caption else text[text.index("\n|"):]).strip().splitlines()
    rows = []
    for line in lines[2:]:
        if not line.startswith("|"):
            break
        rows.append([c.strip() for c in line.strip("|").split("|")])
    return rows


def _report_failures(root: Path, tmp_path: Path) -> tuple[pd.DataFrame, dict[str, list[str]]]:
    """kpam2-report over ``root``: trials.csv by file, and the failed-trial table's rows by file name."""
    out = tmp_path / "report"
    assert report_main([str(root), "--out", str(out), "--quiet"]) == 0
    df = pd.read_csv(out / "trials.csv").set_index("file")
    rows = {r[0]: r for r in _table_rows(_section((out / "report.md").read_text(), "Where failures end"),
                                         "Failed trials")}
    return df, rows


@pytest.mark.slow
@pytest.mark.slow
def test_the_wrench_frame_section_reads_the_recorded_presses(landed, tmp_path):
    """Fig. 6's section over real trials that pressed on the fixture: the recorder's measures are the ones a
    decode of the file gives, and the raw wrist sees the contact force's arm the keypoint does not."""
    from kpam2_data.trial_metrics import trial_metrics
    from kpam2_data.trial_arrays import load_trial

    keys = ("press_ticks", "wrist_lever_m", "keypoint_lever_m", "estimate_force_error_n", "press_force_n")
    for f in sorted(landed.glob("*.mcap")):
        recorded = read_trial_info(f).outcome["metrics"]
        decoded = trial_metrics(load_trial(f))
        assert recorded["press_ticks"] > 0, f"{f.name}: no press: no test of the values"
        assert {k: recorded[k] for k in keys} == pytest.approx({k: decoded[k] for k in keys}, rel=1e-12)
        assert recorded["wrist_lever_m"] > 2 * recorded["keypoint_lever_m"], (recorded["wrist_lever_m"], recorded["keypoint_lever_m"])
    assert report_main([str(landed), "--out", str(tmp_path / "report"), "--quiet"]) == 0
    section = _section((tmp_path / "report" / "report.md").read_text(), "Keypoint wrench vs the raw wrist F/T (Fig. 6)")
    assert "| peg_hole | printed | open_loop | 2 |" in section


def test_closest_approach_and_deepest_insertion_match_the_raw_messages(landed, tmp_path):
    df, rows = _report_failures(landed, tmp_path)
    files = sorted(landed.glob("*.mcap"))
    assert len(files) == 2 and all(read_trial_info(f).status == "failed" for f in files)
    for f in files:
        tips, _ = _raw_tip_in_hole(f)
        low = tips[:, 2] <= SURFACE_BAND_M
        assert low.any(), f"{f.name}: the tip never came down to the fixture: no test of the value"
        closest = float(np.hypot(tips[low, 0], tips[low, 1]).min())
        deepest = float(-tips[:, 2].min())
        assert df.at[str(f), "metrics.closest_axis_approach_m"] == pytest.approx(closest, abs=1e-9)
        assert df.at[str(f), "metrics.max_insertion_depth_m"] == pytest.approx(deepest, abs=1e-9)
        # the rendered table in mm
        row = rows[f.name]
        assert float(row[7]) == pytest.approx(round(closest * 1000, 2), abs=1e-9)
        assert float(row[8]) == pytest.approx(round(deepest * 1000, 1), abs=1e-9)


@pytest.mark.slow
def test_failures_tables_list_every_failure_once(runs, landed, tmp_path):
    out = tmp_path / "report"
    assert report_main([str(runs), str(landed), "--out", str(out), "--quiet"]) == 0
    files = sorted([*runs.rglob("*.mcap"), *landed.glob("*.mcap")])
    failed = [f for f in files if read_trial_info(f).status == "failed"]
    assert len(failed) == 8  # every short trial times out or jams
    expected: dict[tuple[str, str, str, str], int] = {}
    for f in failed:
        info = read_trial_info(f)
        key = (info.trial["category"], info.trial["agent"], _raw_tip_in_hole(f)[1], info.outcome["reason"])
        expected[key] = expected.get(key, 0) + 1
    section = _section((out / "report.md").read_text(), "Where failures end")
    per_trial = _table_rows(section, "Failed trials")
    base = os.path.commonpath([str(runs), str(landed)])
    assert sorted(r[0] for r in per_trial) == sorted(os.path.relpath(f, base) for f in failed)
    grouped = _table_rows(section, "Failures by category, agent, last phase and reason")
    counts = [int(r[4]) for r in grouped]
    assert sum(counts) == len(failed) and counts == sorted(counts, reverse=True)
    assert {tuple(r[:4]): int(r[4]) for r in grouped} == expected
    assert len(expected) > 1  # several groups, so the order is tested
    df = pd.read_csv(out / "trials.csv")
    assert set(df.loc[df["status"] == "failed", "metrics.last_phase"]) == {k[2] for k in expected}
    html = (out / "index.html").read_text()
    assert "<h2>Where failures end</h2>" in html and "<th>closest approach to axis (mm)</th>" in html


@pytest.mark.slow
def test_closest_approach_is_empty_when_the_tip_never_came_down(runs, tmp_path):
    df, rows = _report_failures(runs, tmp_path)
    files = sorted(runs.glob("peg_hole_printed_kpam2_*.mcap"))
    for f in files:
        tips, _ = _raw_tip_in_hole(f)
        assert tips[:, 2].min() > SURFACE_BAND_M  # 1.5 s: still approaching, well above the fixture
        assert np.isnan(df.at[str(f), "metrics.closest_axis_approach_m"])
        assert rows[f.name][7] == "-"
    # ... although high above it the tip passed within a fraction of a millimetre of the axis
    assert min(np.hypot(*_raw_tip_in_hole(f)[0][:, :2].T).min() for f in files) < 0.001


def test_closest_approach_counts_only_ticks_at_most_3mm_above_the_top():
    from kpam2_data.trial_metrics import closest_axis_approach

    assert SURFACE_BAND_M == 0.003
    tips = np.array([[0.0001, 0.0, 0.0031],  # nearest the axis, but 3.1 mm above the top: not counted
                     [0.003, 0.004, 0.003],  # exactly 3 mm above: counted
                     [0.006, 0.008, -0.002]])  # in the hole's wall region, 2 mm down
    assert closest_axis_approach(tips) == pytest.approx(0.005)
    assert closest_axis_approach(tips[:1]) is None


def test_last_phase_prefers_the_outcome_and_no_failures_say_so():
    from reports.report import failures_section
    from reports.render import markdown_table
    from reports.summary import failed_trials, failures_by_phase

    df = pd.DataFrame({"file": ["a", "b", "c", "d"], "status": ["failed", "failed", "incomplete", "success"],
                       "category": "usb", "instance.instance_id": "usb_a", "agent": "kpam2", "instance.split": "train",
                       "reason": ["jammed", "jammed", "incomplete", ""], "outcome.phase": ["insert", None, None, None],
                       "metrics.last_phase": ["slide", "sink", "touch", "insert"],
                       "metrics.closest_axis_approach_m": [0.0012345, None, 0.0, 0.0]})
    table = failed_trials(df)
    assert table["file"].tolist() == ["a", "b"] and table["last phase"].tolist() == ["insert", "sink"]
    assert table["closest approach to axis (mm)"].tolist()[0] == 1.23
    assert "| a | usb | usb_a | kpam2 | train | insert | jammed | 1.23 | - | - |" in markdown_table(table)
    assert failures_by_phase(df).values.tolist() == [["usb", "kpam2", "insert", "jammed", 1],
                                                     ["usb", "kpam2", "sink", "jammed", 1]]
    none = failures_section(df[df["status"] != "failed"])
    assert none.tables == [] and none.text == "None: no finished trial failed."


def test_wiping_force_statistics_are_over_whole_windows_and_all_samples():
    from kpam2_data.trial_metrics import min_moving_mean
    from reports.tasks.wiping import pooled_mean_std

    force = np.array([10.0, 10.0, 1.0, 10.0, 10.0, 10.0, 0.0, 4.0])
    wiping = np.array([True, True, True, True, True, True, False, True])
    # windows of 3 inside the wiping ticks only: the 0 N tick outside is never counted
    assert min_moving_mean(force, wiping, 3) == pytest.approx(7.0)
    assert min_moving_mean(force, np.zeros(8, dtype=bool), 3) is None
    assert min_moving_mean(force[:2], wiping[:2], 3) is None
    parts = [np.array([1.0, 2.0, 3.0]), np.array([10.0, 20.0])]
    pooled = pooled_mean_std(np.array([3, 2]), np.array([p.mean() for p in parts]), np.array([p.std() for p in parts]))
    assert pooled == pytest.approx((np.concatenate(parts).mean(), np.concatenate(parts).std()))
    assert pooled_mean_std(np.array([0]), np.array([np.nan]), np.array([np.nan])) is None


def test_wiping_rows_get_wiping_columns_and_peg_rows_keep_theirs():
    from reports.render import markdown_table
    from reports.summary import contact_summary, failed_trials, failure_reasons

    df = pd.DataFrame({
        "file": ["w1", "w2", "p1"], "status": ["failed", "success", "failed"], "success": [False, True, False],
        "task": ["wiping", "wiping", "peg_hole"], "category": ["erasers", "erasers", "usb"], "agent": "kpam2",
        "instance.instance_id": ["block_a", "block_a", "usb_a"], "instance.split": "train",
        "reason": ["off_edge", "", "jammed"], "outcome.phase": ["wipe", "done", "insert"],
        "outcome.erased_fraction": [0.25, 1.0, None], "time_to_insert_s": [None, 9.5, None],
        "metrics.wiping_ticks": [100, 300, None], "metrics.wiping_force_mean_n": [9.0, 11.0, None],
        "metrics.wiping_force_std_n": [1.0, 1.0, None], "metrics.wiping_force_min_mean_n": [6.04, 8.0, None],
        "metrics.max_front_edge_offset_m": [0.0213, 0.004, None], "metrics.peak_contact_force_n": [14.0, 13.0, 30.0]})
    wiping = failed_trials(df, "wiping")
    assert wiping["file"].tolist() == ["w1"]
    assert "| w1 | erasers | block_a | kpam2 | train | wipe | off_edge | 6 | 21.3 | 25 |" in markdown_table(wiping)
    assert failed_trials(df)["file"].tolist() == ["p1"] and "deepest insertion (mm)" in failed_trials(df)
    row = contact_summary(df, "wiping").iloc[0]
    # pooled over the 400 ticks: mean 10.5, variance 1 + (100 * 1.5^2 + 300 * 0.5^2) / 400
    assert row["wiping"] == 2 and row["normal force N (mean)"] == "10.50" and row["normal force N (std)"] == "1.32"
    assert row["least 50 ms mean force N"] == "6.04" and row["max edge offset mm"] == "21.30"
    assert row["erased % (mean)"] == "62.50" and row["successes"] == 1
    assert "time to insert s (median)" in contact_summary(df, "peg_hole")
    reasons = failure_reasons(df)
    assert {"off_edge", "lost_contact", "jammed"} <= set(reasons.columns)
    assert "off_edge" not in failure_reasons(df[df["task"] == "peg_hole"]).columns


@pytest.mark.slow
def test_wiping_report_reads_the_truth_while_wiping(wiping_trials, tmp_path):
    from kpam2_data.trial_arrays import load_trial

    root = tmp_path / "runs"
    files = {}
    for kind, path in wiping_trials.items():
        (root / kind).mkdir(parents=True)
        files[kind] = Path(shutil.copy(path, root / kind))
    out = tmp_path / "report"
    assert report_main([str(root), "--out", str(out), "--quiet"]) == 0
    df = pd.read_csv(out / "trials.csv").set_index("file")
    pooled = []
    for kind, f in files.items():
        a, row = load_trial(f), df.loc[str(f)]
        on, force = a.truth_of("wiping") > 0.5, a.truth_of("normal_force")
        assert row["task"] == "wiping" and row["metrics.wiping_ticks"] == on.sum()
        pooled.append(force[on])
        if not on.any():
            assert np.isnan(row["metrics.wiping_force_mean_n"])
            continue
        assert row["metrics.wiping_force_mean_n"] == pytest.approx(force[on].mean())
        offset = np.abs(a.truth_of("front_edge_offset")[on]).max()
        assert row["metrics.max_front_edge_offset_m"] == pytest.approx(offset)
        means = [force[i:i + 5].mean() for i in range(len(a) - 4) if on[i:i + 5].all()]  # 50 ms at 100 Hz
        assert row["metrics.wiping_force_min_mean_n"] == pytest.approx(min(means) if means else np.nan, nan_ok=True)
    assert len(pooled[0]) > 100, "the successful trial barely wiped: no test of the force while wiping"
    md = (out / "report.md").read_text()
    contact = _section(md, "Contact and wiping")
    every = np.concatenate(pooled)
    wiped = 1 + int(len(pooled[1]) > 0)
    assert f"| wiping | erasers | kpam2 | 2 | {wiped} | {every.mean():.2f} | {every.std():.2f} |" in contact
    failures = _section(md, "Where failures end")
    (failed,) = _table_rows(failures, "Failed trials")
    assert failed[0] == files["failed"].name  # relative to the folder of the failures
    assert failed[6] == read_trial_info(files["failed"]).outcome["reason"]
    assert "least normal force, 50 ms mean (N)" in failures and "closest approach" not in failures
    header = next(line for line in _section(md, "Failure reasons").splitlines() if line.startswith("| task |"))
    assert "lost_contact" in header and "off_edge" in header and "jammed" not in header
    assert (out / "plots" / "erased_fraction.png").stat().st_size > 1000
    # failures by the board's true tilt, from the metadata: each trial in the bin of its tilt
    tilts = _table_rows(contact, "Failure rate by board tilt")
    for f in files.values():
        tilt = read_trial_info(f).trial["board_tilt_deg"]
        label = next(f"{lo:g}-{hi:g}" for lo, hi in ((0, 3), (3, 6), (6, 10)) if tilt <= hi)
        assert any(row[3] == label for row in tilts), (tilt, tilts)
    assert sum(int(row[4].split("/")[1].split()[0]) for row in tilts) == 2
    # and by the plan's vertical error, here from the file's /tf_static (the table reads the metadata)
    gaps = _table_rows(contact, "Failure rate by the vertical detection error (board height and grasp, mm above the "
                                "true board where a plan on the perceived surface puts the felt)")
    for f in files.values():
        a = load_trial(f)
        edge, seen = a.static("world", "p_board_edge"), a.static("world", "p_board_edge_perceived")
        grasp, grasp_seen = a.static("panda_hand", "p_center"), a.static("panda_hand", "p_center_perceived")
        gap = 1000 * (edge[:3, 2] @ (seen[:3, 3] - edge[:3, 3]) + grasp_seen[:3, 2] @ (grasp[:3, 3] - grasp_seen[:3, 3]))
        edges = (-np.inf, -6, -3, 0, 3, 6, np.inf)
        label = next(f"{lo:g} to {hi:g}" for lo, hi in zip(edges[:-1], edges[1:]) if gap <= hi)
        assert any(row[3] == label for row in gaps), (gap, gaps)
    assert sum(int(row[4].split("/")[1].split()[0]) for row in gaps) == 2


@pytest.mark.slow
def test_the_recorders_metrics_are_the_decoded_ones_and_a_fresh_report_decodes_nothing(wiping_trials, tmp_path):
    """The recorder writes the report's metrics into the outcome from the ticks it wrote; decoding the
    same file gives the very same numbers, so a report of fresh files reads only metadata."""
    from kpam2_data.trial_arrays import load_trial
    from kpam2_data.trial_metrics import trial_metrics
    from reports.metrics import recorded_metrics
    from reports.report import build_report

    root = tmp_path / "runs"
    assert record_main(["--category", "lego", "--agent", "kpam2", "--trials", "1", "--seed", "3", "--time-limit", "6",
                        "--quiet", "--no-table", "--out", str(root)]) == 0
    for f in wiping_trials.values():
        shutil.copy(f, root)
    files = sorted(root.glob("*.mcap"))
    assert len(files) == 3
    for f in files:
        recorded = recorded_metrics(read_trial_info(f).outcome)
        assert recorded is not None and recorded == trial_metrics(load_trial(f)), f.name
    result = build_report([root], tmp_path / "report", progress=False)
    assert result.trials == 3 and result.metrics_computed == 0 and not list(root.glob("*.metrics.json"))
    df = pd.read_csv(tmp_path / "report" / "trials.csv")
    assert not [c for c in df.columns if c.startswith("outcome.metrics")]


@pytest.mark.slow
def test_wrist_and_joint_torque_sensing_stand_side_by_side_on_the_same_draws(tmp_path):
    root = tmp_path / "runs"
    common = ["--category", "lego", "--agent", "kpam2", "--seed", "3", "--time-limit", "2", "--quiet", "--no-table"]
    assert record_main([*common, "--trials", "2", "--out", str(root / "wrist")]) == 0
    out = tmp_path / "report"
    assert report_main([str(root), "--out", str(out), "--quiet"]) == 0
    assert "Wrist F/T vs joint-torque sensing" not in (out / "report.md").read_text()  # no pair: no section
    assert record_main([*common, "--trials", "1", "--sensor", "joint_torque", "--out", str(root / "eq1")]) == 0
    shutil.rmtree(out)
    assert report_main([str(root), "--out", str(out), "--quiet"]) == 0
    rows = _table_rows(_section((out / "report.md").read_text(), "Wrist F/T vs joint-torque sensing"))
    # one draw in common (seed 3, index 0): both rows count just it, the wrist trial of index 1 is left out
    assert [r[:5] for r in rows] == [["peg_hole", "lego", "kpam2", "joint torques, eq. (1)", "1/1 (100%)"],
                                     ["peg_hole", "lego", "kpam2", "wrist F/T", "1/1 (100%)"]]


@pytest.mark.slow
def test_usb_failures_are_binned_by_the_hole_error_along_the_ports_short_side(tmp_path):
    from kpam2_data.trial_arrays import load_trial

    root = tmp_path / "runs"
    common = ["--category", "usb", "--agent", "kpam2", "--seed", "4", "--time-limit", "1", "--quiet", "--no-table"]
    assert record_main([*common, "--trials", "3", "--out", str(root / "one")]) == 0
    assert record_main([*common, "--trials", "2", "--two-step", "--out", str(root / "one")]) == 0  # one folder, both
    assert len(list((root / "one").glob("peg_hole_usb_two-step_kpam2_s4_*.mcap"))) == 2
    out = tmp_path / "report"
    assert report_main([str(root), "--out", str(out), "--quiet"]) == 0
    rows = _table_rows(_section((out / "report.md").read_text(), "Contact and insertion"),
                       "Failure rate by the hole detection's error along a rectangular opening's short side")
    expected = {}
    for f in sorted(root.rglob("*.mcap")):  # from the file's /tf_static and the instance's size, not the metadata poses
        a = load_trial(f)
        hole, seen = a.static("world", "p_hole_top"), a.static("world", "p_hole_top_perceived")
        inst = a.info.trial["instance"]
        axis = hole[:3, 1] if inst["hole_y"] <= inst["hole_x"] else hole[:3, 0]
        error = abs(axis @ (seen[:3, 3] - hole[:3, 3])) * 1000
        assert error <= a.info.trial["hole_detection_error_m"] * 1000 + 1e-6  # a part of the detection's error
        key = (f"{a.info.trial['config']['perception']['effective_error'] * 1000:g}", f"{int(error)}-{int(error) + 1}")
        expected[key] = expected.get(key, 0) + 1
    got = {(r[3], r[4]): int(r[5].split("/")[1].split()[0]) for r in rows}
    assert got == expected and sum(got.values()) == 5  # the two-step batch did not resume the one-look trials
    # two-step is another pipeline: its own rows, in Table I too
    assert {(r[1], r[3]) for r in rows} <= {("usb", "5"), ("usb (two-step)", "2")}
    table_one = _section((out / "report.md").read_text(), "Table I: #failure/#trial (failure rate)")
    assert "| peg_hole | usb | kpam2 | 3/3 (100%) |" in table_one and "| peg_hole | usb (two-step) | kpam2 | 2/2 (100%) |" in table_one


@pytest.mark.slow
def test_the_pose_baseline_reads_on_its_templates_instance_and_on_the_others(tmp_path):
    import yaml

    root = tmp_path / "runs"
    common = ["--category", "printed", "--split", "train", "--trials", "4", "--seed", "3", "--time-limit", "1", "--quiet",
              "--no-table"]
    for agent in ("pose_icp", "kpam2"):
        assert record_main([*common, "--agent", agent, "--out", str(root / agent)]) == 0
    out = tmp_path / "report"
    assert report_main([str(root), "--out", str(out), "--quiet"]) == 0
    rows = _table_rows(_section((out / "report.md").read_text(), "Pose baseline: its template's instance vs the others"))
    got = {(r[2], r[3]): r[4] for r in rows}
    # the printed template is square_20 of objects.yaml (the same side, length and depth): read from the two files
    here = Path(__file__).resolve().parents[1]
    template = yaml.safe_load((here / "policies" / "agents" / "pose_templates.yaml").read_text())["printed"]
    own = [i["id"] for i in yaml.safe_load((here / "sim_dart" / "objects.yaml").read_text())["categories"]["printed"]["instances"]
           if all(i.get(k) == template[k] for k in ("shape", "side", "length", "depth"))]
    ids = [read_trial_info(f).trial["instance"]["instance_id"] for f in sorted((root / "pose_icp").glob("*.mcap"))]
    n_own = sum(i in own for i in ids)
    assert own == ["square_20"] and 0 < n_own < 4
    for agent in ("pose_icp", "kpam2"):
        assert got[(agent, "the template's")] == f"{n_own}/{n_own} (100%)"  # 1 s: every trial a timeout
        assert got[(agent, "the others")] == f"{4 - n_own}/{4 - n_own} (100%)"
    others = tmp_path / "others"  # without a trial on the template's instance the section says nothing: absent
    others.mkdir()
    for f in root.rglob("*.mcap"):
        if read_trial_info(f).trial["instance"]["instance_id"] not in own:
            shutil.copy(f, others / f.name)
    assert report_main([str(others), "--out", str(tmp_path / "r2"), "--quiet"]) == 0
    assert "Pose baseline" not in (tmp_path / "r2" / "report.md").read_text()
