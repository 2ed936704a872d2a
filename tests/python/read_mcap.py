"""An independent reader of uvs recordings: Foxglove's `mcap` package (PyPI), not uvs's code.

Prints as JSON the file's profile; every channel with its schema, its schema's own account of
its type, its message count and the distinct sizes of its messages (one size per sample
channel: the layout is fixed-width); the recorder's gaps by topic; and whether the log times
never go back in the order the messages were written.

Usage: python3 read_mcap.py FILE.mcap
"""

import json
import sys

from mcap.reader import make_reader

GAPS_TOPIC = "uvs/recorder/gaps"


def main(path):
    with open(path, "rb") as f:
        reader = make_reader(f)
        profile = reader.get_header().profile
        channels = {}
        gaps = {}
        last_log = None
        monotonic = True
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            if last_log is not None and message.log_time < last_log:
                monotonic = False
            last_log = message.log_time
            if channel.topic == GAPS_TOPIC:
                gap = json.loads(message.data)
                gaps[gap["topic"]] = gaps.get(gap["topic"], 0) + gap["missed"]
                continue
            row = channels.get(channel.topic)
            if row is None:
                doc_type = None
                if schema is not None and schema.encoding == "uvs-layout":
                    doc_type = json.loads(schema.data)["type"]
                row = {
                    "schema": schema.name if schema is not None else None,
                    "schema_doc_type": doc_type,
                    "message_encoding": channel.message_encoding,
                    "messages": 0,
                    "sizes": set(),
                }
                channels[channel.topic] = row
            row["messages"] += 1
            row["sizes"].add(len(message.data))
    for row in channels.values():
        row["sizes"] = sorted(row["sizes"])
    json.dump(
        {
            "profile": profile,
            "channels": channels,
            "gaps": gaps,
            "log_times_monotonic": monotonic,
        },
        sys.stdout,
        indent=1,
        sort_keys=True,
    )
    print()


if __name__ == "__main__":
    main(sys.argv[1])
