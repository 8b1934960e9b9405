"""The log reader API of ``attitude-log`` and its tools, in one place.

A *log* is a rosbag2-layout bag folder (``metadata.yaml`` + MCAP, see ``docs/logs.md``); the
tools also accept the run folder around it (``runs/<name>/`` with ``bag/``) and a single
``.mcap`` file, which means exactly that file. Everything here turns a bad input into a
``LogError`` (the same class as ``schema.BagError``: one error type for every read path)
with one clear sentence, never writes, and reads only what it needs. The pieces, one
concern each:

- ``log_paths``: where a log is (``resolve_log``, ``LogPaths``, ``LogError``);
- ``log_check``: whether it can be read (``check_log``, ``open_log``, ``check_topics``);
- ``log_raw``: its raw messages (``iter_raw``, ``collect_topics``, ``stamp_ns``);
- ``log_info``: what it holds (``log_info``, ``LogSummary``);
- ``log_columns``: numeric fields of whole topics with numpy (``decode_columns``).

Import from here; the modules are the layout, this is the interface.
"""

from __future__ import annotations

from attitude_log.log_check import check_log, check_topics, open_log, open_reader
from attitude_log.log_columns import column_layout, decode_columns, stamps_of
from attitude_log.log_info import (
    UNMATCHED_COUNTERS,
    LogSummary,
    TopicInfo,
    log_info,
    recording_foreign,
    recording_gaps,
)
from attitude_log.log_paths import LogError, LogPaths, read_yaml, resolve_log
from attitude_log.log_raw import (
    CDR_HEADER_BYTES,
    collect_topics,
    has_leading_stamp,
    iter_raw,
    stamp_ns,
)

__all__ = [
    "CDR_HEADER_BYTES",
    "UNMATCHED_COUNTERS",
    "LogError",
    "LogPaths",
    "LogSummary",
    "TopicInfo",
    "check_log",
    "check_topics",
    "collect_topics",
    "column_layout",
    "decode_columns",
    "has_leading_stamp",
    "iter_raw",
    "log_info",
    "open_log",
    "open_reader",
    "read_yaml",
    "recording_foreign",
    "recording_gaps",
    "resolve_log",
    "stamp_ns",
    "stamps_of",
]
