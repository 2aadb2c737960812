"""What an MCAP file of the bench must be for other tools: checked with the mcap package's own
reader (CRCs validated, summary read back), against the MCAP format registry's rules and the
recording's one documented time base (bench/recording.py)."""

from __future__ import annotations

import json
from pathlib import Path

from mcap.reader import make_reader
from mcap.well_known import MessageEncoding, SchemaEncoding

WELL_KNOWN_MESSAGE = {v for k, v in vars(MessageEncoding).items() if not k.startswith("_")}
WELL_KNOWN_SCHEMA = {v for k, v in vars(SchemaEncoding).items() if not k.startswith("_")}


def check_mcap(path: Path) -> dict:
    """Read ``path`` whole with the mcap reader and assert the conformance rules; return what
    was found (``{"topics": {topic: (first_ns, last_ns, count)}, "metadata": {...},
    "attachments": {name: log_time_ns}}``)."""
    topics: dict[str, list[int]] = {}
    with path.open("rb") as stream:
        reader = make_reader(stream, validate_crcs=True)
        summary = reader.get_summary()
        assert summary is not None, "no summary section"
        for schema in summary.schemas.values():
            # custom schema encodings carry the x- prefix; a schema with data has an encoding
            assert schema.encoding in WELL_KNOWN_SCHEMA or schema.encoding.startswith("x-"), \
                (schema.name, schema.encoding)
            assert bool(schema.data) == bool(schema.encoding), (schema.name, schema.encoding)
            if schema.encoding == SchemaEncoding.JSONSchema:
                json.loads(schema.data)
        for channel in summary.channels.values():
            enc = channel.message_encoding
            assert enc in WELL_KNOWN_MESSAGE or enc.startswith("x-"), (channel.topic, enc)
        count = 0
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            count += 1
            if channel.message_encoding == MessageEncoding.JSON:
                json.loads(message.data)
            assert message.publish_time == message.log_time
            t = topics.setdefault(channel.topic, [message.log_time, message.log_time, 0])
            t[0] = min(t[0], message.log_time)
            t[1] = max(t[1], message.log_time)
            t[2] += 1
            assert schema is not None or channel.schema_id == 0
        assert count == summary.statistics.message_count
        metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
        attachments = {a.name: a.log_time for a in reader.iter_attachments()}
    base = metadata.get("time_base")
    assert base is not None, "no time_base metadata record"
    assert base["log_time"].startswith("board time")
    assert base["wall_clock_start_utc"].endswith("Z")
    return {"topics": {k: tuple(v) for k, v in topics.items()}, "metadata": metadata,
            "attachments": attachments}


def check_one_time_base(found: dict) -> None:
    """Every channel on the board's clock: the log events and attachments lie within the span
    of the captures' board time (a wall-clock stamp, 1.7e9 s, or one that starts at zero for
    each capture would not)."""
    topics = found["topics"]
    raw = {k: v for k, v in topics.items() if "/raw/" in k}
    assert raw, "no capture in the recording"
    first = min(v[0] for v in raw.values())
    last = max(v[1] for v in raw.values())
    # captures follow each other on one clock: no two of them start at the same time
    starts = sorted({v[0] for k, v in raw.items() if k.endswith("/raw/vm")})
    assert len(starts) == sum(1 for k in raw if k.endswith("/raw/vm"))
    if "/log" in topics:
        lo, hi, _ = topics["/log"]
        assert 0 <= lo and hi <= last + 10**9, (lo, hi, first, last)
    for name, t in found["attachments"].items():
        assert t <= last + 10**9, name
