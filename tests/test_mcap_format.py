"""kpam2_data.mcap_format: real files in tmp_path, read back with rosbags AnyReader, the mcap reader
and our own readers; broken, truncated and unfinished files."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
from mcap.reader import make_reader
from rosbags.highlevel import AnyReader

from kpam2_data import mcap_format as mf
from kpam2_data import se3

JOINTS = [f"panda_joint{i}" for i in range(1, 8)]
TRIAL = {"trial_id": "peg-0007", "seed": 7, "task": {"name": "peg_in_hole", "clearance_m": 0.0005}, "tags": ["a", "b"]}
OUTCOME = {"success": True, "reason": "inserted", "insertion_depth": 0.021, "duration": 0.5, "detail": "ok"}
STATE_NAMES = ["p_peg_end.x", "p_peg_end.y", "p_peg_end.z", "fz"]
FRAMES = ["p_peg_end", "p_peg_end_perceived", "p_hole_top", "p_hole_top_perceived"]


def _pose(i: int, k: int) -> np.ndarray:
    rng = np.random.default_rng(1000 * k + i)
    return se3.make_T(se3.random_rotation_of_angle(rng, 0.1 + 0.3 * k), rng.normal(size=3) * 0.1)


def write_trial(path, n: int = 300, finish: bool = True, outcome: dict | None = None) -> mf.TrialWriter:
    """n steps at 1 kHz with a message on every topic each step (phase changes every 100 steps)."""
    w = mf.TrialWriter(path, TRIAL)
    w.tf(0.0, [("world", "nominal", np.eye(4)), ("panda_hand", "p_peg_end", _pose(0, 9))], topic="/tf_static")
    for i in range(n):
        t = i * 1e-3
        q = np.linspace(0.0, 1.0, 7) + 1e-3 * i
        w.joint_state(t, JOINTS, q, -q, 2 * q)
        w.external_torque(t, JOINTS, 0.5 * q)
        w.wrench("/wrist_wrench", t, "ft_sensor", [i, 1, 2, 3, 4, 5])
        w.wrench("/keypoint_wrench", t, "nominal", [0, i, 0, 0, 0, 1])
        w.wrench("/wrench_estimate", t, None, [0, 0, -i, 0, 0, 0])
        w.twist("/action/keypoint_twist", t, "nominal", [0, 0, -0.01, 0, 0, 0.001 * i])
        w.tf(t, [("world", c, _pose(i, k)) for k, c in enumerate(FRAMES)] + [("world", "nominal", np.eye(4))])
        w.keypoint_state(t, STATE_NAMES, [0.1, 0.2, 0.3, float(i)])
        w.phase(t, ["approach", "search", "insert"][min(i // 100, 2)], detail=f"step {i}")
    if finish:
        w.finish(dict(OUTCOME if outcome is None else outcome))
    return w


ALL_TOPICS_COUNT = {t: 300 for t in mf.TOPICS} | {"/agent/phase": 3, "/trial/outcome": 1, "/tf_static": 1}


@pytest.fixture(scope="module")
def trial_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("trial") / "trial.mcap"
    write_trial(path)
    return path


def test_finish_renames_part(trial_file):
    assert trial_file.exists()
    assert not trial_file.with_name(trial_file.name + ".part").exists()


def test_anyreader_reads_everything(trial_file):
    with AnyReader([trial_file]) as reader:
        conns = {c.topic: c for c in reader.connections}
        assert set(conns) == set(mf.TOPICS)
        for topic, (msgtype, _frame, _desc) in mf.TOPICS.items():
            assert conns[topic].msgtype == msgtype
            assert conns[topic].msgcount == ALL_TOPICS_COUNT[topic], topic

        seen = set()
        for conn, ts_ns, raw in reader.messages():
            if conn.topic in seen:
                continue
            msg = reader.deserialize(raw, conn.msgtype)
            if conn.topic == "/joint_states" and ts_ns == 5_000_000:
                seen.add(conn.topic)
                assert list(msg.name) == JOINTS
                np.testing.assert_allclose(msg.position, np.linspace(0.0, 1.0, 7) + 5e-3)
                np.testing.assert_allclose(msg.effort, 2 * msg.position)
                assert (msg.header.stamp.sec, msg.header.stamp.nanosec) == (0, 5_000_000)
            elif conn.topic == "/tf":
                seen.add(conn.topic)
                assert [x.child_frame_id for x in msg.transforms] == [*FRAMES, "nominal"]
                assert msg.transforms[0].header.frame_id == "world"
                tr = msg.transforms[2].transform
                T = se3.T_from_pos_quat(
                    np.array([tr.translation.x, tr.translation.y, tr.translation.z]),
                    np.array([tr.rotation.x, tr.rotation.y, tr.rotation.z, tr.rotation.w]),
                )
                np.testing.assert_allclose(T, _pose(0, 2), atol=1e-12)
            elif conn.topic == "/agent/state" and ts_ns == 42_000_000:
                seen.add(conn.topic)
                assert list(msg.names) == STATE_NAMES
                np.testing.assert_allclose(msg.values, [0.1, 0.2, 0.3, 42.0])
            elif conn.topic == "/wrench_estimate":
                seen.add(conn.topic)
                assert msg.header.frame_id == "world"  # None -> the topic's default frame
            elif conn.topic == "/trial/outcome":
                seen.add(conn.topic)
                assert ts_ns == 500_000_000
                assert (msg.success, msg.reason, msg.progress_name, msg.progress, msg.detail) == (
                    True, "inserted", "insertion_depth", 0.021, "ok")
        assert seen == {"/joint_states", "/tf", "/agent/state", "/wrench_estimate", "/trial/outcome"}


def test_mcap_reader_metadata_and_header(trial_file):
    with open(trial_file, "rb") as f:
        reader = make_reader(f)
        header = reader.get_header()
        assert header.profile == "ros2"
        assert header.library == mf.LIBRARY
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
        summary = reader.get_summary()
    assert set(meta) == {"kpam2.trial", "kpam2.outcome"}
    assert meta["kpam2.trial"]["schema_version"] == mf.SCHEMA_VERSION == "2"
    assert json.loads(meta["kpam2.trial"]["task"]) == TRIAL["task"]
    assert json.loads(meta["kpam2.outcome"]["success"]) is True
    assert {s.encoding for s in summary.schemas.values()} == {"ros2msg"}
    assert {c.message_encoding for c in summary.channels.values()} == {"cdr"}
    assert all(c.compression == "zstd" for c in summary.chunk_indexes)


def test_read_trial_info_complete(trial_file):
    info = mf.read_trial_info(trial_file)
    assert info.status == "success"
    assert info.trial == TRIAL
    assert info.outcome == OUTCOME
    assert info.duration == 0.5
    assert info.message_counts == ALL_TOPICS_COUNT
    assert info.schema_version == mf.SCHEMA_VERSION and info.complete_file


def test_read_messages(trial_file):
    msgs = list(mf.read_messages(trial_file))
    assert len(msgs) == sum(ALL_TOPICS_COUNT.values())
    times = [t for _, t, _ in msgs]
    assert times == sorted(times)
    phases = [(t, m.phase, m.detail) for topic, t, m in msgs if topic == "/agent/phase"]
    assert phases == [(0.0, "approach", "step 0"), (0.1, "search", "step 100"), (0.2, "insert", "step 200")]
    ext = [m for topic, _, m in mf.read_messages(trial_file, topics=["/joint_torque_external"])]
    assert len(ext) == 300 and len(ext[0].position) == 0 and len(ext[0].effort) == 7
    assert isinstance(ext[0], mf.typestore().types["sensor_msgs/msg/JointState"])


def test_failed_outcome(tmp_path):
    path = tmp_path / "f.mcap"
    write_trial(path, n=20, outcome=dict(OUTCOME, success=False, reason="timeout", duration=0.02))
    info = mf.read_trial_info(path)
    assert info.status == "failed" and info.outcome["reason"] == "timeout"


def test_close_without_finish_leaves_incomplete_part(tmp_path):
    path = tmp_path / "c.mcap"
    with mf.TrialWriter(path, TRIAL) as w:
        w.joint_state(0.0, JOINTS, np.zeros(7), np.zeros(7), np.zeros(7))
        w.phase(0.0, "approach")
    part = tmp_path / "c.mcap.part"
    assert not path.exists() and part.exists()
    info = mf.read_trial_info(part)
    assert info.status == "incomplete" and info.outcome is None
    assert info.trial == TRIAL
    assert info.message_counts["/joint_states"] == 1
    with pytest.raises(ValueError):
        w.joint_state(0.1, JOINTS, np.zeros(7), np.zeros(7), np.zeros(7))


def test_killed_writer(tmp_path):
    """A copy of the .part while the writer is still open is what a SIGKILL leaves (no footer)."""
    path = tmp_path / "k.mcap"
    w = write_trial(path, n=1500, finish=False)
    killed = tmp_path / "killed.mcap.part"
    shutil.copyfile(tmp_path / "k.mcap.part", killed)
    w.close()
    info = mf.read_trial_info(killed)
    assert info.status == "incomplete" and not info.complete_file
    assert info.trial == TRIAL
    assert 0 < info.message_counts["/joint_states"] < 1500


def test_truncated_file(tmp_path):
    full = tmp_path / "full.mcap"
    write_trial(full, n=1500, outcome=dict(OUTCOME, duration=1.5))
    data = full.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: int(len(data) * 0.6)])

    info = mf.read_trial_info(cut)
    assert info.status == "incomplete" and info.outcome is None
    assert info.trial == TRIAL
    counts = info.message_counts
    assert 0 < counts["/joint_states"] < 1500 and counts["/tf"] > 0
    assert 0 < info.duration < 1.5

    msgs = list(mf.read_messages(cut))  # no exception at the torn chunk
    assert len(msgs) == sum(counts.values())
    assert [m[0] for m in msgs[:2]] == ["/tf_static", "/joint_states"] and msgs[1][1] == 0.0
    js = [m for topic, _, m in mf.read_messages(cut, topics="/joint_states")]
    assert len(js) == counts["/joint_states"]
    np.testing.assert_allclose(js[-1].position, np.linspace(0.0, 1.0, 7) + 1e-3 * (len(js) - 1))


@pytest.mark.parametrize(
    "content",
    [b"", np.random.default_rng(0).bytes(5000), b"time,fx\n0.0,1.0\n" * 50, b"\x89MCAP0\r\n" + b"\xff" * 100],
    ids=["empty", "garbage", "text", "magic-then-garbage"],
)
def test_bad_files_raise_trial_file_error(tmp_path, content):
    path = tmp_path / "bad.mcap"
    path.write_bytes(content)
    with pytest.raises(mf.TrialFileError) as err:
        mf.read_trial_info(path)
    assert str(path) in str(err.value) and "\n" not in str(err.value)
    with pytest.raises(mf.TrialFileError):
        list(mf.read_messages(path))


def test_missing_file(tmp_path):
    with pytest.raises(mf.TrialFileError, match="no such file"):
        mf.read_trial_info(tmp_path / "nope.mcap")


def test_deterministic_bytes(tmp_path):
    a, b = tmp_path / "a.mcap", tmp_path / "b.mcap"
    write_trial(a, n=200)
    write_trial(b, n=200)
    assert a.read_bytes() == b.read_bytes()


def test_the_writers_message_path_gives_the_mcap_librarys_bytes(tmp_path, monkeypatch):
    """``TrialWriter`` writes its messages past ``mcap.Writer.add_message`` (``_ChunkedMessages``): over several
    chunks and a message logged before the one written ahead of it, the file is the library's byte for byte."""
    from kpam2_data import mcap_writer

    def trial(path):
        w = write_trial(path, n=400, finish=False)
        w.wrench("/wrist_wrench", 0.0002, "ft_sensor", [9, 9, 9, 0, 0, 0])  # earlier than the last ones
        w.finish(dict(OUTCOME))

    trial(tmp_path / "fast.mcap")

    class LibraryMessages:
        def __init__(self, writer, chunk_size):
            self.writer = writer

        def add(self, cid, seq, log_ns, data):
            self.writer.add_message(channel_id=cid, log_time=log_ns, data=data, publish_time=log_ns, sequence=seq)

    monkeypatch.setattr(mcap_writer, "_ChunkedMessages", LibraryMessages)
    trial(tmp_path / "library.mcap")
    fast, library = (tmp_path / "fast.mcap").read_bytes(), (tmp_path / "library.mcap").read_bytes()
    assert len(fast) > 2 * mcap_writer.CHUNK_SIZE // 8  # several chunks (compressed)
    assert fast == library
    with open(tmp_path / "fast.mcap", "rb") as f:
        assert make_reader(f).get_summary().statistics.chunk_count >= 2


