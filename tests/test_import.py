"""``kpam2-import``: simulated trials published as a robot would (``tests.bag_helpers``: rosbags' writers, mixed
rates, jittered stamps, a dropout) come back as the same trials; bags that are not the mapping's are one
line and exit 2, leaving no trial file."""

from __future__ import annotations

import csv
import re
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import yaml

from bag_helpers import T0_NS, BagPlan, franka_mapping, write_bag
from kpam2_data import se3
from kpam2_data.mcap_format import read_trial_info
from kpam2_data.tasks import task_spec
from kpam2_data.trial_arrays import load_trial
from recorders.bag_mapping import parse_mapping
from recorders.bag_streams import Resampler, Stream
from recorders.cli import main as record_main
from recorders.import_cli import main as import_main
from reports.collect import read_infos
from reports.summary import table_one
from reports.trials_table import trials_frame

KINDS = ("ros1", "sqlite3", "mcap")


@pytest.fixture(scope="module")
def sim_trials(tmp_path_factory) -> list[Path]:
    """Two short kpam2 peg-hole trials (6 s: contact, then the timeout)."""
    out = tmp_path_factory.mktemp("sim")
    assert record_main(["--task", "peg_hole", "--category", "printed", "--agent", "kpam2", "--trials", "2", "--seed", "3",
                        "--time-limit", "6", "--quiet", "--no-table", "--out", str(out)]) == 0
    return sorted(out.glob("*.mcap"))


def _bag_path(folder: Path, kind: str, name: str) -> Path:
    return folder / (f"{name}.bag" if kind == "ros1" else name)


def _write_mapping(folder: Path, trial: Path, name: str = "mapping.yaml", **extra) -> Path:
    path = folder / name
    path.write_text(yaml.safe_dump(franka_mapping(load_trial(trial), **extra)))
    return path


def _outcomes_csv(folder: Path, trials: list[Path], names: list[str]) -> Path:
    path = folder / "outcomes.csv"
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["episode", "success", "reason"])
        for trial, name in zip(trials, names):
            out = read_trial_info(trial).outcome
            w.writerow([name, out["success"], out["reason"]])
    return path


def _matched(a, b):
    """Indices of the ticks both trials have, by the stamp of t = 0 the import wrote."""
    offset = b.info.trial["imported"]["t0_stamp_ns"] - T0_NS
    ta, tb = np.round(a.t * 1e9).astype(np.int64), np.round(b.t * 1e9).astype(np.int64) + offset
    _, ia, ib = np.intersect1d(ta, tb, return_indices=True)
    return ia, ib


def _angle_deg(d6a: np.ndarray, d6b: np.ndarray) -> float:
    Ra, Rb = se3.rot_from_6d(d6a), se3.rot_from_6d(d6b)
    return float(np.degrees(np.arccos(np.clip((np.trace(Ra.T @ Rb) - 1) / 2, -1, 1))))


