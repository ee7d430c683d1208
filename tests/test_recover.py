"""kpam2-recover: a real trial cut short in its data section (what a killed recorder leaves: no footer,
an open chunk lost) becomes a complete MCAP with exactly the messages of its closed chunks."""

from __future__ import annotations

from pathlib import Path

import pytest
from mcap.reader import make_reader
from mcap.records import Channel, Message
from mcap.stream_reader import StreamReader
from mcap.writer import Writer
from rosbags.highlevel import AnyReader

from kpam2_data.mcap_format import TrialFileError, read_trial_info
from kpam2_data.recover import RECOVERED_METADATA, default_output, main, recover_trial
from kpam2_data.trial_arrays import load_trial


@pytest.fixture(scope="module")
def trial_file(tmp_path_factory, record_first) -> Path:
    """A real successful trial (20-40 s: several 256 KiB chunks)."""
    out = tmp_path_factory.mktemp("runs")
    return record_first(out, "success", ["--category", "printed", "--agent", "kpam2", "--split", "train",
                                         "--time-limit", "40"])


def cut_copy(trial: Path, folder: Path, fraction: float) -> Path:
    data = trial.read_bytes()
    cut = folder / (trial.name + ".part")
    cut.write_bytes(data[: int(len(data) * fraction)])
    return cut


def stream_messages(path: Path) -> list[tuple]:
    """(topic, log_time, publish_time, sequence, data) in file order, as the non-seeking reader yields them."""
    topics: dict[int, str] = {}
    out = []
    with open(path, "rb") as f:
        try:
            for rec in StreamReader(f).records:
                if isinstance(rec, Channel):
                    topics[rec.id] = rec.topic
                elif isinstance(rec, Message):
                    out.append((topics[rec.channel_id], rec.log_time, rec.publish_time, rec.sequence, bytes(rec.data)))
        except Exception:  # noqa: BLE001 - the torn end of a cut file
            pass
    return out


@pytest.mark.slow
def test_recovery_keeps_every_closed_chunk_message(trial_file, tmp_path):
    cut = cut_copy(trial_file, tmp_path, 0.6)
    before = cut.read_bytes()
    r = recover_trial(cut)
    assert cut.read_bytes() == before  # the source is never touched
    assert r.output == tmp_path / trial_file.name.replace(".mcap", ".recovered.mcap") == default_output(cut)

    damaged = stream_messages(cut)
    original = stream_messages(trial_file)
    with open(r.output, "rb") as f:  # the seeking reader: footer, summary and indexes are there
        reader = make_reader(f)
        recovered = [(ch.topic, m.log_time, m.publish_time, m.sequence, bytes(m.data))
                     for _, ch, m in reader.iter_messages(log_time_order=False)]
        summary = reader.get_summary()
    assert 0 < len(recovered) == r.messages < len(original)
    assert recovered == damaged == original[: len(recovered)]
    assert summary.statistics.message_count == len(recovered)
    assert {ch.topic for ch in summary.channels.values()} >= {"/joint_states", "/tf", "/trial/outcome"}

    info = read_trial_info(r.output)
    assert info.status == "incomplete" and info.complete_file and info.outcome is None
    assert info.trial == read_trial_info(trial_file).trial
    assert info.duration == pytest.approx(r.last_time) and r.last_time < read_trial_info(trial_file).duration
    with AnyReader([r.output]) as bag:
        assert bag.message_count == len(recovered)
    assert len(load_trial(r.output)) == len(load_trial(cut))


@pytest.mark.slow
def test_recovered_record_says_what_was_kept(trial_file, tmp_path):
    r = recover_trial(cut_copy(trial_file, tmp_path, 0.5), tmp_path / "kept.mcap")
    with open(r.output, "rb") as f:
        meta = {m.name: m.metadata for m in make_reader(f).iter_metadata()}
    assert set(meta) == {"kpam2.trial", RECOVERED_METADATA}  # no kpam2.outcome: the source had none
    rec = meta[RECOVERED_METADATA]
    assert rec["source"] == f'"{trial_file.name}.part"' and int(rec["messages"]) == r.messages
    assert rec["had_outcome"] == "false"


@pytest.mark.slow
def test_cli(trial_file, tmp_path, capsys):
    cut = cut_copy(trial_file, tmp_path, 0.7)
    assert main([str(cut), "--out", str(tmp_path / "a.mcap")]) == 0
    out = capsys.readouterr().out
    assert "kept" in out and "/joint_states:" in out and "status incomplete" in out
    # a complete file has nothing to recover; a missing or garbage one is one line and exit 2
    assert main([str(tmp_path / "a.mcap")]) == 2
    assert main([str(tmp_path / "missing.mcap")]) == 2
    (tmp_path / "junk.mcap").write_bytes(b"junk" * 100)
    assert main([str(tmp_path / "junk.mcap")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 3 and all(line.startswith("kpam2-recover: ") for line in err)
    assert "nothing to recover" in err[0] and "no such file" in err[1] and "not an MCAP" in err[2]
    # the output is never the source unless asked
    with pytest.raises(TrialFileError, match="--in-place"):
        recover_trial(cut, cut)
    assert main([str(cut), "--in-place"]) == 0
    assert read_trial_info(cut).complete_file and read_trial_info(cut).status == "incomplete"


def test_file_cut_before_the_trial_metadata(tmp_path):
    with open(tmp_path / "x.mcap.part", "wb") as f:  # a writer killed right after its header
        Writer(f).start(profile="ros2", library="test")
    with pytest.raises(TrialFileError, match="kpam2.trial"):
        recover_trial(tmp_path / "x.mcap.part")
    assert not (tmp_path / "x.recovered.mcap").exists() and not (tmp_path / "x.recovered.mcap.tmp").exists()
