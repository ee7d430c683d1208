"""Reading kpam2 trial files (``kpam2_data.mcap_format`` documents the format): the trial's metadata and
outcome (``read_trial_info``), its messages (``read_messages``, ``read_raw_messages``) and file discovery."""

from __future__ import annotations

import json
import os
import struct
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import zstandard
from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.records import Channel, Header, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from kpam2_data.mcap_schema import (_MAGIC, _NUMBER, _OUTCOME_FIELD_TYPES, KNOWN_SCHEMA_VERSIONS, OUTCOME_METADATA, TOPICS,
                                    TRIAL_METADATA, UNLABELED, TrialFileError, _check_fields, _decode_metadata, _msgdef_text,
                                    typestore)


@dataclass
class TrialInfo:
    path: Path
    trial: dict
    outcome: dict | None
    status: str  # "success" | "failed" | "incomplete" | "unlabeled" (a whole imported trial with no outcome known)
    message_counts: dict[str, int]
    duration: float | None  # outcome duration, else time of the last message, else None (s)
    schema_version: str | None = None
    complete_file: bool = True  # False: no MCAP summary (killed writer), read by streaming
    warnings: list[str] = field(default_factory=list)


#: a finished trial file, and one still being written (or left by a killed writer).
TRIAL_SUFFIXES = (".mcap", ".mcap.part")


def trial_stem(name: str) -> str:
    """A trial file's name without ``.mcap.part`` or ``.mcap`` (other names unchanged)."""
    for suffix in (".mcap.part", ".mcap"):
        if name.endswith(suffix):
            return name[: -len(suffix)]
    return name


def find_trial_files(roots: Iterable[str | os.PathLike], suffixes: tuple[str, ...] = TRIAL_SUFFIXES) -> list[Path]:
    """Trial files under the given folders, searched recursively (a file given directly counts too):
    root by root in the order given, sorted within each, every file once."""
    found: dict[Path, None] = {}
    for root in map(Path, roots):
        if root.is_file():
            found.setdefault(root)
            continue
        below = [Path(d) / f for d, _dirs, files in os.walk(root) for f in files if f.endswith(suffixes)]
        for path in sorted(below):
            found.setdefault(path)
    return list(found)


def _open_checked(path: str | os.PathLike) -> tuple[Path, Any, int]:
    """Open a file that starts with the MCAP magic, or raise TrialFileError."""
    p = Path(path)
    try:
        f = open(p, "rb")  # noqa: SIM115
    except FileNotFoundError:
        raise TrialFileError(f"{p}: no such file") from None
    except OSError as err:
        raise TrialFileError(f"{p}: cannot open: {err.strerror or err}") from None
    try:
        size = os.fstat(f.fileno()).st_size
        if size == 0:
            raise TrialFileError(f"{p}: empty file (0 bytes), not an MCAP file")
        head = f.read(len(_MAGIC))
        if head != _MAGIC:
            raise TrialFileError(f"{p}: not an MCAP file (bad magic bytes)")
        f.seek(0)
    except BaseException:
        f.close()
        raise
    return p, f, size


#: what the mcap reader raises on damaged bytes: its own errors, a failed chunk CRC (a ValueError), a torn
#: record, a length field flipped past any index (OverflowError), a chunk zstd cannot decompress.
CORRUPT_DATA_ERRORS = (McapError, struct.error, ValueError, OSError, EOFError, OverflowError, IndexError, KeyError,
                       zstandard.ZstdError)


def _summary_or_none(f, size: int):
    """The summary of a complete MCAP file, or None where the file has no (readable) footer."""
    if size < 2 * len(_MAGIC) + 30:
        return None
    f.seek(size - len(_MAGIC))
    if f.read(len(_MAGIC)) != _MAGIC:
        return None
    f.seek(0)
    try:
        reader = make_reader(f, validate_crcs=True)
        summary = reader.get_summary()
    except CORRUPT_DATA_ERRORS:
        return None
    if summary is None:
        return None
    return reader, summary