@pytest.mark.parametrize("kind", KINDS)
def test_round_trip(kind, sim_trials, tmp_path, capsys):
    """Poses within 0.1 mm and 0.1 degree, wrenches within 0.05 N (N m), the command exact, the dropout's ticks
    skipped as gaps; Table I over the imports equals Table I over the originals."""
    names = [f"trial{k}" for k in range(len(sim_trials))]
    bags = [write_bag(_bag_path(tmp_path, kind, n), load_trial(t), BagPlan(kind), seed=k)
            for k, (t, n) in enumerate(zip(sim_trials, names))]
    target = {"ros1": "tf", "sqlite3": "pose_topic", "mcap": "fixed"}[kind]  # each way of giving the target
    outcomes = {"csv": str(_outcomes_csv(tmp_path, sim_trials, names))}
    out = tmp_path / "imported"
    for trial, bag in zip(sim_trials, bags):  # a mapping per trial: each grasped its peg its own way
        mapping = _write_mapping(tmp_path, trial, name=f"{bag.stem}.yaml", target=target, outcomes=outcomes)
        assert import_main([str(bag), "--config", str(mapping), "--out", str(out)]) == 0
        assert "gap tick(s) skipped" in capsys.readouterr().out
    imported = sorted(out.glob("*.mcap"))
    assert [p.name for p in imported] == [f"peg_hole_printed_kpam2_{n}.mcap" for n in names]
    pressed = []
    for orig, imp in zip(sim_trials, imported):
        a, b = load_trial(orig), load_trial(imp)
        ia, ib = _matched(a, b)
        gaps = b.info.outcome["import_gaps"]
        assert 3 <= gaps["ticks"] <= 7 and 0.99 <= gaps["spans_s"][0][0] <= 1.01  # the 50 ms dropout of the F/T
        assert len(ia) == len(b.t) >= len(a.t) - 8
        assert b.state_names == a.state_names
        for k in range(0, a.state.shape[1] - 6, 9):  # each keypoint: position, then its 6D rotation
            assert np.abs(a.state[ia, k:k + 3] - b.state[ib, k:k + 3]).max() < 1e-4
            assert max(_angle_deg(a.state[i, k + 3:k + 9], b.state[j, k + 3:k + 9]) for i, j in zip(ia, ib)) < 0.1
        assert np.abs(a.wrench_keypoint[ia] - b.wrench_keypoint[ib]).max() < 0.05
        pressed.append(np.abs(a.wrench_keypoint[ia, 2]).max())
        np.testing.assert_allclose(b.twist[ib], a.twist[ia], atol=1e-9)
        np.testing.assert_allclose(b.tau_ext[ib], a.tau_ext[ia], atol=0.05)
        # a robot's log knows the keypoints as perceived: the import's depth is the perceived one of the original
        tip = (a.T_world_hand @ a.static("panda_hand", "p_peg_end_perceived"))[:, :, 3]
        perceived_depth = -(tip @ se3.T_inv(a.static("world", "p_hole_top_perceived")).T)[:, 2]
        np.testing.assert_allclose(b.insertion_depth()[ib], perceived_depth[ia], atol=1e-4)
    assert max(pressed) > 2.0  # a trial pressed (N): the wrenches compared are not all zeros
    tables = [table_one(trials_frame(read_infos(files)[0], {})) for files in (sim_trials, imported)]
    pd.testing.assert_frame_equal(tables[0], tables[1])


def test_eq1_wrench_from_joint_torques(sim_trials, tmp_path):
    """``wrench.source: joint_torque``: eq. (1) on the custom FrankaState's external torques, untared, is the
    simulator's own /wrench_estimate moved to nominal axes."""
    bag = write_bag(tmp_path / "bag", load_trial(sim_trials[0]), BagPlan("mcap", dropout=None))
    mapping = _write_mapping(tmp_path, sim_trials[0], wrench={"source": "joint_torque"})
    assert import_main([str(bag), "--config", str(mapping), "--out", str(tmp_path / "out"), "--quiet"]) == 0
    a, b = load_trial(sim_trials[0]), load_trial(next((tmp_path / "out").glob("*.mcap")))
    ia, ib = _matched(a, b)
    R_nom_world = se3.T_inv(a.static("world", "nominal"))[:3, :3]
    expected = np.array([se3.rotate_6(R_nom_world, w) for w in a.wrench_estimate[ia]])
    assert np.abs(expected[:, 2]).max() > 2.0
    assert np.abs(b.wrench_keypoint[ib] - expected).max() < 0.05
    assert b.info.trial["imported"]["wrench_source"] == "joint_torque"


