#!/usr/bin/env python3
"""Rewrites an MCAP file with LZ4-compressed chunks through the official Python `mcap`
writer, as `mcap compress` and other recorders produce them (used by tests/export.rs):

    recompress_lz4.py IN.mcap OUT.mcap

Metadata and attachments come first, then every schema, channel and message in log-time
order, so the copy holds the same records in another writer's chunking and compression.
"""
import sys

from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer


def main():
    src, dst = sys.argv[1], sys.argv[2]
    with open(src, "rb") as f, open(dst, "wb") as out:
        reader = make_reader(f)
        header = reader.get_header()
        writer = Writer(out, compression=CompressionType.LZ4, chunk_size=256 * 1024)
        writer.start(profile=header.profile, library="python mcap (tests/export.rs)")
        for m in reader.iter_metadata():
            writer.add_metadata(m.name, m.metadata)
        for a in reader.iter_attachments():
            writer.add_attachment(a.create_time, a.log_time, a.name, a.media_type, a.data)
        schema_ids, channel_ids = {}, {}
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            if schema.id not in schema_ids:
                schema_ids[schema.id] = writer.register_schema(schema.name, schema.encoding, schema.data)
            if channel.id not in channel_ids:
                channel_ids[channel.id] = writer.register_channel(
                    channel.topic, channel.message_encoding, schema_ids[schema.id], channel.metadata
                )
            writer.add_message(
                channel_ids[channel.id], message.log_time, message.data, message.publish_time, message.sequence
            )
        writer.finish()


if __name__ == "__main__":
    main()