def _stream_records(f, size: int) -> Iterator[object]:
    """Records of the file in order, stopping quietly at the first unreadable byte (truncation)."""
    f.seek(0)
    records = StreamReader(f, validate_crcs=True, record_size_limit=max(size, 1)).records
    while True:
        try:
            record = next(records)
        except StopIteration:
            return
        except Exception:  # noqa: BLE001 - truncated or torn record: the end of what can be recovered
            return
        yield record


def progress_key(trial: dict) -> str:
    """The outcome key of the progress metric of a trial's task (``insertion_depth`` for files without a
    known task: the files of before the task layer)."""
    from kpam2_data.tasks import TaskError, task_spec

    try:
        return task_spec(str(trial.get("task", "peg_hole"))).progress
    except TaskError:
        return "insertion_depth"


def read_trial_info(path: str | os.PathLike) -> TrialInfo:
    """Trial metadata, outcome, status and message counts of a trial file, without decoding messages.

    A complete file is read through its summary (seeking). A file without footer (killed writer,
    truncated copy) is streamed: the start metadata and the messages of its closed chunks are
    counted and its status is "incomplete" unless the ``kpam2.outcome`` record made it to disk.
    Raises ``TrialFileError`` for missing, empty, non-MCAP or non-kpam2 files.
    """
    p, f, size = _open_checked(path)
    with f:
        found = _summary_or_none(f, size)
        if found and found[1].statistics is not None:
            counts, metadata, last_ns = _scan_summary(p, *found)
            complete = True
        else:
            counts, metadata, last_ns = _scan_stream(p, f, size)
            complete = found is not None  # a footer without statistics: still a complete file
    if TRIAL_METADATA not in metadata and not complete:
        raise TrialFileError(f"{p}: truncated MCAP file without the {TRIAL_METADATA!r} metadata record")
    if TRIAL_METADATA not in metadata:
        raise TrialFileError(f"{p}: not a kpam2 trial file (no {TRIAL_METADATA!r} metadata record)")
    return _trial_info(p, metadata, counts, last_ns, complete)


def _scan_summary(p: Path, reader, summary) -> tuple[dict[str, int], dict[str, dict[str, str]], int | None]:
    """Message counts per topic, metadata records and the last log time, from a complete file's summary."""
    counts: dict[str, int] = dict.fromkeys(TOPICS, 0)
    stats = summary.statistics
    for cid, n in stats.channel_message_counts.items():
        ch = summary.channels.get(cid)
        if ch is not None:
            counts[ch.topic] = counts.get(ch.topic, 0) + n
    metadata: dict[str, dict[str, str]] = {}
    try:
        for rec in reader.iter_metadata():
            metadata.setdefault(rec.name, dict(rec.metadata))
    except CORRUPT_DATA_ERRORS as err:
        raise TrialFileError(f"{p}: corrupt MCAP metadata: {err}") from None
    return counts, metadata, (stats.message_end_time if stats.message_count else None)


def _scan_stream(p: Path, f, size: int) -> tuple[dict[str, int], dict[str, dict[str, str]], int | None]:
    """The same, streamed from the start of a file without a usable summary (its closed chunks)."""
    counts: dict[str, int] = dict.fromkeys(TOPICS, 0)
    metadata: dict[str, dict[str, str]] = {}
    last_ns: int | None = None
    channels: dict[int, str] = {}
    seen_header = False
    for rec in _stream_records(f, size):
        if isinstance(rec, Header):
            seen_header = True
        elif isinstance(rec, Channel):
            channels[rec.id] = rec.topic
        elif isinstance(rec, Message):
            topic = channels.get(rec.channel_id, f"<channel {rec.channel_id}>")
            counts[topic] = counts.get(topic, 0) + 1
            last_ns = rec.log_time if last_ns is None else max(last_ns, rec.log_time)
        elif isinstance(rec, Metadata):
            metadata.setdefault(rec.name, dict(rec.metadata))
    if not seen_header:
        raise TrialFileError(f"{p}: not a readable MCAP file (no header record)")
    return counts, metadata, last_ns


