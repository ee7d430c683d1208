"""Damaged trial files never crash a verb: a corpus made from a real recorded trial.

The corpus: the file cut at the start of, and inside, the first record of every MCAP record kind it holds
(header, schema, channel, chunk, message index, metadata, the summary's records, footer) and at random
offsets; bits flipped inside each record kind; a chunk whose stored CRC no longer matches its data; a
file of zero bytes, one of random bytes, one of text; a valid MCAP written by another program (no kpam2
metadata); a ROS 2 bag folder. Every verb that reads trial files answers each with a result that names
the file and a reason, or one line on stderr and exit code 2: never a traceback (a call that raises fails
the test with it), never a hang (each call runs under an alarm), and no data from a chunk whose CRC
fails counts as good.
"""

from __future__ import annotations

import contextlib
import functools
import signal
import struct
from pathlib import Path

import numpy as np
import pytest

from kpam2_data.mcap_format import TrialFileError, read_messages, read_trial_info

pytestmark = pytest.mark.slow

CALL_TIMEOUT_S = 120
OPCODES = {0x01: "header", 0x02: "footer", 0x03: "schema", 0x04: "channel", 0x05: "message", 0x06: "chunk",
           0x07: "message_index", 0x08: "chunk_index", 0x0B: "statistics", 0x0C: "metadata",
           0x0D: "metadata_index", 0x0E: "summary_offset", 0x0F: "data_end"}
MAGIC_LEN = 8


def mcap_records(data: bytes) -> list[tuple[str, int, int]]:
    """(kind, start, end) of each top-level record: opcode (1 byte), content length (uint64 LE), content."""
    out, pos = [], MAGIC_LEN
    while pos + 9 <= len(data) - MAGIC_LEN:
        opcode = data[pos]
        (length,) = struct.unpack_from("<Q", data, pos + 1)
        end = pos + 9 + length
        if end > len(data):
            break
        out.append((OPCODES.get(opcode, f"op{opcode:#x}"), pos, end))
        pos = end
    return out


def _flip(data: bytes, bits: list[int]) -> bytes:
    b = bytearray(data)
    for bit in bits:
        b[bit // 8] ^= 1 << (bit % 8)
    return bytes(b)


def _foreign_mcap(path: Path) -> None:
    """A valid MCAP from another program: one JSON channel, one message, no kpam2 metadata."""
    from mcap.writer import Writer

    with open(path, "wb") as f:
        w = Writer(f)
        w.start(profile="", library="another-program")
        schema = w.register_schema(name="Note", encoding="jsonschema", data=b'{"type": "object"}')
        channel = w.register_channel(topic="/note", message_encoding="json", schema_id=schema)
        w.add_message(channel, log_time=1, publish_time=1, data=b'{"text": "hello"}')
        w.finish()


def _ros2_bag(folder: Path) -> None:
    """A ROS 2 bag folder (rosbags' writer, MCAP storage) with one std_msgs/String message."""
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_HUMBLE)
    String = ts.types["std_msgs/msg/String"]
    with Writer(folder, version=8, storage_plugin=StoragePlugin.MCAP) as w:
        conn = w.add_connection("/chatter", String.__msgtype__, typestore=ts)
        w.write(conn, 1, ts.serialize_cdr(String(data="hi"), String.__msgtype__))


