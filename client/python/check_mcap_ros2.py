#!/usr/bin/env python3
"""Decode every message of a rigctl recording with the ROS 2 reader the MCAP project ships
(mcap-ros2-support: rosidl's message parser and a CDR decoder), as a third-party check that
the recordings are valid ROS 2 MCAP.

    pip install mcap-ros2-support
    python3 check_mcap_ros2.py run.mcap [--json]

Prints the messages decoded per topic and the first message of each; exits 1 if any message
fails to decode.
"""
import argparse
import collections
import json
import sys

from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("file")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    counts = collections.Counter()
    first = {}
    schemas = {}
    with open(a.file, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for schema, channel, _message, msg in reader.iter_decoded_messages():
            counts[channel.topic] += 1
            schemas[channel.topic] = schema.name
            if channel.topic not in first:
                first[channel.topic] = {
                    k: getattr(msg, k)
                    for k in msg.__slots__
                    if not isinstance(getattr(msg, k), (bytes, list))
                }
    if a.json:
        print(json.dumps({"decoded": counts, "schemas": schemas, "first": first}, indent=1))
    else:
        for topic in sorted(counts):
            print(f"{topic:32} {schemas[topic]:28} {counts[topic]:>9} messages")
    return 0 if counts else 1


if __name__ == "__main__":
    sys.exit(main())