def test_bad_arguments(tmp_path):
    w = mf.TrialWriter(tmp_path / "x.mcap", {})
    with pytest.raises(ValueError):
        w.wrench("/action/keypoint_twist", 0.0, "nominal", np.zeros(6))
    with pytest.raises(ValueError):
        w.twist("/action/keypoint_twist", 0.0, "nominal", np.zeros(5))
    with pytest.raises(ValueError):
        w.joint_state(-1.0, JOINTS, np.zeros(7), np.zeros(7), np.zeros(7))
    with pytest.raises(ValueError):
        w.finish({"success": True})
    w.close()


def _write_with_prelude(path, finish: bool = True) -> mf.TrialWriter:
    """A file that starts 1.5 s before t = 0 (a pick's samples), then 1500 ticks from t = 0."""
    w = mf.TrialWriter(path, TRIAL, ("/pick/joint_states",), t_start=-1.5)
    w.tf(-1.5, [("world", "nominal", np.eye(4))], topic="/tf_static")
    for i in range(150):
        w.joint_state(-1.5 + 0.01 * i, JOINTS, np.full(7, i), [], [], topic="/pick/joint_states")
    for i in range(1500):
        w.joint_state(i * 1e-3, JOINTS, np.full(7, i), np.zeros(7), np.zeros(7))
    if finish:
        w.finish(dict(OUTCOME, duration=1.5))
    return w


