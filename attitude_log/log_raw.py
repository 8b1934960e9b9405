"""The raw messages of a checked log: (topic, type, MCAP record) in log-time order
(``iter_raw``), whole topics as CDR bytes (``collect_topics``), and a message's header stamp
straight from its bytes (``stamp_ns``)."""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from typing import Any, Literal

from attitude_log.log_check import open_reader
from attitude_log.log_paths import LogError, LogPaths

CDR_HEADER_BYTES = 4     # encapsulation header before the CDR payload
_CDR_LE = 0x01           # encapsulation id low byte: CDR little endian


def stamp_ns(data: bytes | memoryview) -> int:
    """Header stamp [ns] of a CDR message whose first field is a ``builtin_interfaces/Time``
    (``std_msgs/Header`` first, or ``rosgraph_msgs/Clock``)."""
    order: Literal["little", "big"] = "little" if data[1] == _CDR_LE else "big"
    sec = int.from_bytes(data[4:8], order, signed=True)
    nsec = int.from_bytes(data[8:12], order)
    return sec * 1_000_000_000 + nsec


def has_leading_stamp(schema_text: str) -> bool:
    """True when the type's first field is a Header or a Time (so ``stamp_ns`` applies)."""
    for line in schema_text.splitlines():
        tokens = line.split("#", 1)[0].split()
        if len(tokens) >= 2 and "=" not in line.split("#", 1)[0]:
            return tokens[0] in ("std_msgs/Header", "Header", "builtin_interfaces/Time")
    return False


def iter_raw(paths: LogPaths, topics: Sequence[str] | None = None, *,
             start_ns: int | None = None,
             log_time_order: bool = True) -> Iterator[tuple[str, str, Any]]:
    """(topic, ros type, mcap Message record) of a checked log; damage found on the way
    (a chunk failing its CRC) raises LogError instead of an mcap exception."""
    from mcap.exceptions import McapError

    for file in paths.files():
        with open(file, "rb") as stream:
            reader = open_reader(file, stream)
            reader._validate_crcs = True  # SeekingReader checks chunk CRCs when set
            try:
                for schema, channel, message in reader.iter_messages(
                        topics=None if topics is None else list(topics), starting_at=start_ns,
                        log_time_order=log_time_order):
                    yield channel.topic, schema.name if schema else "", message
            except (McapError, ValueError, OSError, EOFError, KeyError) as exc:
                raise LogError(f"{file} is damaged: {exc}") from None


def collect_topics(paths: LogPaths, topics: Sequence[str]) -> dict[str, list[bytes]]:
    """The CDR bytes of every message of ``topics``, in file order, per topic."""
    out: dict[str, list[bytes]] = {t: [] for t in topics}
    for topic, _type, message in iter_raw(paths, topics, log_time_order=False):
        out[topic].append(message.data)
    return out
