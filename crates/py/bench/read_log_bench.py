#!/usr/bin/env python3
"""How fast `touchdown.read_log` loads a 60 s, 10 Hz, 640×480 log, beside the `mcap` package.

Usage: read_log_bench.py [LOG] [--runs N] [--bin TOUCHDOWN]

Without LOG it first writes one with the touchdown binary (a hover at 30 m that never finds
the pad: 600 frames in 60 s of simulated time). Everything runs in this one process, the
contenders interleaved, each timed N times; the best and the median are printed.

- touchdown, numeric: ``read_log(path)`` — every JSON channel to numpy columns.
- touchdown, all: the same and then ``log.images()`` — every frame to one uint8 array.
- mcap, iterate: the `mcap` package's reader over every message, ``json.loads`` of the JSON
  messages and a touch of each image message's bytes (the baseline the issue names).
- mcap, to arrays: the same, then what it takes to get what read_log gives: the JSON fields
  to numpy columns and the frames (protobuf decoded) stacked into one array.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

import touchdown

REPO = Path(__file__).resolve().parents[3]


def make_log(binary: str, out_dir: Path) -> Path:
    config = out_dir / "hover60.toml"
    config.write_text("[scenario]\ntimeout_s = 60\nstart_height_m = [30, 30]\n")
    path = out_dir / "hover60.mcap"
    print(f"writing {path} with {binary} sim (60 s simulated) ...", flush=True)
    subprocess.run([binary, "sim", "--config", str(config), "--seed", "1", "--log", str(path),
                    "--json"], check=False, stdout=subprocess.DEVNULL)
    if not path.is_file():
        sys.exit(f"{binary} did not write {path}")
    return path


def touchdown_numeric(path: Path):
    log = touchdown.read_log(path)
    return sum(len(t) for t in log.tables.values())


def touchdown_all(path: Path):
    log = touchdown.read_log(path)
    frames = log.images()
    return sum(len(t) for t in log.tables.values()), frames.shape


def mcap_iterate(path: Path):
    from mcap.reader import make_reader

    n = 0
    touched = 0
    with open(path, "rb") as f:
        for _, channel, message in make_reader(f).iter_messages():
            if channel.message_encoding == "json":
                json.loads(message.data)
                n += 1
            else:
                touched += message.data[-1]
    return n


def _flatten(value, prefix, out):
    if isinstance(value, dict):
        for k, v in value.items():
            _flatten(v, f"{prefix}.{k}" if prefix else k, out)
    elif isinstance(value, list):
        for i, v in enumerate(value):
            _flatten(v, f"{prefix}.{i}" if prefix else str(i), out)
    else:
        out[prefix] = value


def mcap_to_arrays(path: Path):
    from mcap.reader import make_reader
    from mcap_protobuf.decoder import DecoderFactory

    rows: dict = {}
    frames = []
    factory = DecoderFactory()
    decoders: dict = {}
    with open(path, "rb") as f:
        for schema, channel, message in make_reader(f).iter_messages():
            if channel.message_encoding == "json":
                flat: dict = {}
                _flatten(json.loads(message.data), "", flat)
                rows.setdefault(channel.topic, []).append(flat)
            elif channel.topic == "/camera/image":
                decode = decoders.get(schema.id)
                if decode is None:
                    decode = decoders[schema.id] = factory.decoder_for(
                        channel.message_encoding, schema)
                image = decode(message.data)
                px = np.frombuffer(image.data, np.uint8).reshape(image.height, image.step)
                frames.append(px[:, : image.width])
    tables = {}
    for topic, messages in rows.items():
        names = dict.fromkeys(k for m in messages for k in m)
        columns = {}
        for name in names:
            values = [m.get(name) for m in messages]
            if all(isinstance(v, (int, float, bool)) or v is None for v in values):
                columns[name] = np.array([np.nan if v is None else v for v in values])
            else:
                columns[name] = values
        tables[topic] = columns
    stacked = np.stack(frames)
    return sum(len(m) for m in rows.values()), stacked.shape


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("log", nargs="?", type=Path)
    parser.add_argument("--runs", type=int, default=5)
    parser.add_argument("--bin", default=os.environ.get(
        "TOUCHDOWN_BIN", str(Path(os.environ.get("CARGO_TARGET_DIR", REPO / "target"))
                             / "release" / "touchdown")))
    args = parser.parse_args()
    tmp = None
    path = args.log
    if path is None:
        tmp = tempfile.TemporaryDirectory()
        path = make_log(args.bin, Path(tmp.name))

    log = touchdown.read_log(path)
    size_mb = path.stat().st_size / 1e6
    print(f"{path}: {size_mb:.0f} MB, {log.recovered_messages} messages, "
          f"{log.image_count()} frames {log.image(0).shape}, "
          f"{len(log.tables)} JSON channels, {sum(len(t) for t in log.tables.values())} rows")
    del log

    contenders = [
        ("touchdown read_log (numeric)", touchdown_numeric),
        ("touchdown read_log + images()", touchdown_all),
        ("mcap iterate (json.loads, touch image bytes)", mcap_iterate),
        ("mcap to arrays (columns + decoded frames)", mcap_to_arrays),
    ]
    times: dict = {name: [] for name, _ in contenders}
    for _ in range(args.runs):
        for name, f in contenders:
            t0 = time.perf_counter()
            f(path)
            times[name].append(time.perf_counter() - t0)

    best = {name: min(v) for name, v in times.items()}
    print(f"\n{'':48} {'best s':>8} {'median s':>9}")
    for name, v in times.items():
        print(f"{name:48} {min(v):8.3f} {statistics.median(v):9.3f}")
    base = best["mcap iterate (json.loads, touch image bytes)"]
    full = best["mcap to arrays (columns + decoded frames)"]
    print()
    print(f"read_log, numeric channels:      {base / best['touchdown read_log (numeric)']:5.1f}× "
          f"faster than mcap iterate")
    print(f"read_log + images():             {base / best['touchdown read_log + images()']:5.1f}× "
          f"faster than mcap iterate, "
          f"{full / best['touchdown read_log + images()']:.1f}× faster than mcap to arrays")
    print(f"(cores: {os.cpu_count()}, load average {os.getloadavg()[0]:.1f})")
    if tmp is not None:
        tmp.cleanup()


if __name__ == "__main__":
    main()
