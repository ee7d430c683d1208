"""End-to-end recording with real DART trials, read back with rosbags and the mcap reader."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
from mcap.reader import make_reader
from rosbags.highlevel import AnyReader

from kpam2_data.mcap_format import TOPICS, read_trial_info
from recorders.cli import BATCH_LOG, main, read_batch_log

SHORT = ["--task", "peg_hole", "--time-limit", "1.5", "--quiet"]


def _record(out: Path, *extra: str) -> int:
    return main([*SHORT, "--out", str(out), *extra])


@pytest.mark.slow
def test_record_reads_back_with_rosbags_and_mcap(tmp_path):
    out = tmp_path / "runs"
    assert _record(out, "--category", "printed", "--agent", "kpam2", "--trials", "2", "--seed", "3") == 0
    files = sorted(out.glob("*.mcap"))
    assert [f.name for f in files] == ["peg_hole_printed_kpam2_s3_0000.mcap", "peg_hole_printed_kpam2_s3_0001.mcap"]
    with AnyReader([files[0]]) as reader:
        topics = {c.topic: c.msgtype for c in reader.connections}
        assert topics == {t: v[0] for t, v in TOPICS.items()}
        frames, static = set(), []
        n_joint = 0
        for conn, _, raw in reader.messages():
            msg = reader.deserialize(raw, conn.msgtype)
            if conn.topic == "/tf":
                frames |= {(tf.header.frame_id, tf.child_frame_id) for tf in msg.transforms}
            if conn.topic == "/tf_static":
                static.append({(tf.header.frame_id, tf.child_frame_id) for tf in msg.transforms})
            if conn.topic == "/joint_states":
                n_joint += 1
                assert list(msg.name) == [f"panda_joint{i}" for i in range(1, 8)]
        assert frames == {("world", "panda_hand")}
        assert static == [{("world", "nominal"), ("world", "p_hole_top"), ("world", "p_hole_top_perceived"),
                           ("panda_hand", "p_peg_end"), ("panda_hand", "p_peg_end_perceived")}]
        assert n_joint >= 150  # 1.5 s at 100 Hz
    with open(files[0], "rb") as f:
        metadata = {m.name: m.metadata for m in make_reader(f).iter_metadata()}
    assert {"kpam2.trial", "kpam2.outcome"} <= set(metadata)
    info = read_trial_info(files[0])
    assert info.status in ("success", "failed")
    for key in ("task", "category", "instance", "grasp_pose", "hole_pose", "hole_detection_error_m", "seed",
                "agent", "agent_config", "config", "package_version"):
        assert key in info.trial, key
    assert info.trial["category"] == "printed" and info.trial["seed"] == 3
    assert abs(info.trial["config"]["perception"]["error"] - 0.005) < 1e-12


@pytest.mark.slow
def test_same_seed_same_log_and_resume(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    assert _record(a, "--category", "lego", "--agent", "open_loop", "--trials", "1", "--seed", "7") == 0
    assert _record(b, "--category", "lego", "--agent", "open_loop", "--trials", "1", "--seed", "7") == 0
    fa, fb = next(a.glob("*.mcap")), next(b.glob("*.mcap"))
    assert fa.read_bytes() == fb.read_bytes()
    # Resume: a finished trial is kept, a killed one (.part) is redone, nothing is duplicated.
    before = fa.stat().st_mtime_ns
    part = a / "peg_hole_lego_open-loop_s7_0001.mcap.part"
    part.write_bytes(b"half a trial")
    assert _record(a, "--category", "lego", "--agent", "open_loop", "--trials", "2", "--seed", "7") == 0
    assert fa.stat().st_mtime_ns == before
    assert not part.exists()
    names = ["peg_hole_lego_open-loop_s7_0000.mcap", "peg_hole_lego_open-loop_s7_0001.mcap"]
    assert sorted(p.name for p in a.iterdir()) == sorted([*names, BATCH_LOG])
    # The batch log: one line per trial file, the resumed batch's appended, where each ran.
    log = read_batch_log(a)
    assert [line["file"] for line in log] == names and {line["backend"] for line in log} == {"local"}
    assert all(line["host"] and line["pid"] > 0 and line["node_id"] is None for line in log)


@pytest.mark.parametrize("args, message", [
    (["--task", "wipe"], "unknown task 'wipe'"),
    (["--category", "nope"], "unknown category 'nope'"),
    (["--agent", "nope"], "unknown agent 'nope'"),
    (["--objects", "/nonexistent/objects.yaml"], "cannot read objects file"),
    (["--trials", "0"], "--trials must be at least 1"),
    (["--perception-error", "nan"], "--perception-error must be"),
    (["--perception-error", "0,x"], "--perception-error '0,x' is not a number or a comma-separated list"),
    (["--perception-error", "2,-1"], "--perception-error must be a non-negative number (got '-1')"),
    (["--perception-error", "2,"], "is not a number or a comma-separated list"),
    (["--task", "wiping", "--two-step"], "task 'wiping' has no second look: two-step perception is for peg_hole"),
    (["--two-step", "--look-distance", "0"], "--look-distance must be a positive number"),
])
def test_bad_input_is_one_line_and_exit_2(tmp_path, args, message):
    proc = subprocess.run([sys.executable, "-m", "recorders.cli", "--out", str(tmp_path / "o"), *args],
                          capture_output=True, text=True)
    assert proc.returncode == 2
    lines = [line for line in proc.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and message in lines[0], proc.stderr
    assert "Traceback" not in proc.stderr


def test_bad_objects_file_and_unwritable_out(tmp_path):
    bad = tmp_path / "objects.yaml"
    bad.write_text("categories:\n  mine:\n    instances:\n      - {id: a, shape: hexagon, side: 0.01, length: 0.05, depth: 0.02}\n")
    proc = subprocess.run([sys.executable, "-m", "recorders.cli", "--objects", str(bad), "--category", "mine",
                           "--out", str(tmp_path / "o")], capture_output=True, text=True)
    assert proc.returncode == 2 and "'shape' must be one of" in proc.stderr and "Traceback" not in proc.stderr
    blocker = tmp_path / "file"
    blocker.write_text("")
    proc = subprocess.run([sys.executable, "-m", "recorders.cli", "--out", str(blocker / "sub")], capture_output=True, text=True)
    assert proc.returncode == 2 and "cannot write to output folder" in proc.stderr


def test_user_objects_file_extends_categories(tmp_path):
    from sim_dart.catalog import load_categories
    from sim_dart.objects import BUILTIN_OBJECTS

    mine = tmp_path / "objects.yaml"
    mine.write_text(BUILTIN_OBJECTS.read_text() + """
  hex_keys:
    friction: 0.3
    clearance: 0.0003
    instances:
      - {id: rect_a, shape: rect, x: 0.010, y: 0.006, length: 0.06, depth: 0.02}