def test_a_file_with_times_before_zero_shifts_its_log_times_and_readers_shift_them_back(tmp_path):
    path = tmp_path / "pick.mcap"
    _write_with_prelude(path)
    info = mf.read_trial_info(path)
    assert info.trial == {**TRIAL, "log_time_origin_ns": 1_500_000_000} and info.duration == 1.5
    # On disk: log times from 0 (MCAP's are unsigned), header stamps on the trial clock, negative before t = 0.
    with open(path, "rb") as f:
        first = next(iter(make_reader(f).iter_messages(log_time_order=True)))[2]
    assert first.log_time == 0
    with AnyReader([path]) as reader:
        stamps = [reader.deserialize(raw, c.msgtype).header.stamp
                  for c, _, raw in reader.messages(connections=[c for c in reader.connections if c.topic == "/pick/joint_states"])]
    assert (stamps[0].sec, stamps[0].nanosec) == (-2, 500_000_000)  # -1.5 s
    # Ours give the trial clock back, sorted, from the summary and from a file without one.
    ts = [(topic, t) for topic, t, _ in mf.read_messages(path, topics=("/pick/joint_states", "/joint_states"))]
    assert ts[0] == ("/pick/joint_states", -1.5) and ts[150] == ("/joint_states", 0.0)
    assert [t for topic, t, _ in mf.read_messages(path, topics="/trial/outcome")] == [1.5]
    raw = mf.read_raw_messages(path, ["/joint_states"])
    assert next(raw)[1] == 0
    killed = tmp_path / "killed.mcap.part"
    w = _write_with_prelude(tmp_path / "k.mcap", finish=False)
    shutil.copyfile(tmp_path / "k.mcap.part", killed)
    w.close()
    streamed = [(topic, t) for topic, t, _ in mf.read_messages(killed)]
    assert streamed[0] == ("/tf_static", -1.5) and ("/joint_states", 0.0) in streamed
    assert 0.0 < mf.read_trial_info(killed).duration < 1.5
    from kpam2_data.recover import recover_trial
    recovered = recover_trial(killed, tmp_path / "r.mcap")
    assert 0.0 < recovered.last_time < 1.5
    assert [(topic, t) for topic, t, _ in mf.read_messages(tmp_path / "r.mcap")][:2] == streamed[:2]
    # Times before t_start are refused, as negative ones are in a file without a prelude.
    w = mf.TrialWriter(tmp_path / "y.mcap", {}, t_start=-1.0)
    with pytest.raises(ValueError):
        w.joint_state(-1.1, JOINTS, np.zeros(7), [], [])
    w.close()


