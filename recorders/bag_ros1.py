"""A ROS 1 bag read a chunk at a time, for ``kpam2-import``: memory bounded whatever the bag's size.

rosbags' own ROS 1 reader (behind ``AnyReader``) loads an index entry of every message when it opens a bag,
so its memory grows with the bag (measured: 57 MB for a 22 MB bag, 167 MB for 202 MB). This reader takes the
connections and the chunk list from the bag's index section (small: one record per connection and per
chunk), then reads the chunks in turn and their messages in the order they were written, which is the order
a recorder received them in. Its types come from the definitions the bag carries, through rosbags' type
system, as ``AnyReader`` does; the interface is the part of ``AnyReader`` the import uses.
"""

from __future__ import annotations

import os
import re
from collections.abc import Collection, Iterator
from dataclasses import dataclass
from io import BytesIO
from pathlib import Path

from rosbags.rosbag1.reader import Header, Reader, ReaderError, RecordType, read_bytes, read_uint32
from rosbags.typesys import Stores, get_types_from_msg, get_typestore


@dataclass(frozen=True)
class TopicInfo:
    msgtype: str
    msgcount: int


class Ros1Stream:
    """An indexed ROS 1 (v2.0) bag, opened for one pass over its messages."""

    is2 = False

    def __init__(self, path: Path):
        self._reader = Reader(path)  # for its record parsers only: never opened (that would read every index)
        self.bio = self._reader.bio = open(path, "rb")  # noqa: SIM115 (closed in close)
        try:
            self._read_index()
        except BaseException:
            self.bio.close()
            raise

    def _read_index(self) -> None:
        bio = self.bio
        if not re.match(r"#ROSBAG V2\.0\n", bio.readline().decode(errors="replace")):
            raise ReaderError("not a ROS 1 bag of version 2.0 (bad magic)")
        header = Header.read(bio, RecordType.BAGHEADER)
        index_pos = header.get_uint64("index_pos")
        conn_count, chunk_count = header.get_uint32("conn_count"), header.get_uint32("chunk_count")
        if index_pos == 0:
            raise ReaderError("the bag is not indexed (a recorder killed before it closed it: rosbag reindex)")
        bio.seek(index_pos)
        self.connections = [self._reader.read_connection() for _ in range(conn_count)]
        infos = [self._reader.read_chunk_info() for _ in range(chunk_count)]
        self.chunks = []
        for info in sorted(infos, key=lambda i: (i.start_time, i.pos)):
            bio.seek(info.pos)
            self.chunks.append(self._reader.read_chunk())
        counts: dict[int, int] = {}
        for info in infos:
            for conn, n in info.connection_counts.items():
                counts[conn] = counts.get(conn, 0) + n
        self.message_count = sum(counts.values())
        self.start_time = min((i.start_time for i in infos if i.connection_counts), default=0)
        self.topics = {c.topic: TopicInfo(c.msgtype, counts.get(c.id, 0)) for c in self.connections}
        self.typestore = get_typestore(Stores.EMPTY)
        types: dict = {}
        for c in self.connections:
            types.update(get_types_from_msg(c.msgdef.data, c.msgtype))
        self.typestore.register(types)

    def messages(self, connections: Collection = ()) -> Iterator[tuple[object, int, bytes]]:
        """(connection, log time ns, raw ROS 1 bytes) of the connections' messages, chunk by chunk."""
        wanted = {c.id for c in connections} if connections else {c.id for c in self.connections}
        by_id = {c.id: c for c in self.connections}
        for chunk in self.chunks:
            self.bio.seek(chunk.datapos)
            raw = chunk.decompressor(read_bytes(self.bio, chunk.datasize))
            buf, end = BytesIO(raw), len(raw)
            while buf.tell() < end:
                header = Header.read(buf)
                size = read_uint32(buf)
                if header.get_uint8("op") == RecordType.MSGDATA and (conn := header.get_uint32("conn")) in wanted:
                    yield by_id[conn], header.get_time("time"), read_bytes(buf, size)
                else:
                    buf.seek(size, os.SEEK_CUR)

    def deserialize(self, raw: bytes, msgtype: str) -> object:
        return self.typestore.deserialize_ros1(raw, msgtype)

    def close(self) -> None:
        self.bio.close()
