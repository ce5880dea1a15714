"""Reads an MCAP file the viewer wrote, with Foxglove's Python `mcap` and
`mcap-ros2-support` (what tools built on them see), and prints what the Rust test checks
as JSON: the header's profile, the summary (chunks, their compression, chunk and message
indexes), every channel with its schema and metadata, the message count per topic, every
/joint_states message decoded by mcap-ros2-support, and the JSON channels parsed."""

import json
import sys

from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory


def main(path):
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        header = reader.get_header()
        summary = reader.get_summary()
        channels = {}
        for cid, ch in summary.channels.items():
            schema = summary.schemas.get(ch.schema_id)
            channels[ch.topic] = {
                "schema": schema.name if schema else None,
                "schema_encoding": schema.encoding if schema else None,
                "message_encoding": ch.message_encoding,
                "metadata": dict(ch.metadata),
                "indexed": sum(1 for c in summary.chunk_indexes
                               if cid in c.message_index_offsets),
            }
        counts = {}
        json_messages = {}
        for schema, channel, message in reader.iter_messages():
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
            if channel.message_encoding == "json":
                json_messages.setdefault(channel.topic, []).append(json.loads(message.data))
        ros_topics = [t for t, c in channels.items() if c["message_encoding"] == "cdr"]
        decoded_counts = {}
        joint_states = []
        for schema, channel, message, decoded in reader.iter_decoded_messages(topics=ros_topics):
            decoded_counts[channel.topic] = decoded_counts.get(channel.topic, 0) + 1
            if channel.topic == "/joint_states":
                joint_states.append({
                    "sec": decoded.header.stamp.sec,
                    "nanosec": decoded.header.stamp.nanosec,
                    "name": list(decoded.name),
                    "position": list(decoded.position),
                    "velocity": list(decoded.velocity),
                    "effort": list(decoded.effort),
                })
    out = {
        "profile": header.profile,
        "library": header.library,
        "chunks": len(summary.chunk_indexes),
        "compression": sorted({c.compression for c in summary.chunk_indexes}),
        "message_count": summary.statistics.message_count,
        "channels": channels,
        "counts": counts,
        "decoded_counts": decoded_counts,
        "joint_states": joint_states,
        "json_schema_versions": {t: [m.get("schema") for m in ms] for t, ms in json_messages.items()},
    }
    json.dump(out, sys.stdout)


if __name__ == "__main__":
    main(sys.argv[1])
