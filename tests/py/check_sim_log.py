#!/usr/bin/env python3
"""Reads a log written by `touchdown sim` with the `mcap` package, independently of touchdown.

Checks, failing at the first message that does not pass:
- every JSON message is strict JSON (no NaN/Infinity), validates against its channel's JSON
  Schema (jsonschema, the draft the schema names), and, when it has a `t_ns` field, that field
  equals the message's log time;
- every protobuf message decodes with the FileDescriptorSet its channel carries
  (mcap-protobuf-support);
- every image (foxglove.RawImage, or CompressedImage PNG/JPEG decoded with Pillow) is
  --width x --height, its timestamp equals the log time and its frame is "camera"; raw pixels
  are reshaped with numpy;
- the run's metadata record holds a config whose [camera] is --width x --height.
A complete file is read through its summary section (the seeking reader); --non-seeking reads
front to back with NonSeekingReader (for files cut short: the error that ends the read is
reported, not raised).

Prints one JSON object on stdout: messages, per-topic counts, schemas and last log times, how
many messages each check saw, the metadata, and the summary's statistics (seeking) or the
error that ended the read (non-seeking). Exits 1 with the reason on stderr if a check fails.

Usage: check_sim_log.py FILE --width W --height H [--non-seeking]
"""

import argparse
import io
import json
import sys
import tomllib

import jsonschema
import numpy as np
from mcap.reader import NonSeekingReader, make_reader
from mcap_protobuf.decoder import DecoderFactory
from PIL import Image

BYTES_PER_PIXEL = {"mono8": 1, "8UC1": 1, "rgb8": 3, "bgr8": 3, "8UC3": 3}
PIL_FORMAT = {"png": "PNG", "jpeg": "JPEG"}
IMAGE_SCHEMAS = ("foxglove.RawImage", "foxglove.CompressedImage")


class CheckFailed(Exception):
    pass


def reject_constant(name):
    raise ValueError(f"{name} is not JSON")


def timestamp_ns(ts):
    return ts.seconds * 1_000_000_000 + ts.nanos


