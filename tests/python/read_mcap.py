"""An independent reader of uvs recordings: Foxglove's `mcap` package (PyPI), not uvs's code.

Prints as JSON the file's profile; every channel with its schema, its schema's own account of
its type, its message count and the distinct sizes of its messages (one size per sample
channel: the layout is fixed-width); the recorder's gaps by topic; and whether the log times
never go back in the order the messages were written.

With a folder of Foxglove's published JSON schemas (one file per schema, named by its title, as
scripts/foxglove-schemas writes them from the npm package @foxglove/schemas), it also checks each
JSON channel: a `foxglove.*` schema must be the published one, and every message must validate
against it (the `jsonschema` package, PyPI); uvs's own JSON schemas validate their messages too.
Images are decoded as far as their schema says: base64 data of step x height bytes for a
RawImage, a JPEG's start-of-image marker for a CompressedImage.

Usage: python3 read_mcap.py FILE.mcap [SCHEMA_DIR]
"""

import base64
import json
import os
import sys

from mcap.reader import make_reader


def validator_of(schema, published_dir):
    """The validator of a JSON channel's schema, and whether it is the published one."""
    import jsonschema

    embedded = json.loads(schema.data)
    published = None
    if schema.name.startswith("foxglove."):
        path = os.path.join(published_dir, schema.name + ".json")
        if not os.path.exists(path):
            return None, f"no published schema {schema.name}"
        with open(path) as f:
            published = json.load(f)
        if published != embedded:
            return None, f"{schema.name} differs from the published schema"
    doc = published if published is not None else embedded
    cls = jsonschema.validators.validator_for(doc, default=jsonschema.Draft202012Validator)
    cls.check_schema(doc)
    return cls(doc), None


def check_image(name, doc):
    """An image's bytes, decoded as its schema says; the problem, if any."""
    if name == "foxglove.RawImage":
        data = base64.b64decode(doc["data"], validate=True)
        if len(data) != doc["step"] * doc["height"]:
            return f"RawImage of {len(data)} bytes, step {doc['step']} x height {doc['height']}"
    elif name == "foxglove.CompressedImage":
        data = base64.b64decode(doc["data"], validate=True)
        if doc["format"] != "jpeg" or not data.startswith(b"\xff\xd8"):
            return "CompressedImage that is not a JPEG"
    return None

GAPS_TOPIC = "uvs/recorder/gaps"


def main(path, published_dir=None):
    validators = {}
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
            if published_dir is None or schema is None or schema.encoding != "jsonschema":
                continue
            if channel.topic not in validators:
                validators[channel.topic] = validator_of(schema, published_dir)
                row["valid"] = 0
                row["invalid"] = None
                row["published"] = schema.name.startswith("foxglove.")
            validator, problem = validators[channel.topic]
            if validator is None:
                row["invalid"] = row["invalid"] or problem
                continue
            doc = json.loads(message.data)
            errors = sorted(validator.iter_errors(doc), key=lambda e: list(e.path))
            problem = errors[0].message if errors else check_image(schema.name, doc)
            if problem is None:
                row["valid"] += 1
            else:
                row["invalid"] = row["invalid"] or problem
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
    main(sys.argv[1], sys.argv[2] if len(sys.argv) > 2 else None)