""")
    cats = load_categories(mine)
    assert set(cats) == {"printed", "lego", "usb", "hex_keys"}
    assert cats["hex_keys"][0].geometry["hole_x"] == pytest.approx(0.0103)
    for name in ("printed", "lego", "usb"):
        assert len(load_categories()[name]) >= 4


@pytest.mark.slow
def test_a_peg_that_goes_down_beside_the_fixture_is_not_inserted(tmp_path):
    """Depth along the hole axis alone would call this a success: perceived 80 mm off, the open-loop
    peg descends past the plate's edge to the table."""
    from kpam2_data.trial_arrays import load_trial

    out = tmp_path / "o"
    assert _record(out, "--category", "printed", "--agent", "open_loop", "--trials", "1", "--seed", "1",
                   "--perception-error", "80", "--time-limit", "8") == 0
    f = next(out.glob("*.mcap"))
    info = read_trial_info(f)
    assert info.status == "failed" and info.outcome["reason"] == "missed_hole", info.outcome
    depth = load_trial(f).insertion_depth()
    assert depth[-1] > 0.001  # it did go below the fixture top, beside the hole


def test_inside_opening_is_the_cross_section():
    import numpy as np

    from kpam2_data.fixture import inside_opening

    rect = {"shape": "rect", "hole_x": 0.012, "hole_y": 0.004}
    assert inside_opening(rect, np.array([0.0059, -0.0019, -0.01]))
    assert not inside_opening(rect, np.array([0.0, 0.0021, -0.01]))
    disc = {"shape": "round", "hole_d": 0.02}
    assert inside_opening(disc, np.array([0.007, 0.007, 0.0])) and not inside_opening(disc, np.array([0.008, 0.007, 0.0]))


def _in_box(size, T_fixture_box, p) -> bool:
    import numpy as np

    q = T_fixture_box[:3, :3].T @ (p - T_fixture_box[:3, 3])
    return bool(np.all(np.abs(q) <= np.asarray(size) / 2 + 1e-9))