class Checker:
    def __init__(self, width, height):
        self.width = width
        self.height = height
        self.protobuf = DecoderFactory()
        self.decoders = {}
        self.validators = {}
        self.topics = {}
        self.schemas = {}
        self.last_log_time = {}
        self.json_validated = 0
        self.protobuf_decoded = 0
        self.images_checked = 0

    def fail(self, channel, message, what):
        raise CheckFailed(f"{channel.topic} at {message.log_time} ns: {what}")

    def json_message(self, schema, channel, message):
        if schema is None or schema.encoding != "jsonschema":
            encoding = schema.encoding if schema else None
            self.fail(channel, message, f"JSON channel without a jsonschema schema ({encoding})")
        validator = self.validators.get(schema.id)
        if validator is None:
            schema_json = json.loads(schema.data)
            cls = jsonschema.validators.validator_for(schema_json)
            cls.check_schema(schema_json)
            validator = cls(schema_json)
            self.validators[schema.id] = validator
        try:
            value = json.loads(message.data, parse_constant=reject_constant)
        except ValueError as e:
            self.fail(channel, message, f"not strict JSON: {e}")
        try:
            validator.validate(value)
        except jsonschema.ValidationError as e:
            self.fail(channel, message, f"does not match {schema.name}: {e.message}")
        if isinstance(value, dict) and "t_ns" in value and value["t_ns"] != message.log_time:
            self.fail(channel, message, f"t_ns {value['t_ns']} differs from the log time")
        self.json_validated += 1

    def protobuf_message(self, schema, channel, message):
        if schema is None or schema.encoding != "protobuf":
            self.fail(channel, message, "protobuf channel without a protobuf schema")
        decoder = self.decoders.get(schema.id)
        if decoder is None:
            decoder = self.protobuf.decoder_for(channel.message_encoding, schema)
            if decoder is None:
                self.fail(channel, message, f"no protobuf decoder for {schema.name}")
            self.decoders[schema.id] = decoder
        try:
            decoded = decoder(message.data)
        except Exception as e:  # whatever protobuf raises on bad bytes
            self.fail(channel, message, f"does not decode as {schema.name}: {e}")
        self.protobuf_decoded += 1
        if schema.name in IMAGE_SCHEMAS:
            if timestamp_ns(decoded.timestamp) != message.log_time:
                self.fail(channel, message, f"timestamp {decoded.timestamp} differs from the log time")
            if decoded.frame_id != "camera":
                self.fail(channel, message, f"frame_id {decoded.frame_id!r}, expected 'camera'")
            if schema.name == "foxglove.RawImage":
                self.raw_image(channel, message, decoded)
            else:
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
        pixels = rows[:, : image.width * bpp]
        if pixels.min() == pixels.max():
            # A rendered frame always has texture (the pad, the ground, sensor noise).
            self.fail(channel, message, f"every pixel is {pixels.min()}")
        self.images_checked += 1

    def compressed_image(self, channel, message, image):
        expected = PIL_FORMAT.get(image.format)
        if expected is None:
            self.fail(channel, message, f"unknown compressed format {image.format!r}")
        try:
            decoded = Image.open(io.BytesIO(image.data))
            decoded.load()
        except Exception as e:  # Pillow's errors for bad image data
            self.fail(channel, message, f"{image.format} data does not decode: {e}")
        if decoded.format != expected:
            self.fail(channel, message, f"format says {image.format}, data is {decoded.format}")
        if decoded.size != (self.width, self.height):
            self.fail(channel, message, f"decodes to {decoded.size}, expected {(self.width, self.height)}")
        self.images_checked += 1

    def message(self, schema, channel, message):
        topic = channel.topic
        self.topics[topic] = self.topics.get(topic, 0) + 1
        self.schemas[topic] = schema.name if schema else ""
        self.last_log_time[topic] = max(self.last_log_time.get(topic, 0), message.log_time)
        if channel.message_encoding == "json":
            self.json_message(schema, channel, message)
        elif channel.message_encoding == "protobuf":
            self.protobuf_message(schema, channel, message)
        else:
            self.fail(channel, message, f"unexpected message encoding {channel.message_encoding!r}")

    def check_metadata(self, metadata):
        run = metadata.get("touchdown")
        if run is None:
            raise CheckFailed("no 'touchdown' metadata record")
        try:
            config = tomllib.loads(run.get("config", ""))
        except tomllib.TOMLDecodeError as e:
            raise CheckFailed(f"the logged config is not TOML: {e}")
        camera = config.get("camera", {})
        size = (camera.get("width_px"), camera.get("height_px"))
        if size != (self.width, self.height):
            raise CheckFailed(f"the logged config's camera is {size}, expected {(self.width, self.height)}")

    def report(self, metadata):
        return {
            "messages": sum(self.topics.values()),
            "topics": self.topics,
            "schemas": self.schemas,
            "last_log_time_ns": self.last_log_time,
            "json_validated": self.json_validated,
            "protobuf_decoded": self.protobuf_decoded,
            "images_checked": self.images_checked,
            "metadata": metadata,
        }


def read_seeking(path, checker):
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        if summary is None or summary.statistics is None:
            raise CheckFailed("no summary section with statistics (a complete file has one)")
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            checker.message(schema, channel, message)
        metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
    checker.check_metadata(metadata)
    report = checker.report(metadata)
    stats = summary.statistics
    report["summary_message_count"] = stats.message_count
    report["summary_topic_counts"] = {
        summary.channels[cid].topic: n for cid, n in stats.channel_message_counts.items()
    }
    report["error"] = None
    return report


def read_non_seeking(path, checker):
    error = None
    metadata = {}
    with open(path, "rb") as f:
        reader = NonSeekingReader(f, validate_crcs=True)
        try:
            # In file order: log_time_order would gather (and lose) everything before the cut.
            for schema, channel, message in reader.iter_messages(log_time_order=False):
                checker.message(schema, channel, message)
        except CheckFailed:
            raise
        except Exception as e:  # the cut surfaces as whatever the stream reader raises
            error = f"{type(e).__name__}: {e}"
    # A second pass for the metadata (iter_messages skips it), up to the same cut.
    with open(path, "rb") as f:
        try:
            for record in NonSeekingReader(f, validate_crcs=True).iter_metadata():
                metadata[record.name] = dict(record.metadata)
        except Exception:  # the cut that ended the first pass
            pass
    checker.check_metadata(metadata)
    report = checker.report(metadata)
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
        print(f"check_sim_log: {args.file}: {e}", file=sys.stderr)
        return 1
    except Exception as e:  # the mcap reader refusing the file
        print(f"check_sim_log: {args.file}: cannot read: {type(e).__name__}: {e}", file=sys.stderr)
        return 1
    json.dump(report, sys.stdout)
    return 0


if __name__ == "__main__":
    sys.exit(main())
