#!/usr/bin/env python3
"""Reads an MCAP file front to back with the `mcap` package, skipping chunks that fail their
CRC (or do not decompress), the way touchdown's reader does, independently of it.

Prints a JSON report on stdout: messages read (top level and in good chunks), per topic, and
the skipped chunks' message start and end times. A channel whose record was in a skipped chunk
is taken from the summary section, as touchdown's reader does.

Usage: skip_damaged.py FILE
"""

import json
import sys

from mcap.reader import make_reader
from mcap.records import Channel, Chunk, Message
from mcap.stream_reader import StreamReader, breakup_chunk


def summary_topics(path):
    """Channel id -> topic from the summary section ({} when there is none)."""
    try:
        with open(path, "rb") as f:
            summary = make_reader(f).get_summary()
    except Exception:  # a cut or damaged end
        return {}
    return {} if summary is None else {i: c.topic for i, c in summary.channels.items()}


def main():
    topics = {}
    channels = {}
    skipped = []
    messages = 0

    def take(record):
        nonlocal messages
        if isinstance(record, Channel):
            channels.setdefault(record.id, record.topic)
        elif isinstance(record, Message):
            if record.channel_id not in channels and skipped:
                channels.setdefault(record.channel_id, summary_topics(sys.argv[1]).get(
                    record.channel_id))
            topic = channels[record.channel_id]
            topics[topic] = topics.get(topic, 0) + 1
            messages += 1

    with open(sys.argv[1], "rb") as f:
        for record in StreamReader(f, emit_chunks=True).records:
            if isinstance(record, Chunk):
                try:
                    inner = breakup_chunk(record, validate_crc=True)
                except Exception as e:  # a bad CRC, or data that does not decompress
                    skipped.append({"start_ns": record.message_start_time,
                                    "end_ns": record.message_end_time,
                                    "reason": f"{type(e).__name__}: {e}"})
                    continue
                for r in inner:
                    take(r)
            else:
                take(record)
    json.dump({"messages": messages, "topics": topics, "skipped": skipped}, sys.stdout)


if __name__ == "__main__":
    main()