def test_unlabeled_and_derived_action(sim_trials, tmp_path):
    """Without outcomes a trial is ``unlabeled``: whole, in no rate, listed apart; without a command topic the
    twist is the keypoint's motion to the next tick, flagged as derived."""
    from reports.report import build_report

    bag = write_bag(tmp_path / "bag.bag", load_trial(sim_trials[0]), BagPlan("ros1", dropout=None))
    mapping = _write_mapping(tmp_path, sim_trials[0], action={})
    assert import_main([str(bag), "--config", str(mapping), "--out", str(tmp_path / "out"), "--quiet"]) == 0
    (path,) = (tmp_path / "out").glob("*.mcap")
    info = read_trial_info(path)
    assert info.status == "unlabeled" and info.trial["imported"]["action_source"] == "derived"
    a, b = load_trial(sim_trials[0]), load_trial(path)
    ia, ib = _matched(a, b)
    p = b.tool_in_world("p_peg_end")[:, :3, 3]
    R_world_nom = b.static("world", "nominal")[:3, :3]
    v_world = b.twist[:-1, :3] @ R_world_nom.T
    np.testing.assert_allclose(p[:-1] + v_world * 0.01, p[1:], atol=1e-9)
    build_report([tmp_path / "out"], tmp_path / "report", progress=False)
    md = (tmp_path / "report" / "report.md").read_text()
    assert "1 unlabeled" in md and "Unlabeled trials" in md
    from kpam2_data.lerobot_export import ExportError, export, trial_files

    with pytest.raises(ExportError, match="1 unlabeled"):  # never a demonstration
        export(trial_files([str(tmp_path / "out")]), tmp_path / "ds", "local/x", 50, progress=False)


def test_tool_keypoint_from_tf_and_robot_from_a_urdf_path(sim_trials, tmp_path):
    """A tool keypoint may be a /tf frame (here the hand as the bag's /tf gives it at 100 Hz) and the robot a
    URDF given by its path: the same poses as the original trial's."""
    from kpam2_data.robot import robot_urdf_path

    a = load_trial(sim_trials[0])
    bag = write_bag(tmp_path / "bag", a, BagPlan("mcap", dropout=None))
    raw = franka_mapping(a)
    raw["robot"] = {**{k: v for k, v in raw["robot"].items() if k != "model"}, "urdf": str(robot_urdf_path("panda"))}
    raw["tool"] = {"p_peg_end": {"tf": "panda_hand"}}
    raw["action"] = {"twist": {**raw["action"]["twist"], "point": "panda_hand"}}
    mapping = tmp_path / "tf.yaml"
    mapping.write_text(yaml.safe_dump(raw))
    assert import_main([str(bag), "--config", str(mapping), "--out", str(tmp_path / "out"), "--quiet"]) == 0
    b = load_trial(next((tmp_path / "out").glob("*.mcap")))
    ia, ib = _matched(a, b)
    np.testing.assert_allclose(b.tool_in_world("p_peg_end")[ib, :3, 3], a.T_world_hand[ia, :3, 3], atol=1e-4)
    np.testing.assert_allclose(b.T_world_hand[ib], a.T_world_hand[ia], atol=1e-4)  # FK of the URDF given by path
    assert b.info.trial["robot"]["urdf"].endswith("panda.urdf")


