"""Independent read-back of an MCAP file with the PyPI `mcap` package (Foxglove's own
reader, not the Rust crate the project writes with): prints JSON with every channel's
topic, schema name, schema encoding and message encoding, the message count per topic,
the metadata names and the attachment names. Used by tests/mcap.rs."""
import json
import sys

from mcap.reader import make_reader


def main(path):
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        channels = {}
        for ch in summary.channels.values():
            schema = summary.schemas.get(ch.schema_id)
            channels[ch.topic] = [schema.name if schema else "", schema.encoding if schema else "", ch.message_encoding]
        counts = {}
        for _schema, channel, _message in reader.iter_messages():
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
        metadata = sorted(m.name for m in reader.iter_metadata())
        attachments = sorted(a.name for a in reader.iter_attachments())
    print(json.dumps({"channels": channels, "counts": counts, "metadata": metadata, "attachments": attachments}, sort_keys=True))


if __name__ == "__main__":
    main(sys.argv[1])