def make_corpus(source: Path, folder: Path) -> dict[str, Path]:
    """Name -> damaged copy of ``source`` (or a foreign file), written into ``folder``."""
    data = source.read_bytes()
    records = mcap_records(data)
    rng = np.random.default_rng(12)
    corpus: dict[str, bytes] = {}
    first = {}
    for kind, start, end in records:
        first.setdefault(kind, (start, end))
    for kind, (start, end) in first.items():
        corpus[f"cut_before_{kind}"] = data[:start]
        corpus[f"cut_inside_{kind}"] = data[:(start + end) // 2]
        corpus[f"flip1_{kind}"] = _flip(data, [8 * ((start + end) // 2) + 3])
        n = int(rng.integers(2, 33))
        corpus[f"flip{n}_{kind}"] = _flip(data, list(rng.integers(8 * start, 8 * end, size=n)))
    corpus["cut_before_footer_magic"] = data[:-MAGIC_LEN]
    for k, cut in enumerate(sorted(rng.integers(MAGIC_LEN, len(data), size=10))):
        corpus[f"cut_random_{k}"] = data[:int(cut)]
    # A chunk whose data still decompress but whose stored CRC (of the uncompressed records) is wrong:
    # after start time, end time and uncompressed size (3 x uint64) comes the uint32 CRC.
    start, _ = first["chunk"]
    corpus["chunk_crc_mismatch"] = _flip(data, [8 * (start + 9 + 24)])
    corpus["empty"] = b""
    corpus["random_bytes"] = rng.integers(0, 256, size=4096, dtype=np.uint8).tobytes()
    corpus["text"] = b"this is not a trial file\n" * 20
    paths = {}
    for name, blob in corpus.items():
        path = folder / f"{name}.mcap"
        path.write_bytes(blob)
        paths[name] = path
    paths["half_written_part"] = folder / "half_written.mcap.part"
    paths["half_written_part"].write_bytes(data[: len(data) // 2])
    paths["foreign_mcap"] = folder / "foreign.mcap"
    _foreign_mcap(paths["foreign_mcap"])
    paths["ros2_bag"] = folder / "ros2_bag"
    _ros2_bag(paths["ros2_bag"])
    return paths


@contextlib.contextmanager
def bounded(what: str):
    def timeout(signum, frame):
        raise AssertionError(f"{what}: no answer within {CALL_TIMEOUT_S} s")

    old = signal.signal(signal.SIGALRM, timeout)
    signal.alarm(CALL_TIMEOUT_S)
    try:
        yield
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)


def call(main, argv: list[str], capsys, what: str) -> tuple[int, str, str]:
    """Run a verb in-process; an exception escaping it fails the test with its traceback."""
    capsys.readouterr()
    with bounded(what):
        try:
            code = main(argv)
        except SystemExit as err:  # argparse
            code = err.code
    out, err = capsys.readouterr()
    return code, out, err


def one_line_exit_2(code: int, err: str, what: str) -> None:
    assert code == 2, f"{what}: exit {code}"
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1, f"{what}: stderr should be one line, got: {err!r}"


@pytest.fixture(scope="module")
def source(tmp_path_factory, record_first) -> Path:
    """A real successful trial: its chunks hold messages of every topic."""
    out = tmp_path_factory.mktemp("source")
    return record_first(out, "success", ["--category", "printed", "--agent", "kpam2", "--split", "train",
                                         "--time-limit", "40"])


@pytest.fixture(scope="module")
def corpus(source, tmp_path_factory) -> dict[str, Path]:
    return make_corpus(source, tmp_path_factory.mktemp("corpus"))


def test_the_corpus_cuts_and_flips_every_record_kind(source, corpus):
    kinds = {kind for kind, _, _ in mcap_records(source.read_bytes())}
    assert {"header", "schema", "channel", "chunk", "message_index", "metadata", "statistics", "chunk_index",
            "summary_offset", "footer", "data_end"} <= kinds
    for kind in kinds:
        assert f"cut_before_{kind}" in corpus and f"flip1_{kind}" in corpus


def test_a_chunk_whose_crc_fails_is_never_read_as_good(corpus):
    path = corpus["chunk_crc_mismatch"]
    with pytest.raises(TrialFileError, match="(?i)crc"):
        for _ in read_messages(path):
            pass


@functools.cache  # the corpus never changes; the replay and export tests ask about the same files
def _damaged(path: Path) -> bool:
    """Whether a file cannot be read whole: ``load_trial`` (every message decoded, the ticks checked) raises."""
    from kpam2_data.trial_arrays import load_trial

    try:
        load_trial(path)
    except TrialFileError:
        return True
    return False


def test_replay_answers_every_damaged_file(corpus, tmp_path, capsys):
    from reports.replay import main

    counts = {"replayed": 0, "exit 2": 0}
    for name, path in corpus.items():
        code, out, err = call(main, [str(path), "--out", str(tmp_path / f"{name}.rrd"), "--quiet", "--fps", "2"],
                              capsys, f"kpam2-replay {name}")
        if code == 0:
            counts["replayed"] += 1
            assert not _damaged(path), f"kpam2-replay {name}: replayed a file whose messages cannot all be read"
        else:
            one_line_exit_2(code, err, f"kpam2-replay {name}")
            counts["exit 2"] += 1
    print(f"kpam2-replay over {len(corpus)} files: {counts}")


def test_recover_answers_every_damaged_file(corpus, tmp_path, capsys):
    from kpam2_data.recover import main

    counts = {"recovered": 0, "exit 2": 0}
    for name, path in corpus.items():
        code, out, err = call(main, [str(path), "-o", str(tmp_path / f"{name}.recovered.mcap")], capsys,
                              f"kpam2-recover {name}")
        if code == 0:
            counts["recovered"] += 1
            recovered = tmp_path / f"{name}.recovered.mcap"
            try:  # a complete MCAP whose every kept message reads (it may hold none: cut before the first chunk)
                assert read_trial_info(recovered).complete_file
                for _ in read_messages(recovered):
                    pass
            except TrialFileError as err:
                raise AssertionError(f"kpam2-recover {name}: wrote a file that does not read back: {err}") from None
        else:
            one_line_exit_2(code, err, f"kpam2-recover {name}")
            counts["exit 2"] += 1
    print(f"kpam2-recover over {len(corpus)} files: {counts}")


def test_report_lists_every_damaged_file(corpus, tmp_path, capsys):
    from reports.cli import main

    folder = next(iter(corpus.values())).parent
    code, out, err = call(main, [str(folder), "--out", str(tmp_path / "report"), "--quiet"], capsys, "kpam2-report")
    assert code == 0, err
    report = (tmp_path / "report" / "report.md").read_text()
    for name, path in corpus.items():
        if path.is_dir():
            continue
        try:
            info = read_trial_info(path)
        except TrialFileError:
            assert path.name in report, f"kpam2-report does not name the unreadable {path.name}"
            continue
        assert info.status in ("success", "failed", "incomplete")


def test_export_skips_every_damaged_file(source, corpus, tmp_path, capsys):
    """Of the source, one whole copy and every copy whose metadata says success but whose messages do not all
    read, only the first two become episodes; the others are named as not exported."""
    import shutil

    from kpam2_data.lerobot_export import main

    def looks_successful(path: Path) -> bool:
        try:
            return read_trial_info(path).status == "success"
        except TrialFileError:
            return False

    folder = tmp_path / "runs"
    folder.mkdir()
    shutil.copy(source, folder / source.name)
    shutil.copy(corpus["cut_before_footer_magic"], folder)  # every message and the outcome are there
    damaged = [p for p in corpus.values() if p.is_file() and looks_successful(p) and _damaged(p)]
    assert len(damaged) >= 3  # at least the chunk's CRC, its flipped bits, a flipped channel
    for path in damaged:
        shutil.copy(path, folder)
    code, out, err = call(main, [str(folder), "--out", str(tmp_path / "dataset"), "--repo-id", "local/damaged",
                                 "--quiet"], capsys, "kpam2-export")
    assert code == 0, err
    assert "2 episode(s)" in out, out
    for path in damaged:
        assert f"{path.name}:" in out, f"kpam2-export does not name the damaged {path.name}: {out}"


def test_record_resumes_over_damaged_files(corpus, tmp_path, capsys):
    """A damaged .part of a trial to run is redone; a damaged finished file beside it is kept (its outcome
    record is intact) and the folder's table is still printed."""
    from recorders.cli import main

    out = tmp_path / "runs"
    out.mkdir()
    args = ["--category", "printed", "--agent", "open_loop", "--trials", "2", "--seed", "5", "--time-limit", "0.3",
            "--quiet", "--out", str(out)]
    code, _, err = call(main, args, capsys, "kpam2-record (first)")
    assert code == 0, err
    finished = sorted(out.glob("*.mcap"))
    assert len(finished) == 2
    # trial 0 finished but damaged; trial 1 killed half-way with a damaged .part
    finished[0].write_bytes(corpus["flip1_chunk"].read_bytes())
    finished[1].rename(Path(str(finished[1]) + ".part"))
    Path(str(finished[1]) + ".part").write_bytes(corpus["cut_inside_chunk"].read_bytes())
    code, stdout, err = call(main, args, capsys, "kpam2-record (resume)")
    assert code == 0, err
    assert "1 trial(s) run" in stdout and "1 already recorded" in stdout, stdout
    assert finished[1].exists() and read_trial_info(finished[1]).status in ("success", "failed")