def _trial_info(p: Path, metadata: dict[str, dict[str, str]], counts: dict[str, int], last_ns: int | None,
                complete: bool) -> TrialInfo:
    """The ``TrialInfo`` of a file's metadata records (the trial's present), counts and last log time."""
    trial_raw = dict(metadata[TRIAL_METADATA])
    schema_version = trial_raw.pop("schema_version", None)
    trial = _decode_metadata(trial_raw, str(p))
    outcome = _decode_metadata(metadata[OUTCOME_METADATA], str(p)) if OUTCOME_METADATA in metadata else None
    unlabeled = outcome is not None and outcome.get("success") is None and outcome.get("reason") == UNLABELED
    if outcome is not None:
        types = {**_OUTCOME_FIELD_TYPES, progress_key(trial): _NUMBER}
        _check_fields(outcome, {k: v for k, v in types.items() if not (unlabeled and k == "success")}, str(p),
                      OUTCOME_METADATA)
    if outcome is None:
        status = "incomplete"
    elif unlabeled:
        status = UNLABELED
    else:
        status = "success" if outcome.get("success") is True else "failed"
    duration: float | None
    if outcome is not None and isinstance(outcome.get("duration"), (int, float)):
        duration = float(outcome["duration"])
    else:
        duration = None if last_ns is None else (last_ns - _origin_ns(trial)) / 1e9
    warnings = []
    if schema_version not in KNOWN_SCHEMA_VERSIONS:
        warnings.append(f"schema_version {schema_version!r}, this reader knows {', '.join(KNOWN_SCHEMA_VERSIONS)}")
    return TrialInfo(path=p, trial=trial, outcome=outcome, status=status, message_counts=counts, duration=duration,
                     schema_version=schema_version, complete_file=complete, warnings=warnings)


class _Decoders:
    """Per-file decoding: the shared typestore where the file's schema text is ours, else a
    typestore built from the file's own schema."""

    def __init__(self, path: Path):
        self.path = path
        self.by_schema: dict[int, tuple[Any, str]] = {}

    def get(self, schema: Schema | None, channel: Channel) -> tuple[Any, str]:
        if schema is None:
            raise TrialFileError(f"{self.path}: topic {channel.topic} has no schema")
        if schema.id not in self.by_schema:
            if channel.message_encoding != "cdr":
                raise TrialFileError(
                    f"{self.path}: topic {channel.topic} has encoding {channel.message_encoding!r}, not cdr"
                )
            ts = typestore()
            text = schema.data.decode("utf-8", errors="replace")
            if schema.name in ts.fielddefs and text == _msgdef_text(schema.name):
                self.by_schema[schema.id] = (ts, schema.name)
            else:
                try:
                    own = get_typestore(Stores.EMPTY)
                    own.register(get_types_from_msg(text, schema.name))
                except Exception as err:  # noqa: BLE001
                    cause = str(err).splitlines()[0][:120]
                    raise TrialFileError(f"{self.path}: cannot parse schema {schema.name} (damaged?): {cause}") from None
                self.by_schema[schema.id] = (own, schema.name)
        return self.by_schema[schema.id]


def read_messages(
    path: str | os.PathLike, topics: Iterable[str] | str | None = None
) -> Iterator[tuple[str, float, object]]:
    """Yield ``(topic, t_seconds, message)`` for the file's messages, decoded with the rosbags
    typestore (message classes of ``typestore().types``), in log-time order for complete files and in
    file order (the writer's order) for files without footer, of which only the closed chunks are
    read. Raises ``TrialFileError`` for missing, empty or non-MCAP files (at the call)."""
    p, f, size = _open_checked(path)
    with f:
        found = _summary_or_none(f, size)
        has_index = found is not None and len(found[1].chunk_indexes) > 0
        if not has_index and not isinstance(next(_stream_records(f, size), None), Header):
            raise TrialFileError(f"{p}: not a readable MCAP file (no header record)")
    wanted = None if topics is None else ({topics} if isinstance(topics, str) else set(topics))
    return _iter_messages(p, size, has_index, wanted)


