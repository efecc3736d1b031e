"""rosbag2 bags (MCAP storage, metadata version 9) written, read and repaired without ROS.

Modules: :mod:`.writer` (BagWriter, BlockLayout), :mod:`.reader` (BagReader, BagMessage),
:mod:`.foreign` (other storages through rosbags), :mod:`.repair`, :mod:`.mcap` (the MCAP
records), :mod:`.metadata` (metadata.yaml), :mod:`.qos` (offered QoS profiles), :mod:`.topics`,
:mod:`.yaml_block`. The public names are re-exported here.

Like ``ros2 bag record``, the writer can compress its chunks (zstd) and split a recording into
``NAME_0.mcap``, ``NAME_1.mcap``, ... by size or duration; the reader reads MCAP from any writer
(uncompressed, zstd or lz4 chunks) and, through ``rosbags``, rosbag2's sqlite3 storage and its
file or message compression.

A bag is a directory ``NAME/`` holding ``NAME_0.mcap`` and ``metadata.yaml``, as ``ros2 bag
record -s mcap`` (Jazzy) writes it: MCAP profile ``ros2``, ``cdr`` messages, ``ros2msg`` schemas
with their dependencies (:mod:`flexjoint_common.msgdefs`), channel metadata
``offered_qos_profiles`` and ``topic_type_hash``, and a ``rosbag2`` metadata record at close.
``log_time`` is the receive time, ``publish_time`` the header stamp where there is one.

Crash safety. Messages accumulate in an in-memory chunk; a chunk is written (one ``write`` of
the chunk and its message indexes) once it holds ``chunk_size`` bytes or spans
``chunk_duration_ns`` of log time. ``metadata.yaml`` is written at open, atomically rewritten
after a chunk (at most once a second) and at close. Schemas and channels go to the data section,
outside chunks, as soon as a topic is created. A writer killed with SIGKILL therefore loses at
most its open chunk: :class:`BagReader` reads such a bag up to its last complete chunk, and
:func:`repair` rewrites its summary and metadata (salvaging the complete messages of a torn final
chunk). The default chunk of 512 KiB holds ~0.55 s of the contract's nine 1 kHz topics
(~1 MB/s), and ``chunk_duration_ns`` (1 s) bounds the loss for slower recordings.

The verbs are rosbag2's (``create_topic``, ``write``); the MCAP records follow the MCAP
specification (https://mcap.dev/spec) and are written here rather than by ``mcap.writer`` so that
a block of samples can be laid out with numpy in one pass (:meth:`BagWriter.write_block`), or
filled in place (:meth:`BagWriter.block_layout`, :meth:`BagWriter.write_rows`: the messages'
fields set column by column in the rows of MCAP records, no per-message work). The open chunk
lives in one buffer reused from chunk to chunk, with room for the chunk's opening before its
records and its message indexes after them, so a chunk is one ``write`` without a copy.
"""

from flexjoint_bag.errors import BagError
from flexjoint_bag.mcap import CHUNK_OPENING
from flexjoint_bag.metadata import TopicInfo
from flexjoint_bag.qos import QosProfile, offered_qos
from flexjoint_bag.reader import BagMessage, BagReader
from flexjoint_bag.repair import RepairReport, repair
from flexjoint_bag.writer import (
    DEFAULT_CHUNK_DURATION_NS,
    DEFAULT_CHUNK_SIZE,
    BagWriter,
    BlockLayout,
)

__all__ = [
    "CHUNK_OPENING",
    "DEFAULT_CHUNK_DURATION_NS",
    "DEFAULT_CHUNK_SIZE",
    "BagError",
    "BagMessage",
    "BagReader",
    "BagWriter",
    "BlockLayout",
    "QosProfile",
    "RepairReport",
    "TopicInfo",
    "offered_qos",
    "repair",
]