def test_episodes_split_by_topic_with_outcome_topic(sim_trials, tmp_path):
    """A String topic opens named episodes and an outcome topic labels each: two trial files from one bag."""
    from rosbags.rosbag2 import StoragePlugin, Writer

    from bag_helpers import typestore_for

    a = load_trial(sim_trials[0])
    bag = write_bag(tmp_path / "bag", a, BagPlan("sqlite3", dropout=None))
    # a second bag folder: the same messages plus the episode and outcome topics (rosbags' writer, appended)
    ts = typestore_for("sqlite3")
    from rosbags.highlevel import AnyReader

    both = tmp_path / "split"
    with AnyReader([bag]) as reader, Writer(both, version=9, storage_plugin=StoragePlugin.SQLITE3) as writer:
        conns = {c.topic: writer.add_connection(c.topic, c.msgtype, typestore=ts) for c in reader.connections}
        ep = writer.add_connection("/episode", "std_msgs/msg/String", typestore=ts)
        res = writer.add_connection("/outcome", "std_msgs/msg/String", typestore=ts)
        phase = writer.add_connection("/phase", "std_msgs/msg/String", typestore=ts)
        String = ts.types["std_msgs/msg/String"]
        events = [(T0_NS, ep, "approach"), (T0_NS + 2_000_000_000, res, "success"),
                  (T0_NS + 3_000_000_000, ep, "press"), (T0_NS + 5_500_000_000, res, "failure: timeout"),
                  (T0_NS + 5_600_000_000, ep, ""), (T0_NS, phase, "move"), (T0_NS + 1_000_000_000, phase, "touch")]
        pending = sorted([(ns, 1, conns[c.topic], raw) for c, ns, raw in reader.messages()] +
                         [(ns, 0, conn, ts.serialize_cdr(String(data=text), "std_msgs/msg/String"))
                          for ns, conn, text in events], key=lambda r: (r[0], r[1]))
        for ns, _, conn, raw in pending:
            writer.write(conn, ns, raw)
    mapping = _write_mapping(tmp_path, sim_trials[0], episodes={"split": {"topic": "/episode"}},
                             outcomes={"topic": "/outcome"}, phase_topic="/phase")
    assert import_main([str(both), "--config", str(mapping), "--out", str(tmp_path / "out"), "--quiet"]) == 0
    files = {p.name: read_trial_info(p) for p in (tmp_path / "out").glob("*.mcap")}
    assert sorted(files) == ["peg_hole_printed_kpam2_approach.mcap", "peg_hole_printed_kpam2_press.mcap"]
    first, second = files["peg_hole_printed_kpam2_approach.mcap"], files["peg_hole_printed_kpam2_press.mcap"]
    assert (first.status, second.status, second.outcome["reason"]) == ("success", "failed", "timeout")
    assert 2.9 < first.duration <= 3.0 and 2.5 < second.duration <= 2.6
    phases = load_trial(first.path).phases  # the phase topic's texts, where they changed
    assert [p for _, p, _ in phases] == ["move", "touch"] and phases[1][0] == pytest.approx(0.99)
    assert [p for _, p, _ in load_trial(second.path).phases] == ["touch"]


