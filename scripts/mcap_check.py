#!/usr/bin/env python3
"""Reads an excavo MCAP log with the official `mcap` Python package and prints what it holds.

Proves that excavo's logs are readable outside excavo (Foxglove uses the same format). Set up:

    python3 -m venv ~/.venvs/excavo-mcap && ~/.venvs/excavo-mcap/bin/pip install mcap==1.6.0

Usage: mcap_check.py LOG.mcap  ->  one JSON line: {"topics": {topic: count}, "schemas": [...],
"first": {topic: first message decoded as JSON}, "metadata": [names]}
"""
import json
import sys

from mcap.reader import make_reader


def main(path: str) -> None:
    topics, first, schemas = {}, {}, set()
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        for schema, channel, message in reader.iter_messages():
            topics[channel.topic] = topics.get(channel.topic, 0) + 1
            if schema is not None:
                schemas.add((schema.name, schema.encoding))
            if channel.topic not in first and channel.message_encoding == "json":
                first[channel.topic] = json.loads(message.data)
        metadata = [m.name for m in reader.iter_metadata()]
    print(json.dumps({
        "topics": topics,
        "schemas": sorted(list(s) for s in schemas),
        "first": first,
        "metadata": metadata,
        "message_count": summary.statistics.message_count if summary and summary.statistics else None,
    }))


if __name__ == "__main__":
    main(sys.argv[1])