def _origin_ns(trial: dict) -> int:
    """The log time (ns) of t = 0 in a file with this trial metadata (see Time above)."""
    origin = trial.get("log_time_origin_ns", 0)
    return origin if isinstance(origin, int) and origin >= 0 else 0


def _record_origin_ns(metadata: dict[str, str]) -> int:
    """``_origin_ns`` of a raw ``kpam2.trial`` metadata record (JSON-encoded values)."""
    try:
        return _origin_ns({"log_time_origin_ns": json.loads(metadata.get("log_time_origin_ns", "0"))})
    except ValueError:
        return 0


def _summary_origin_ns(reader) -> int:
    """``_origin_ns`` of a complete file, from its seeking reader's metadata."""
    return next((_record_origin_ns(rec.metadata) for rec in reader.iter_metadata() if rec.name == TRIAL_METADATA), 0)


def _iter_messages(p: Path, size: int, has_index: bool, wanted: set[str] | None) -> Iterator[tuple[str, float, object]]:
    decoders = _Decoders(p)
    origin = 0

    def decode(schema, channel, message):
        ts, msgtype = decoders.get(schema, channel)
        try:
            return ts.deserialize_cdr(message.data, msgtype)
        except Exception as err:  # noqa: BLE001
            raise TrialFileError(
                f"{p}: cannot decode {msgtype} on {channel.topic} at t={(message.log_time - origin) / 1e9:.9f}: {err}"
            ) from None

    with open(p, "rb") as f:
        if has_index:
            reader = make_reader(f, validate_crcs=True)
            try:
                origin = _summary_origin_ns(reader)
                for schema, channel, message in reader.iter_messages(topics=wanted, log_time_order=True):
                    yield channel.topic, (message.log_time - origin) / 1e9, decode(schema, channel, message)
            except CORRUPT_DATA_ERRORS as err:
                raise TrialFileError(f"{p}: corrupt MCAP data: {err}") from None
            return
        schemas: dict[int, Schema] = {}
        channels: dict[int, Channel] = {}
        for rec in _stream_records(f, size):
            if isinstance(rec, Metadata) and rec.name == TRIAL_METADATA:
                origin = _record_origin_ns(rec.metadata)  # written before any message
            elif isinstance(rec, Schema):
                schemas[rec.id] = rec
            elif isinstance(rec, Channel):
                channels[rec.id] = rec
            elif isinstance(rec, Message):
                channel = channels.get(rec.channel_id)
                if channel is None:
                    continue
                if wanted is not None and channel.topic not in wanted:
                    continue
                yield channel.topic, (rec.log_time - origin) / 1e9, decode(schemas.get(channel.schema_id), channel, rec)



def read_raw_messages(path: str | os.PathLike, topics: Iterable[str]) -> Iterator[tuple[str, int, bytes]] | None:
    """``(topic, t_ns, CDR payload)`` (``t_ns``: trial time, the log time less the file's origin) of a
    complete file's messages on ``topics``, in log-time
    order, undecoded (for bulk decoding of fixed layouts); None for a file without a readable summary,
    whose messages only ``read_messages`` can stream. CRCs are checked."""
    p, f, size = _open_checked(path)
    found = _summary_or_none(f, size)
    if found is None or not found[1].chunk_indexes:
        f.close()
        return None
    decoders = _Decoders(p)
    for channel in found[1].channels.values():  # every schema must be one a full decoding accepts
        try:
            decoders.get(found[1].schemas.get(channel.schema_id), channel)
        except TrialFileError:
            f.close()
            raise

    def messages():
        with f:
            try:
                origin = _summary_origin_ns(found[0])
                for _schema, channel, message in found[0].iter_messages(topics=list(topics), log_time_order=True):
                    yield channel.topic, message.log_time - origin, message.data
            except CORRUPT_DATA_ERRORS as err:
                raise TrialFileError(f"{p}: corrupt MCAP data: {err}") from None

    return messages()