def _expect_refusal(args: list[str], out: Path, capsys, *words: str) -> None:
    assert import_main([*args, "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err, err
    for word in words:
        assert word in err, err
    left = [p.name for p in out.rglob("*")] if out.exists() else []
    assert not [n for n in left if n.endswith((".mcap", ".part"))], left


def test_bags_that_are_not_the_mappings(sim_trials, tmp_path, capsys):
    """Missing topic, unknown joint, stamps running backwards, a truncated file, a URDF that does not load, a
    bad mapping value: one line, exit 2, no trial file."""
    a = load_trial(sim_trials[0])
    good = write_bag(tmp_path / "good.bag", a, BagPlan("ros1", dropout=None, duration_s=2.0))
    out = tmp_path / "out"
    cases = [
        ({"wrench": {"source": "ft", "topic": "/ft_sensor/nope"}}, good, ("no topic /ft_sensor/nope", "wrench.topic")),
        ({"robot": {**franka_mapping(a)["robot"], "joints": [*a.joint_names, "panda_finger_joint1"]}}, good,
         ("no joint 'panda_finger_joint1'",)),
        ({"robot": {**{k: v for k, v in franka_mapping(a)["robot"].items() if k != "model"},
                    "urdf": str(tmp_path / "broken.urdf")}}, good, ("robot.urdf", "does not load")),
        ({"time": {"rate_hz": "fast"}}, good, ("time.rate_hz",)),
        ({"outcome": {"success": True}}, good, ("'outcome'", "unknown")),  # a typo of outcomes
    ]
    (tmp_path / "broken.urdf").write_text("<robot name='x'><link name='a'/><joint name='j' type='revolute'>")
    for k, (extra, bag, words) in enumerate(cases):
        mapping = _write_mapping(tmp_path, sim_trials[0], name=f"m{k}.yaml", **extra)
        _expect_refusal([str(bag), "--config", str(mapping)], out, capsys, *words)
    mapping = _write_mapping(tmp_path, sim_trials[0])
    backwards = write_bag(tmp_path / "backwards", a, BagPlan("mcap", dropout=None, backwards="/joint_states"))
    _expect_refusal([str(backwards), "--config", str(mapping)], out, capsys, "stamps run backwards", "/joint_states")
    for kind, name in (("ros1", "cut.bag"), ("mcap", "cut")):
        bag = write_bag(tmp_path / name, a, BagPlan(kind, dropout=None))
        data = next(bag.glob("*.mcap")) if bag.is_dir() else bag
        data.write_bytes(data.read_bytes()[: data.stat().st_size // 2])
        _expect_refusal([str(bag), "--config", str(mapping)], out, capsys, str(bag))
    _expect_refusal([str(tmp_path / "nothing.bag"), "--config", str(mapping)], out, capsys, "no such bag")


def test_resampler_hold_linear_and_staleness():
    """Linear between the samples around a tick, hold of the last one for commands, a gap where the samples are
    further apart than the staleness, ticks on whole multiples of the period."""
    streams = {"x": Stream("/x"), "cmd": Stream("/cmd", hold=True)}
    res = Resampler(streams, dt_ns=10, stale_ns=12, linear=True)
    ticks = []
    for ns in range(3, 100, 4):  # /x every 4 ns, value = ns; it drops out from 40 to 70
        if not 40 <= ns < 70:
            ticks += res.push("x", ns, np.array([float(ns)]))
        if ns % 20 == 3:
            ticks += res.push("cmd", ns - 3, np.array([float(ns - 3)]))
    ticks += res.flush()
    by_tick = {tk: v for tk, v in ticks}
    assert sorted(by_tick) == list(range(10, 100, 10))
    assert by_tick[10]["x"][0] == pytest.approx(10.0) and by_tick[30]["x"][0] == pytest.approx(30.0)
    assert by_tick[30]["cmd"][0] == 20.0  # held, never interpolated
    assert by_tick[40] is None and by_tick[50] is None and by_tick[60] is None  # 39 -> 71: 32 ns apart
    assert by_tick[80]["x"][0] == pytest.approx(80.0)


def readme_mappings() -> dict[str, dict]:
    """The example mappings of the README's "Importing robot logs", by robot model."""
    readme = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    section = readme.split("## Importing robot logs", 1)[1].split("\n## ", 1)[0]
    blocks = [yaml.safe_load(b) for b in re.findall(r"```yaml\n(.*?)```", section, flags=re.S)]
    return {b["robot"]["model"]: b for b in blocks}


def test_readme_mappings_are_valid(tmp_path):
    """Both README examples parse and their robots load, with every link they name."""
    from recorders.bag_import import Kinematics

    found = readme_mappings()
    assert sorted(found) == ["panda", "ur5"]
    for raw in found.values():
        m = parse_mapping(raw, tmp_path)
        Kinematics(m, task_spec(m.task))


def test_ur_log_imports_and_replays_from_its_own_urdf(tmp_path):
    """A UR5 log (ur_robot_driver topics, the driver's joint order, a tool F/T tared over its first 0.5 s, no
    command: the twist is derived): the tool keypoint is the URDF's tool0 through Pinocchio, the wrench is
    the sensor's moved to it, and the replay draws the UR5's own meshes and the frames under its tool0."""
    import pinocchio as pin

    from bag_helpers import UR5_JOINTS, write_ur_bag
    from kpam2_data.robot import robot_urdf_path
    from reports.replay import main as replay_main
    from rrd_helpers import rrd_chunks, verify

    bag = write_ur_bag(tmp_path / "ur_bag")
    mapping = tmp_path / "ur.yaml"
    mapping.write_text(yaml.safe_dump(readme_mappings()["ur5"]))  # the README's UR example, as it stands
    assert import_main([str(bag), "--config", str(mapping), "--out", str(tmp_path / "out"), "--quiet"]) == 0
    (path,) = (tmp_path / "out").glob("*.mcap")
    b = load_trial(path)
    assert b.info.status == "success" and b.hand_frame == "tool0" and b.joint_names == list(UR5_JOINTS)
    assert np.allclose(np.diff(b.t), 0.008) and np.isnan(b.tau_ext).all()  # 125 Hz; no joint torque sensor
    model = pin.buildModelFromUrdf(str(robot_urdf_path("ur5")))
    data = model.createData()
    k = len(b.t) // 3
    pin.framesForwardKinematics(model, data, b.q[k])  # the URDF's joint order is the mapping's here
    T_tip = data.oMf[model.getFrameId("tool0")].homogeneous @ se3.make_T(np.diag([1.0, -1.0, -1.0]), [0, 0, 0.12])
    np.testing.assert_allclose(b.tool_in_world("p_peg_end")[k], T_tip, atol=1e-9)
    # pressing 5 N along tool0's z: the tool keypoint (z flipped) feels -5 N along its own z, in nominal axes
    R_nom_tip = se3.T_inv(b.static("world", "nominal"))[:3, :3] @ b.tool_in_world("p_peg_end")[:, :3, :3]
    late = b.t > 1.6
    in_tip = np.einsum("nji,nj->ni", R_nom_tip[late], b.wrench_keypoint[late, :3])
    np.testing.assert_allclose(in_tip, np.tile([0, 0, -5.0], (late.sum(), 1)), atol=1e-6)
    assert np.abs(b.wrench_keypoint[b.t < 1.4]).max() < 1e-9  # tared over the first 0.5 s
    out = tmp_path / "ur.rrd"
    assert replay_main([str(path), "--out", str(out), "--quiet"]) == 0
    verify(out)
    rows = rrd_chunks(out)
    assert {"/world/robot/shoulder_link", "/world/robot/tool0", "/world/robot/tool0/p_peg_end",
            "/world/robot/wrist_3_link/collision/mesh0"} <= set(rows)


@pytest.mark.slow
def test_imported_episode_exports_and_trains_with_stock_lerobot(printed_successes, stock_lerobot_train, tmp_path):
    """A successful trial, published as a bag and imported, is a LeRobotDataset episode of the same length
    and layout as the original's, and LeRobot's own ``lerobot-train`` trains on it."""
    from kpam2_data.lerobot_export import main as export_main

    trial = printed_successes[0]
    bag = write_bag(tmp_path / "bag", load_trial(trial), BagPlan("mcap", dropout=None))
    mapping = _write_mapping(tmp_path, trial, outcomes={"csv": str(_outcomes_csv(tmp_path, [trial], ["bag"]))})
    assert import_main([str(bag), "--config", str(mapping), "--out", str(tmp_path / "imported"), "--quiet"]) == 0
    for name, runs in (("orig", trial), ("imported", tmp_path / "imported")):
        assert export_main([str(runs), "--task", "peg_hole", "--out", str(tmp_path / f"ds_{name}"), "--repo-id",
                            f"local/{name}", "--fps", "50", "--quiet"]) == 0
    info = {name: yaml.safe_load((tmp_path / f"ds_{name}" / "meta" / "info.json").read_text())
            for name in ("orig", "imported")}
    assert info["imported"]["total_episodes"] == 1
    assert abs(info["imported"]["total_frames"] - info["orig"]["total_frames"]) <= 1  # t = 0 one tick later at most
    assert info["imported"]["features"] == info["orig"]["features"]
    stock_lerobot_train("local/imported", tmp_path / "ds_imported", tmp_path / "train")


def test_log_times_and_csv_episodes(sim_trials, tmp_path):
    """``time.source: log`` samples on the bag's log times (here equal to the stamps: the same trial as with
    header stamps), and a CSV of time ranges cuts one bag into its episodes, outcomes by flag."""
    a = load_trial(sim_trials[0])
    bag = write_bag(tmp_path / "bag", a, BagPlan("mcap", dropout=None, jitter_s=0.0, latency_s=(0.0, 0.0)))
    ranges = tmp_path / "ranges.csv"
    ranges.write_text("bag,start_s,end_s,episode\nbag,0.0,2.0,first\nbag,3.0,5.0,second\nother,0.0,1.0,nope\n")
    trials = {}
    for source in ("header", "log"):
        mapping = _write_mapping(tmp_path, sim_trials[0], name=f"{source}.yaml",
                                 time={"source": source, "rate_hz": 100, "max_staleness_s": 0.02},
                                 episodes={"split": {"csv": str(ranges)}}, outcomes={"success": False, "reason": "timeout"})
        out = tmp_path / source
        assert import_main([str(bag), "--config", str(mapping), "--out", str(out), "--quiet"]) == 0
        trials[source] = {p.name: load_trial(p) for p in sorted(out.glob("*.mcap"))}
    assert sorted(trials["log"]) == ["peg_hole_printed_kpam2_first.mcap", "peg_hole_printed_kpam2_second.mcap"]
    for name, b in trials["log"].items():
        h = trials["header"][name]
        assert b.info.status == "failed" and b.info.outcome["reason"] == "timeout"
        assert 1.95 <= b.t[-1] <= 2.0 and len(b.t) == len(h.t)
        np.testing.assert_allclose(b.state, h.state, atol=1e-6)
        np.testing.assert_allclose(b.wrench_keypoint, h.wrench_keypoint, atol=1e-3)


def test_fast_decoders_agree_with_rosbags():
    """The JointState and Wrench/TwistStamped read straight off CDR are what rosbags deserializes, whatever the
    frame, the names and which arrays are empty."""
    from bag_helpers import typestore_for
    from recorders.bag_topics import joint_state_cdr, stamped6_cdr, vec6

    ts = typestore_for("mcap")
    T = ts.types
    rng = np.random.default_rng(0)
    for frame, names, sizes in (("", ["a", "bb", "joint_ccc"], (3, 3, 3)), ("base_link_x", ["j1"], (1, 0, 0)),
                                ("f", ["x", "yy"], (2, 2, 0)), ("", [], (0, 0, 0))):
        header = T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=1700000123, nanosec=456789),
                                          frame_id=frame)
        msg = T["sensor_msgs/msg/JointState"](header=header, name=names, position=rng.normal(size=sizes[0]),
                                              velocity=rng.normal(size=sizes[1]), effort=rng.normal(size=sizes[2]))
        raw = ts.serialize_cdr(msg, "sensor_msgs/msg/JointState")
        ours, theirs = joint_state_cdr(raw), ts.deserialize_cdr(raw, "sensor_msgs/msg/JointState")
        assert list(ours.name) == list(theirs.name)
        assert (ours.header.stamp.sec, ours.header.stamp.nanosec, ours.header.frame_id) == \
            (theirs.header.stamp.sec, theirs.header.stamp.nanosec, theirs.header.frame_id)
        for field in ("position", "velocity", "effort"):
            np.testing.assert_array_equal(getattr(ours, field), getattr(theirs, field))
        for msgtype, inner, a, b in (("geometry_msgs/msg/WrenchStamped", "wrench", "force", "torque"),
                                     ("geometry_msgs/msg/TwistStamped", "twist", "linear", "angular")):
            V = T["geometry_msgs/msg/Vector3"]
            kind = T[msgtype.replace("Stamped", "")]
            m6 = T[msgtype](header, kind(**{a: V(*rng.normal(size=3)), b: V(*rng.normal(size=3))}))
            raw = ts.serialize_cdr(m6, msgtype)
            np.testing.assert_array_equal(stamped6_cdr(raw).values, vec6(ts.deserialize_cdr(raw, msgtype), inner, a, b))
            assert stamped6_cdr(raw).header.frame_id == frame
