"""Recover a trial file whose recorder was killed: a ``.part`` without footer, or a copy cut short.

The messages of the closed chunks are rewritten, byte for byte with the same channels, schemas, log and
publish times and sequences, into a complete MCAP (footer, summary, indexes) that seeking readers
(``mcap.reader.make_reader``, rosbags ``AnyReader``) open. The metadata records that reached the disk are
kept as they were, plus ``kpam2.recovered`` (source name, what was kept); ``kpam2.outcome`` only where
the source had it, so ``read_trial_info`` of the result says status ``"incomplete"`` with
``complete_file=True``.

``kpam2-recover FILE [-o OUT] [--in-place]``: ``X.mcap.part`` or ``X.mcap`` becomes ``X.recovered.mcap``
beside it (never the source, unless ``--in-place``).
"""

from __future__ import annotations

import argparse
import os
import sys
from dataclasses import dataclass, field
from pathlib import Path

from mcap.records import Channel, Header, Message, Metadata, Schema
from mcap.writer import CompressionType, Writer

from kpam2_data.mcap_reader import _open_checked, _record_origin_ns, _stream_records, _summary_or_none, trial_stem
from kpam2_data.mcap_schema import CHUNK_SIZE, OUTCOME_METADATA, TRIAL_METADATA, TrialFileError, _encode_metadata

RECOVERED_METADATA = "kpam2.recovered"


@dataclass
class Recovery:
    source: Path
    output: Path
    message_counts: dict[str, int] = field(default_factory=dict)  # topic -> messages kept
    last_time: float | None = None  # s, log time of the last message kept
    metadata: list[str] = field(default_factory=list)  # names of the metadata records kept

    @property
    def messages(self) -> int:
        return sum(self.message_counts.values())


def default_output(src: Path) -> Path:
    """``X.mcap.part`` and ``X.mcap`` -> ``X.recovered.mcap``; anything else gets ``.recovered.mcap`` added."""
    return src.with_name(trial_stem(src.name) + ".recovered.mcap")


def recover_trial(src: str | os.PathLike, dst: str | os.PathLike | None = None, *, in_place: bool = False) -> Recovery:
    """Rewrite the readable part of ``src`` as a complete MCAP at ``dst`` (``default_output(src)`` if
    None; ``src`` itself only with ``in_place=True``). Raises ``TrialFileError`` for a missing or
    non-MCAP file, a file that is already complete, one without the ``kpam2.trial`` record, or a
    ``dst`` equal to ``src`` without ``in_place``."""
    src_path, f, size = _open_checked(src)
    out = src_path if in_place else Path(dst) if dst is not None else default_output(src_path)
    if not in_place and out.resolve() == src_path.resolve():
        raise TrialFileError(f"{src_path}: the output is the source itself; pass --in-place to replace it")
    tmp = out.with_name(out.name + ".tmp")
    result = Recovery(source=src_path, output=out)
    with f:
        if _summary_or_none(f, size) is not None:
            raise TrialFileError(f"{src_path}: already a complete MCAP file (it has a footer and summary): nothing to recover")
        records = _stream_records(f, size)
        header = next(records, None)
        if not isinstance(header, Header):
            raise TrialFileError(f"{src_path}: not a readable MCAP file (no header record)")
        try:
            with open(tmp, "wb") as stream:
                writer = Writer(stream, chunk_size=CHUNK_SIZE, compression=CompressionType.ZSTD)
                writer.start(profile=header.profile, library=header.library)
                _copy_records(records, writer, result)
                if TRIAL_METADATA not in result.metadata:
                    raise TrialFileError(f"{src_path}: no {TRIAL_METADATA!r} metadata record survived: not a kpam2 trial")
                writer.add_metadata(RECOVERED_METADATA, _encode_metadata({
                    "source": src_path.name,
                    "source_bytes": size,
                    "messages": result.messages,
                    "message_counts": result.message_counts,
                    "last_time": result.last_time,
                    "had_outcome": OUTCOME_METADATA in result.metadata,
                }))
                writer.finish()
        except BaseException:
            tmp.unlink(missing_ok=True)
            raise
    os.replace(tmp, out)
    return result


def _copy_records(records, writer: Writer, result: Recovery) -> None:
    """Schemas, channels, messages and metadata in file order; ids are re-registered in the same order,
    so they come out as in the source (the map keeps it right even if they did not)."""
    schema_ids: dict[int, int] = {0: 0}  # schema id 0: a channel without schema
    channels: dict[int, tuple[int, str]] = {}  # source channel id -> (new id, topic)
    origin = 0  # the log time of t = 0 (kpam2_data.mcap_format, Time): from the trial record, before any message
    for rec in records:
        if isinstance(rec, Schema) and rec.id not in schema_ids:
            schema_ids[rec.id] = writer.register_schema(name=rec.name, encoding=rec.encoding, data=rec.data)
        elif isinstance(rec, Channel) and rec.id not in channels:
            cid = writer.register_channel(topic=rec.topic, message_encoding=rec.message_encoding,
                                          schema_id=schema_ids.get(rec.schema_id, 0), metadata=dict(rec.metadata))
            channels[rec.id] = (cid, rec.topic)
        elif isinstance(rec, Message) and rec.channel_id in channels:
            cid, topic = channels[rec.channel_id]
            writer.add_message(channel_id=cid, log_time=rec.log_time, data=rec.data,
                               publish_time=rec.publish_time, sequence=rec.sequence)
            result.message_counts[topic] = result.message_counts.get(topic, 0) + 1
            t = (rec.log_time - origin) / 1e9
            result.last_time = t if result.last_time is None else max(result.last_time, t)
        elif isinstance(rec, Metadata) and rec.name not in result.metadata:
            if rec.name == TRIAL_METADATA:
                origin = _record_origin_ns(rec.metadata)
            writer.add_metadata(rec.name, dict(rec.metadata))
            result.metadata.append(rec.name)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="kpam2-recover",
        description="Rewrite a trial file whose recorder was killed (.part without footer, or truncated) into a "
        "complete MCAP with every message of its closed chunks, marked incomplete.",
    )
    parser.add_argument("file", type=Path, help="the damaged trial file (.mcap.part or .mcap)")
    parser.add_argument("-o", "--out", type=Path, help="output file (default: X.recovered.mcap beside it)")
    parser.add_argument("--in-place", action="store_true", help="replace the source file itself")
    args = parser.parse_args(argv)
    if args.in_place and args.out is not None:
        parser.error("--in-place and --out exclude each other")
    try:
        r = recover_trial(args.file, args.out, in_place=args.in_place)
    except TrialFileError as err:
        print(f"kpam2-recover: {err}", file=sys.stderr)
        return 2
    except OSError as err:
        print(f"kpam2-recover: {args.out or args.file}: {err.strerror or err}", file=sys.stderr)
        return 2
    until = "no messages" if r.last_time is None else f"up to t = {r.last_time:.3f} s"
    print(f"kpam2-recover: {r.source} -> {r.output}: kept {r.messages} messages ({until}), "
          f"metadata {', '.join(r.metadata)}"
          + ("" if OUTCOME_METADATA in r.metadata else "; no outcome: status incomplete"))
    for topic, n in sorted(r.message_counts.items()):
        print(f"  {topic}: {n}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
