#!/usr/bin/env python3
"""Reads a touchdown MCAP log with the `mcap` package, independently of the Rust reader.

Every JSON message is validated against its channel's JSON Schema (jsonschema), every protobuf
message is decoded with the FileDescriptorSet its channel carries (mcap-protobuf-support), raw
images are checked for data length = step x height and the expected size, PNG/JPEG images are
decoded with Pillow and checked for the expected size. Prints a JSON report on stdout; exits 1
with the reason on stderr at the first message that fails a check.

Usage: check_log.py FILE --width W --height H [--non-seeking]
  --non-seeking  read front to back with mcap's NonSeekingReader (for truncated files): the
                 error that ends the read is reported, not raised.
"""

import argparse
import io
import json
import sys

import jsonschema
import numpy as np
from mcap.reader import NonSeekingReader, make_reader
from mcap_protobuf.decoder import DecoderFactory
from PIL import Image

BYTES_PER_PIXEL = {"mono8": 1, "8UC1": 1, "rgb8": 3, "bgr8": 3, "8UC3": 3}
PIL_FORMAT = {"png": "PNG", "jpeg": "JPEG"}


class CheckFailed(Exception):
    pass


class Checker:
    def __init__(self, width, height):
        self.width = width
        self.height = height
        self.protobuf = DecoderFactory()
        self.decoders = {}
        self.validators = {}
        self.topics = {}
        self.json_validated = 0
        self.images_checked = 0
        self.protobuf_decoded = 0

    def fail(self, channel, message, what):
        raise CheckFailed(f"{channel.topic} at {message.log_time} ns: {what}")

    def json_message(self, schema, channel, message):
        if schema is None or schema.encoding != "jsonschema":
            self.fail(channel, message, f"JSON channel without a jsonschema schema ({schema and schema.encoding})")
        validator = self.validators.get(schema.id)
        if validator is None:
            schema_json = json.loads(schema.data)
            cls = jsonschema.validators.validator_for(schema_json)
            cls.check_schema(schema_json)
            validator = cls(schema_json)
            self.validators[schema.id] = validator
        try:
            validator.validate(json.loads(message.data))
        except jsonschema.ValidationError as e:
            self.fail(channel, message, f"does not match {schema.name}: {e.message}")
        self.json_validated += 1

    def protobuf_message(self, schema, channel, message):
        decoder = self.decoders.get(schema.id)
        if decoder is None:
            decoder = self.protobuf.decoder_for(channel.message_encoding, schema)
            if decoder is None:
                self.fail(channel, message, f"no protobuf decoder for {schema.name}")
            self.decoders[schema.id] = decoder
        decoded = decoder(message.data)
        self.protobuf_decoded += 1
        if schema.name == "foxglove.RawImage":
            self.raw_image(channel, message, decoded)
        elif schema.name == "foxglove.CompressedImage":
            self.compressed_image(channel, message, decoded)

    def raw_image(self, channel, message, image):
        bpp = BYTES_PER_PIXEL.get(image.encoding)
        if bpp is None:
            self.fail(channel, message, f"unknown raw encoding {image.encoding!r}")
        if (image.width, image.height) != (self.width, self.height):
            self.fail(channel, message, f"{image.width}x{image.height}, expected {self.width}x{self.height}")
        if image.step < image.width * bpp:
            self.fail(channel, message, f"step {image.step} < width x {bpp}")
        if len(image.data) != image.step * image.height:
            self.fail(channel, message, f"{len(image.data)} B of data, step x height = {image.step * image.height}")
        rows = np.frombuffer(image.data, dtype=np.uint8).reshape(image.height, image.step)
        assert rows.shape == (self.height, image.step)
        self.images_checked += 1

    def compressed_image(self, channel, message, image):
        expected = PIL_FORMAT.get(image.format)
        if expected is None:
            self.fail(channel, message, f"unknown compressed format {image.format!r}")
        decoded = Image.open(io.BytesIO(image.data))
        decoded.load()
        if decoded.format != expected:
            self.fail(channel, message, f"format says {image.format}, data is {decoded.format}")
        if decoded.size != (self.width, self.height):
            self.fail(channel, message, f"decodes to {decoded.size}, expected {(self.width, self.height)}")
        self.images_checked += 1

    def message(self, schema, channel, message):
        self.topics[channel.topic] = self.topics.get(channel.topic, 0) + 1
        if channel.message_encoding == "json":
            self.json_message(schema, channel, message)
        elif channel.message_encoding == "protobuf":
            self.protobuf_message(schema, channel, message)
        else:
            self.fail(channel, message, f"unexpected message encoding {channel.message_encoding!r}")

    def report(self):
        return {
            "messages": sum(self.topics.values()),
            "topics": self.topics,
            "json_validated": self.json_validated,
            "protobuf_decoded": self.protobuf_decoded,
            "images_checked": self.images_checked,
        }


def read_seeking(path, checker):
    with open(path, "rb") as f:
        reader = make_reader(f)
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            checker.message(schema, channel, message)
        summary = reader.get_summary()
        metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
    report = checker.report()
    report["summary_message_count"] = summary.statistics.message_count if summary and summary.statistics else None
    report["metadata"] = metadata
    report["error"] = None
    return report


def read_non_seeking(path, checker):
    error = None
    with open(path, "rb") as f:
        reader = NonSeekingReader(f, validate_crcs=True)
        try:
            # In file order: log_time_order would gather (and lose) everything before the cut.
            for schema, channel, message in reader.iter_messages(log_time_order=False):
                checker.message(schema, channel, message)
        except CheckFailed:
            raise
        except Exception as e:  # the truncation surfaces as whatever the stream reader raises
            error = f"{type(e).__name__}: {e}"
    report = checker.report()
    report["error"] = error
    return report


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("file")
    parser.add_argument("--width", type=int, required=True)
    parser.add_argument("--height", type=int, required=True)
    parser.add_argument("--non-seeking", action="store_true")
    args = parser.parse_args()
    checker = Checker(args.width, args.height)
    try:
        if args.non_seeking:
            report = read_non_seeking(args.file, checker)
        else:
            report = read_seeking(args.file, checker)
    except CheckFailed as e:
        print(f"check_log: {args.file}: {e}", file=sys.stderr)
        return 1
    json.dump(report, sys.stdout)
    return 0


if __name__ == "__main__":
    sys.exit(main())