def test_every_plate_covers_the_square_of_its_fixture_size():
    """The search's first touch comes down about 6 cm out along the nominal frame's diagonal (plus the
    perception error): every fixture's top must reach there. A round hole's plate once was a disc of
    radius fixture_size / 2, and half of the round-peg trials measured their contact on its edge."""
    import numpy as np

    from kpam2_data.fixture import hole_fixture_boxes, inside_opening
    from sim_dart.catalog import load_categories

    for instances in load_categories().values():
        for inst in instances:
            g = inst.geometry
            boxes = hole_fixture_boxes(g)
            half = g["fixture_size"] / 2 * 0.999
            grown = dict(g, hole_x=g.get("hole_x", 0) + 2 * g["chamfer"], hole_y=g.get("hole_y", 0) + 2 * g["chamfer"],
                         hole_d=g.get("hole_d", 0) + 2 * g["chamfer"])
            for x in np.linspace(-half, half, 41):
                for y in np.linspace(-half, half, 41):
                    p = np.array([x, y, -1e-6])
                    if inside_opening(grown, p):
                        continue
                    assert any(_in_box(size, T, p) for size, T in boxes), f"{inst.instance_id}: no plate at {p[:2]}"


def _children(pid: int) -> set[int]:
    from pathlib import Path

    kids = set()
    for task in Path(f"/proc/{pid}/task").glob("*"):
        kids |= {int(k) for k in (task / "children").read_text().split()}
    return kids


def _alive(pid: int) -> bool:
    from pathlib import Path

    try:
        return Path(f"/proc/{pid}/stat").read_text().split(")")[-1].split()[0] != "Z"
    except FileNotFoundError:
        return False


@pytest.mark.slow
@pytest.mark.skipif(not Path("/proc/self/task").exists(), reason="reads process children from /proc (Linux)")
def test_workers_of_a_killed_batch_exit(tmp_path):
    """A batch killed while its workers run trials leaves no worker running on (they used to finish their
    trial and burn the cores for minutes); the trials in progress stay .part files, redone on resume."""
    import os
    import signal
    import subprocess
    import time

    out = tmp_path / "runs"
    proc = subprocess.Popen([sys.executable, "-m", "recorders.cli", "--category", "printed", "--agent", "kpam2",
                             "--trials", "4", "--workers", "2", "--seed", "3", "--quiet", "--out", str(out)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 120
        while len(list(out.glob("*.mcap.part"))) < 2 and time.monotonic() < deadline:
            time.sleep(0.2)
        assert len(list(out.glob("*.mcap.part"))) >= 2, "the workers never started their trials"
        workers = _children(proc.pid)
        assert workers
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
        deadline = time.monotonic() + 15
        while any(_alive(w) for w in workers) and time.monotonic() < deadline:
            time.sleep(0.2)
        assert not any(_alive(w) for w in workers), "workers of the killed batch still run"
    finally:
        if proc.poll() is None:
            proc.kill()


def test_an_agent_of_several_checkpoints_gets_a_short_file_name_of_its_own():
    from recorders.cli import MAX_AGENT_SLUG, agent_slug

    paths = [f"/runs/m{k}/checkpoints/last/pretrained_model" for k in range(4)]
    many = "ensemble:" + ",".join(paths)
    slug = agent_slug(many)
    assert slug.startswith("ensemble-m0-last-x4-") and len(slug) == len("ensemble-m0-last-x4-") + 6
    assert agent_slug(many.replace("/m3/", "/m4/")) != slug  # every member is in the name's hash
    assert agent_slug(f"lerobot:{paths[0]}").startswith("lerobot-m0-last-")
    long_spec = "x" * 300
    assert len(agent_slug(long_spec)) == MAX_AGENT_SLUG and agent_slug(long_spec) != agent_slug(long_spec + "y")
    assert agent_slug("kpam2") == "kpam2" and agent_slug("open_loop") == "open-loop"


def test_the_same_agent_with_other_options_gets_other_file_names():
    """A batch with ``--agent-option``s into a folder that holds the same agent's trials without them (or with
    others) runs its own: a resumed batch skips only files of its own name."""
    from recorders.cli import trial_path
    from recorders.episode import TrialConfig

    def path(**kw):
        return trial_path(Path("out"), TrialConfig(**kw), 0, 3).name

    plain = path()
    tilted = path(agent_options={"tilt_deg": 5, "rate_hz": 50})
    assert plain == "peg_hole_printed_kpam2_s0_0003.mcap"
    assert tilted not in (plain, path(agent_options={"tilt_deg": 6, "rate_hz": 50}))
    assert tilted == path(agent_options={"rate_hz": 50, "tilt_deg": 5}) and tilted.startswith("peg_hole_printed_kpam2-o")
    shadowed = path(agent="open_loop", shadow="kpam2")
    assert shadowed != path(agent="open_loop", shadow="kpam2", shadow_options={"follow": False})