# -- the per-tick CDR encoders against rosbags' serializer -----------------------------------------------

from hypothesis import given, settings, strategies as st  # noqa: E402

from kpam2_data import cdr  # noqa: E402
from kpam2_data.mcap_schema import _serializer, typestore  # noqa: E402

_names = st.lists(st.text(min_size=0, max_size=9), max_size=8)
_frame = st.text(max_size=13)
_ns_st = st.integers(min_value=0, max_value=2**31 * 10**9 - 1)
_f = st.floats(allow_nan=False, width=64)


def _rosbags(msgtype: str, **fields) -> bytes:
    return bytes(_serializer(msgtype)(typestore().types[msgtype](**fields)))


def _header(ns: int, frame_id: str):
    types = typestore().types
    return types["std_msgs/msg/Header"](stamp=types["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9),
                                         frame_id=frame_id)


@settings(max_examples=60, deadline=None)
@given(ns=_ns_st, frame=_frame, v=st.lists(_f, min_size=6, max_size=6))
def test_stamped_wrench_and_twist_bytes_are_rosbags(ns, frame, v):
    V = typestore().types["geometry_msgs/msg/Vector3"]
    a, b = V(x=v[0], y=v[1], z=v[2]), V(x=v[3], y=v[4], z=v[5])
    Wrench, Twist = typestore().types["geometry_msgs/msg/Wrench"], typestore().types["geometry_msgs/msg/Twist"]
    assert cdr.stamped_vec6(ns, frame, v) == _rosbags(mf.WRENCH_STAMPED, header=_header(ns, frame),
                                                      wrench=Wrench(force=a, torque=b))
    assert cdr.stamped_vec6(ns, frame, v) == _rosbags(mf.TWIST_STAMPED, header=_header(ns, frame),
                                                      twist=Twist(linear=a, angular=b))


@settings(max_examples=60, deadline=None)
@given(ns=_ns_st, names=_names, data=st.data())
def test_joint_state_and_keypoint_state_bytes_are_rosbags(ns, names, data):
    arrays = [np.array(data.draw(st.lists(_f, max_size=8)), dtype=np.float64) for _ in range(3)]
    assert cdr.joint_state(ns, names, *arrays) == _rosbags(mf.JOINT_STATE, header=_header(ns, ""), name=names,
                                                           position=arrays[0], velocity=arrays[1], effort=arrays[2])
    assert cdr.keypoint_state(ns, names, arrays[0]) == _rosbags(mf.KEYPOINT_STATE, header=_header(ns, ""),
                                                                names=names, values=arrays[0])


@settings(max_examples=60, deadline=None)
@given(ns=_ns_st, frames=st.lists(st.tuples(_frame, _frame, st.lists(_f, min_size=7, max_size=7)), max_size=4))
def test_tf_message_bytes_are_rosbags(ns, frames):
    types = typestore().types
    V, Q = types["geometry_msgs/msg/Vector3"], types["geometry_msgs/msg/Quaternion"]
    stamped = [types["geometry_msgs/msg/TransformStamped"](
        header=_header(ns, parent), child_frame_id=child,
        transform=types["geometry_msgs/msg/Transform"](translation=V(x=p[0], y=p[1], z=p[2]),
                                                       rotation=Q(x=p[3], y=p[4], z=p[5], w=p[6])))
        for parent, child, p in frames]
    poses = [(parent, child, np.array(p)) for parent, child, p in frames]
    assert cdr.tf_message(ns, poses) == _rosbags(mf.TF_MESSAGE, transforms=stamped)
