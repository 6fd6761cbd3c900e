"""The native half of the wheel: logs, simulation, campaigns, the detector and the tracker."""

from __future__ import annotations

import json
import math
import os
import shutil
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

import touchdown
from conftest import run_json

try:
    import tomllib
except ImportError:  # Python < 3.11
    tomllib = pytest.importorskip("tomli")


def without(d: dict, *keys) -> dict:
    return {k: v for k, v in d.items() if k not in keys}


# Wall-clock fields: everything else of a summary is deterministic for a seed.
WALL = ("wall_s", "frame_ms", "log")


@pytest.fixture(scope="module")
def log(sim_log):
    return touchdown.read_log(sim_log[0])


# ---------------------------------------------------------------------------------------------
# read_log: the run's numbers


def test_log_summary_is_the_printed_summary(sim_log, log):
    path, printed = sim_log
    assert log.complete and log.error is None
    # The log's summary is written before the log's own path is known.
    assert log.summary == without(printed, "log")
    assert log.seed == 3
    assert log.metadata["touchdown"]["seed"] == "3"
    assert log.metadata["touchdown"]["version"] == touchdown.__version__
    config = tomllib.loads(log.config)
    assert config["camera"]["width_px"] == 640
    assert Path(log.path) == path


def test_frame_counts_agree(log):
    frames = log.summary["frames"]
    assert frames > 20
    assert len(log.tables["/pipeline/input"]) == frames
    assert len(log.tables["/sim/truth"]) == frames
    assert len(log.tables["/pipeline/track"]) == frames
    assert log.image_count() == frames
    assert len(log.tables["/pipeline/phase"]) == len(log.summary["phases"])
    np.testing.assert_array_equal(log.image_times(), log.tables["/pipeline/input"].log_time_ns)


def test_summary_scores_recomputed_from_the_tables(log):
    """The scorer's numbers, from the logged truth, detections and track: the tables carry the
    same values the run was scored on."""
    s = log.summary
    truth = log.tables["/sim/truth"]
    det = log.tables["/pipeline/detection"]
    track = log.tables["/pipeline/track"]
    obs = log.tables["/pipeline/observation"]
    np.testing.assert_array_equal(truth["t_ns"], det["t_ns"])
    mask = truth["in_view"] & det["searched"]
    found = det["found"] & mask
    assert s["detection_rate"] == pytest.approx(found.sum() / mask.sum(), rel=1e-12)
    true_xy = np.stack([truth["centre_px.0"], truth["centre_px.1"]], axis=1)
    at = {t: i for i, t in enumerate(obs["t_ns"])}
    obs_xy = np.array([[obs["centre_px.0"][at[t]], obs["centre_px.1"][at[t]]]
                       for t in truth["t_ns"][found]])
    d2 = ((obs_xy - true_xy[found]) ** 2).sum(axis=1)
    assert s["detection_rmse_px"] == pytest.approx(math.sqrt(d2.mean()), rel=1e-9)
    status = np.array(track["status"])
    tracked = mask & (status != "uninitialised") & (status != "lost")
    track_xy = np.stack([track["centre_px.0"], track["centre_px.1"]], axis=1)
    d2 = ((track_xy[tracked] - true_xy[tracked]) ** 2).sum(axis=1)
    assert s["centroid_rmse_px"] == pytest.approx(math.sqrt(d2.mean()), rel=1e-9)


def test_column_types(log):
    inp = log.tables["/pipeline/input"]
    assert inp["t_ns"].dtype == np.int64 and inp["sequence"].dtype == np.int64
    assert inp["telemetry.armed"].dtype == np.bool_
    assert inp["telemetry.roll_rad"].dtype == np.float64
    assert inp["telemetry.velocity_body_mps.2"].dtype == np.float64
    assert isinstance(inp["telemetry.landed"], list) and inp["telemetry.landed"][0] == "in_air"
    assert inp.log_time_ns.dtype == np.int64
    np.testing.assert_array_equal(inp.log_time_ns, inp["t_ns"])
    det = log.tables["/pipeline/detection"]
    # Null when the frame was searched and found, a code otherwise.
    assert all(m is None or isinstance(m, str) for m in det["miss"])
    track = log.tables["/pipeline/track"]
    nis = track["nis"]
    assert nis.dtype == np.float64 and np.isnan(nis[0])  # null on the first frame
    assert "centre_px.0" in track and "centre_px" not in track
    cmd = log.tables["/pipeline/command"]
    kinds = cmd["command.kind"]
    vx = cmd["command.vx_mps"]
    # Fields of one enum variant are NaN in the rows of another.
    for k, v in zip(kinds, vx):
        assert (k == "velocity") == (not math.isnan(v))


def test_table_api(log):
    track = log.tables["/pipeline/track"]
    assert track.topic == "/pipeline/track"
    assert track.schema_name == "touchdown.TrackState"
    assert list(track) == track.keys() == list(track.columns)
    with pytest.raises(KeyError, match="centre_px.0"):
        track["centre_px"]
    with pytest.raises(KeyError, match="no field"):
        track["nope"]
    assert "Table(" in repr(track) and "Log(" in repr(log)
    assert set(log.tables) <= set(log.topics)
    assert {c["topic"]: c["count"] for c in log.channels}["/camera/image"] == log.image_count()


def test_to_pandas(log):
    pd = pytest.importorskip("pandas")
    track = log.tables["/pipeline/track"]
    df = track.to_pandas()
    assert isinstance(df, pd.DataFrame)
    assert df.shape == (len(track), len(track.keys()))
    assert df.index.name == "log_time_ns"
    np.testing.assert_array_equal(df["width_px"].to_numpy(), track["width_px"])
    assert list(df["status"]) == track["status"]


def _flatten(value, prefix=""):
    """The reference flattening, in Python: dotted names of every leaf."""
    if isinstance(value, dict):
        for k, v in value.items():
            yield from _flatten(v, f"{prefix}.{k}" if prefix else k)
    elif isinstance(value, list):
        for i, v in enumerate(value):
            yield from _flatten(v, f"{prefix}.{i}" if prefix else str(i))
    else:
        yield prefix, value


def test_same_messages_as_the_mcap_package(sim_log, log):
    """Every JSON field of every message, as the `mcap` package reads the file, equals the
    table's value; the per-topic counts agree; the frames' pixels agree."""
    from mcap.reader import make_reader

    counts: dict = {}
    rows: dict = {}
    times: dict = {}
    raw_frames = []
    with open(sim_log[0], "rb") as f:
        for schema, channel, message in make_reader(f).iter_messages():
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
            if channel.message_encoding == "json":
                rows.setdefault(channel.topic, []).append(dict(_flatten(json.loads(message.data))))
                times.setdefault(channel.topic, []).append(message.log_time)
            elif channel.topic == "/camera/image":
                raw_frames.append(message.data)
    assert counts == {c["topic"]: c["count"] for c in log.channels if c["count"]}
    assert sum(counts.values()) == log.recovered_messages
    assert set(rows) == set(log.tables)
    for topic, messages in rows.items():
        table = log.tables[topic]
        assert len(table) == len(messages)
        np.testing.assert_array_equal(table.log_time_ns, times[topic])
        names = {k for m in messages for k in m}
        for name in table.keys():
            column = table[name]
            for i, m in enumerate(messages):
                want = m.get(name)
                got = column[i]
                if isinstance(column, list):
                    assert got == want, (topic, name, i)
                elif want is None:
                    assert math.isnan(got), (topic, name, i)
                else:
                    assert got == want, (topic, name, i)
        # Every non-null leaf has its column (null-only parents of arrays have none).
        for name in names:
            if any(m.get(name) is not None for m in messages):
                assert name in table, (topic, name)
    # Frames: the mcap package's protobuf decoding, reshaped with numpy.
    try:
        from mcap_protobuf.decoder import DecoderFactory
    except ImportError:
        pytest.skip("mcap-protobuf-support is not installed")
    decoded = []
    with open(sim_log[0], "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for _, _, _, image in reader.iter_decoded_messages(topics=["/camera/image"]):
            assert image.encoding == "mono8"
            rows_ = np.frombuffer(image.data, np.uint8).reshape(image.height, image.step)
            decoded.append(rows_[:, : image.width])
    frames = log.images()
    assert frames.shape == (len(decoded), 480, 640) and frames.dtype == np.uint8
    for i in (0, len(decoded) // 2, len(decoded) - 1):
        np.testing.assert_array_equal(frames[i], decoded[i])
        np.testing.assert_array_equal(log.image(i), decoded[i])
    assert np.array_equal(frames, np.stack(decoded))


def test_images_on_demand(log):
    n = log.image_count()
    last = log.image(-1)
    assert last.shape == (480, 640) and last.dtype == np.uint8
    np.testing.assert_array_equal(last, log.image(n - 1))
    assert last.std() > 1  # a picture, not a blank
    with pytest.raises(IndexError):
        log.image(n)
    with pytest.raises(ValueError, match="no channel"):
        log.image(0, topic="/nope")
    with pytest.raises(ValueError, match="not an image channel"):
        log.images(topic="/pipeline/track")
    assert log.image_count("/nope") == 0


def test_truncated_log_reads_what_reached_the_disk(sim_log, log, tmp_path):
    data = sim_log[0].read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: int(len(data) * 0.6)])
    short = touchdown.read_log(cut)
    assert not short.complete
    assert isinstance(short.error, str) and short.error
    assert 0 < short.recovered_messages < log.recovered_messages
    assert short.summary is None  # written at the end
    assert short.config == log.config  # written first
    n = len(short.tables["/pipeline/input"])
    assert 0 < n < len(log.tables["/pipeline/input"])
    # What was recovered is the start of the full log, unchanged.
    np.testing.assert_array_equal(short.tables["/pipeline/input"]["t_ns"],
                                  log.tables["/pipeline/input"]["t_ns"][:n])
    frames = short.images()
    assert frames.shape[0] == short.image_count() > 0
    np.testing.assert_array_equal(frames[-1], log.image(short.image_count() - 1))
    # Only the magic: nothing recovered, but no exception.
    tiny = tmp_path / "tiny.mcap"
    tiny.write_bytes(data[:8])
    empty = touchdown.read_log(tiny)
    assert not empty.complete and empty.recovered_messages == 0 and empty.tables == {}


def _chunks_by_topics(path):
    """Every chunk (by MCAP's chunk index, in file order) with the topics of its messages and
    their count, by the message index records that follow it (a 16-byte entry per message)."""
    from mcap.reader import make_reader
    from mcap.records import MessageIndex
    from mcap.stream_reader import StreamReader

    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    out = []
    with open(path, "rb") as f:
        for chunk in sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset):
            f.seek(chunk.chunk_start_offset + chunk.chunk_length)
            topics, n = set(), 0
            for record in StreamReader(f, skip_magic=True).records:
                if not isinstance(record, MessageIndex):
                    break
                topics.add(summary.channels[record.channel_id].topic)
                n += len(record.records)
            out.append((chunk, topics, n))
    return out


def _flip(path, chunk, out):
    """One flipped byte in the middle of `chunk`'s compressed records, written to `out`."""
    data = bytearray(path.read_bytes())
    end = chunk.chunk_start_offset + chunk.chunk_length
    data[end - chunk.compressed_size // 2] ^= 0x01
    out.write_bytes(bytes(data))
    return out


def test_frames_have_chunks_of_their_own(sim_log):
    chunks = _chunks_by_topics(sim_log[0])
    framed = [t for _, t, _ in chunks if "/camera/image" in t]
    assert framed and all(t == {"/camera/image"} for t in framed)
    assert any("/pipeline/track" in t for _, t, _ in chunks)


def test_a_damaged_chunk_is_skipped_with_a_warning_and_the_rest_reads(sim_log, log, tmp_path):
    # A chunk of numbers: read_log opens it (frame chunks it leaves closed: see below).
    numbers = [(c, n) for c, t, n in _chunks_by_topics(sim_log[0]) if "/pipeline/input" in t]
    middle, lost = numbers[len(numbers) // 2]
    assert lost > 0
    bad = _flip(sim_log[0], middle, tmp_path / "flipped.mcap")
    with pytest.warns(RuntimeWarning, match="skipped 1 damaged chunk"):
        damaged = touchdown.read_log(bad)
    assert not damaged.complete and damaged.error is None
    assert damaged.recovered_messages == log.recovered_messages - lost
    [skipped] = damaged.skipped_chunks
    assert skipped["offset"] == middle.chunk_start_offset
    assert skipped["length"] == middle.chunk_length
    assert (skipped["start_time_ns"], skipped["end_time_ns"]) == (middle.message_start_time,
                                                                  middle.message_end_time)
    assert "CRC" in skipped["reason"] or "zstd" in skipped["reason"]
    # What follows the damage is there: the summary and the last frame's input.
    assert damaged.summary == log.summary
    assert (damaged.tables["/pipeline/input"]["t_ns"][-1]
            == log.tables["/pipeline/input"]["t_ns"][-1])
    assert log.skipped_chunks == []


def test_a_damaged_frame_chunk_shows_when_its_frames_are_decoded(sim_log, log, tmp_path):
    """read_log does not decompress the frames' chunks: the numbers are all there, and the
    damage is an error naming the chunk when its frames are asked for."""
    chunks = _chunks_by_topics(sim_log[0])
    framed = [(c, n) for c, t, n in chunks if t == {"/camera/image"}]
    middle, n = framed[len(framed) // 2]
    bad = _flip(sim_log[0], middle, tmp_path / "frames.mcap")
    damaged = touchdown.read_log(bad)
    assert damaged.complete and damaged.skipped_chunks == []
    assert damaged.recovered_messages == log.recovered_messages
    for topic, table in log.tables.items():
        np.testing.assert_array_equal(damaged.tables[topic].log_time_ns, table.log_time_ns)
    # The frames of that chunk: the first one's index among all frames.
    times = damaged.image_times()
    first = int(np.searchsorted(times, middle.message_start_time))
    with pytest.raises(ValueError, match=f"bytes {middle.chunk_start_offset}.*damaged"):
        damaged.image(first)
    with pytest.raises(ValueError, match="damaged"):
        damaged.images()
    # The others decode as before.
    np.testing.assert_array_equal(damaged.image(first + n), log.image(first + n))
    np.testing.assert_array_equal(damaged.image(0), log.image(0))


def test_bad_files_raise(tmp_path):
    with pytest.raises(FileNotFoundError, match="no log file"):
        touchdown.read_log(tmp_path / "missing.mcap")
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"this is not an MCAP file at all")
    with pytest.raises(ValueError, match="not an MCAP file"):
        touchdown.read_log(junk)
    with pytest.raises(TypeError):
        touchdown.read_log(42)


# ---------------------------------------------------------------------------------------------
# simulate


@pytest.fixture(scope="module")
def seed3():
    return touchdown.simulate(seed=3)


def test_simulate_is_deterministic_and_matches_the_binary(seed3, sim_log):
    again = touchdown.simulate(seed=3)
    assert without(seed3.summary, *WALL) == without(again.summary, *WALL)
    assert seed3.series.keys() == again.series.keys()
    for k, v in seed3.series.items():
        if isinstance(v, list):
            assert v == again.series[k], k
        else:
            np.testing.assert_array_equal(v, again.series[k], err_msg=k)
    # The wheel flies exactly what `touchdown sim` flew for the seed.
    assert without(seed3.summary, *WALL) == without(sim_log[1], *WALL)


def test_marker_seen_marks_the_frames_the_nested_marker_was_seen(seed3):
    from conftest import REPO
    assert not seed3.series["marker_seen"].any(), "the default pad has no marker"
    marked = touchdown.simulate(REPO / "configs" / "marker.toml", seed=3)
    s = marked.series
    assert marked.summary["landed"]
    seen = s["marker_seen"]
    assert seen.dtype == np.bool_ and seen.sum() > 3
    # Seen in the last metre, where the pad is large; and below where it fits in the view.
    assert (s["height_m"][seen] < 1.5).all()
    assert (seen & (s["height_m"] < 0.3)).any()


def test_series_are_the_run(seed3, log):
    s = seed3.series
    n = seed3.summary["frames"]
    assert all(len(v) == n for v in s.values())
    assert s["t_s"].dtype == np.float64 and np.all(np.diff(s["t_s"]) > 0)
    truth = log.tables["/sim/truth"]
    np.testing.assert_array_equal(s["north_m"], truth["position_ned_m.0"])
    np.testing.assert_array_equal(s["down_m"], truth["position_ned_m.2"])
    np.testing.assert_array_equal(s["height_m"], -truth["position_ned_m.2"])
    np.testing.assert_array_equal(s["yaw_rad"], truth["yaw_rad"])
    np.testing.assert_array_equal(s["vn_mps"], truth["velocity_ned_mps.0"])
    assert s["phase"] == log.tables["/pipeline/command"]["phase"]
    assert s["phase"][-1] == "landed" and seed3.summary["landed"]
    det = log.tables["/pipeline/detection"]["found"]
    np.testing.assert_array_equal(s["detected"], det)
    assert np.isnan(s["detect_x_px"][~det]).all() and not np.isnan(s["detect_x_px"][det]).any()
    cmd = log.tables["/pipeline/command"]
    np.testing.assert_array_equal(s["cmd_vx_mps"], cmd["command.vx_mps"])
    np.testing.assert_array_equal(s["cmd_yaw_rate_radps"], cmd["command.yaw_rate_radps"])
    track = log.tables["/pipeline/track"]
    live = np.isin(track["status"], ["locked", "coasting"])
    np.testing.assert_array_equal(s["track_x_px"][live], track["centre_px.0"][live])
    assert np.isnan(s["track_x_px"][~live]).all()


def test_an_override_takes_effect(seed3):
    slow = touchdown.simulate(seed=3, control__descent__max_speed_mps=0.4)
    assert slow.summary["landed"]
    assert slow.summary["time_s"] > seed3.summary["time_s"] + 1.0
    same = touchdown.simulate(seed=3, **{"control.descent.max_speed_mps": 0.4})
    assert without(same.summary, *WALL) == without(slow.summary, *WALL)


def test_bad_overrides_raise_naming_the_key():
    with pytest.raises(ValueError, match=r"control\.pid_x\.kpp.*unknown field `kpp`"):
        touchdown.simulate(seed=1, control__pid_x__kpp=0.5)
    with pytest.raises(ValueError, match="controll"):
        touchdown.simulate(seed=1, **{"controll.pid_x.kp": 0.5})
    with pytest.raises(ValueError, match="control.pid_x.kp"):
        touchdown.simulate(seed=1, control__pid_x__kp="fast")
    with pytest.raises(ValueError, match="kp"):
        touchdown.simulate(seed=1, control__pid_x__kp=-1.0)
    with pytest.raises(ValueError, match="scenario.timeout_s is a float"):
        touchdown.simulate(seed=1, scenario__timeout_s__x=1)
    with pytest.raises(ValueError, match="dotted"):
        touchdown.simulate(seed=1, **{"control..kp": 1})
    with pytest.raises(TypeError, match="cannot use"):
        touchdown.simulate(seed=1, control__pid_x__kp=object())
    with pytest.raises(ValueError, match="seed"):
        touchdown.simulate(seed=-1)
    with pytest.raises(FileNotFoundError, match="no config file"):
        touchdown.simulate("/nonexistent/touchdown.toml")


def test_config_file_text_and_int_for_float(tmp_path, seed3):
    cfg = tmp_path / "short.toml"
    cfg.write_text("[scenario]\ntimeout_s = 2\n")
    short = touchdown.simulate(cfg, seed=3)
    assert not short.summary["landed"] and short.summary["reason"] == "timed out"
    assert short.summary["frames"] == 20
    as_text = touchdown.simulate("[scenario]\ntimeout_s = 2\n", seed=3)
    assert without(as_text.summary, *WALL) == without(short.summary, *WALL)
    # An int where the config wants a float is accepted; None restores the default.
    whole = touchdown.simulate(seed=3, scenario__timeout_s=2)
    assert whole.summary["frames"] == 20
    default = touchdown.simulate(cfg, seed=3, scenario__timeout_s=None)
    assert without(default.summary, *WALL) == without(seed3.summary, *WALL)
    bad = tmp_path / "bad.toml"
    bad.write_text("[scenario]\ntimeout_ss = 2\n")
    with pytest.raises(ValueError, match=r"bad\.toml.*timeout_ss"):
        touchdown.simulate(bad)


def test_simulate_writes_a_log(tmp_path, seed3):
    path = tmp_path / "run.mcap"
    result = touchdown.simulate(seed=3, log=str(path))
    assert Path(result.log_path) == path and result.summary["log"] == str(path)
    back = touchdown.read_log(path)
    assert back.complete
    assert back.summary == without(result.summary, "log")
    assert without(back.summary, *WALL) == without(seed3.summary, *WALL)
    assert len(back.tables["/pipeline/input"]) == result.summary["frames"]


def _interrupt_after(code: str, seconds: float) -> tuple:
    """Runs `code` in a fresh interpreter, sends SIGINT after `seconds`, returns (returncode,
    stderr, time from the signal to the exit)."""
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    try:
        # Wait until it says it started, then give it time to be inside the Rust call.
        line = proc.stdout.readline()
        assert line.strip() == "started", line
        time.sleep(seconds)
        proc.send_signal(signal.SIGINT)
        t0 = time.monotonic()
        _, err = proc.communicate(timeout=60)
        return proc.returncode, err, time.monotonic() - t0
    finally:
        if proc.poll() is None:
            proc.kill()


LONG = "{'scenario.timeout_s': 60.0, 'scenario.start_height_m': [30.0, 30.0]}"


def test_ctrl_c_interrupts_simulate():
    code = textwrap.dedent(f"""
        import signal
        import touchdown
        # A child started from a background job inherits SIGINT ignored, and Python then never
        # turns it into KeyboardInterrupt: give it Python's own handler.
        signal.signal(signal.SIGINT, signal.default_int_handler)
        print("started", flush=True)
        try:
            touchdown.simulate(seed=1, **{LONG})
        except KeyboardInterrupt:
            print("interrupted", flush=True)
            raise SystemExit(7)
        raise SystemExit(0)
    """)
    rc, err, after = _interrupt_after(code, 1.5)
    assert rc == 7, err
    assert after < 3.0, f"{after:.1f} s from Ctrl-C to the end"


def test_ctrl_c_interrupts_a_campaign():
    code = textwrap.dedent(f"""
        import signal
        import touchdown
        # A child started from a background job inherits SIGINT ignored, and Python then never
        # turns it into KeyboardInterrupt: give it Python's own handler.
        signal.signal(signal.SIGINT, signal.default_int_handler)
        print("started", flush=True)
        try:
            touchdown.campaign(8, seed=1, workers=2, overrides={LONG})
        except KeyboardInterrupt:
            raise SystemExit(7)
        raise SystemExit(0)
    """)
    rc, err, after = _interrupt_after(code, 1.5)
    assert rc == 7, err
    assert after < 3.0, f"{after:.1f} s from Ctrl-C to the end"


# ---------------------------------------------------------------------------------------------
# campaign


COLUMNS = ["seed", "landed", "reason", "time_s", "error_x_m", "error_y_m", "error_m",
           "heading_error_deg", "centroid_rmse_px", "detection_rmse_px", "detection_rate",
           "touchdown_speed_over_pad_mps", "frames"]


def _same(a, b):
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    return a == b


@pytest.fixture(scope="module")
def campaign4():
    return touchdown.campaign(4, seed=5, workers=2)


def test_campaign_equals_sequential_simulations(campaign4):
    table = campaign4
    assert list(table) == COLUMNS
    assert table["seed"].dtype == np.int64 and table["landed"].dtype == np.bool_
    assert table["time_s"].dtype == np.float64 and isinstance(table["reason"], list)
    np.testing.assert_array_equal(table["seed"], [5, 6, 7, 8])
    for i in range(4):
        s = touchdown.simulate(seed=5 + i).summary
        for k in COLUMNS:
            want = s[k] if s[k] is not None else math.nan
            got = table[k][i]
            got = got.item() if hasattr(got, "item") else got
            assert _same(got, want), (i, k, got, want)


def test_campaign_stats_are_the_binarys(campaign4, touchdown_bin, tmp_path):
    printed = run_json([touchdown_bin, "campaign", "--episodes", "4", "--seed", "5",
                        "--workers", "2", "--json", "--out", tmp_path], tmp_path)
    stats = touchdown.campaign_stats(campaign4)
    # The binary's extra keys: wall time, its files, and how the run went (not in a table).
    assert set(stats) == set(printed) - {"wall_s", "csv", "png", "flown", "not_flown", "failed",
                                          "interrupted", "output_errors"}
    for k, v in stats.items():
        want = math.nan if printed[k] is None else printed[k]
        assert _same(v, want) or v == pytest.approx(want, rel=1e-12, abs=0), (k, v, want)
    # A DataFrame gives the same.
    pd = pytest.importorskip("pandas")
    assert touchdown.campaign_stats(pd.DataFrame(campaign4)).keys() == stats.keys()


def test_campaign_stats_by_hand():
    table = {"landed": [True, True, False], "error_x_m": [0.1, 0.3, 9.0],
             "error_y_m": [0.0, 0.0, 9.0], "error_m": [0.1, 0.3, 9.0],
             "heading_error_deg": [-1.0, 3.0, 50.0], "time_s": [10.0, 20.0, float("nan")]}
    s = touchdown.campaign_stats(table)
    assert s["episodes"] == 3 and s["landed"] == 2 and s["success_rate"] == pytest.approx(2 / 3)
    assert s["error_x_m_mean"] == pytest.approx(0.2) and s["error_x_m_std"] == pytest.approx(0.1)
    assert s["heading_error_deg_mean"] == pytest.approx(2.0)  # of |heading error|
    assert s["time_s_mean"] == pytest.approx(15.0) and s["time_s_std"] == pytest.approx(5.0)
    assert s["error_m_p95"] == pytest.approx(0.3)
    with pytest.raises(ValueError, match="error_y_m"):
        touchdown.campaign_stats({"landed": [True], "error_x_m": [0.1]})


def test_campaign_arguments_are_checked():
    with pytest.raises(ValueError, match="episodes"):
        touchdown.campaign(-1)
    with pytest.raises(ValueError, match="workers"):
        touchdown.campaign(1, workers=0)
    with pytest.raises(ValueError, match="kpp"):
        touchdown.campaign(1, overrides={"control.pid_x.kpp": 1.0})
    empty = touchdown.campaign(0)
    assert list(empty) == COLUMNS and len(empty["seed"]) == 0


# ---------------------------------------------------------------------------------------------
# Detector and PadTracker


@pytest.fixture(scope="module")
def detector():
    return touchdown.Detector()


def test_detector_finds_the_pad_in_a_rendered_frame(detector, log):
    frame = log.image(0)
    found = detector.detect(frame)
    assert found is not None and detector.last_miss is None
    # The pipeline's detection of that frame (a full-frame search, the same detector).
    obs = log.tables["/pipeline/observation"]
    assert obs["t_ns"][0] == 0
    assert found["centre_px"] == [obs["centre_px.0"][0], obs["centre_px.1"][0]]
    assert found["theta_deg"] == obs["theta_deg"][0]
    assert len(found["corners_px"]) == 4 and found["inliers"] >= 4
    assert found["width_px"] > 20 and found["height_px"] > 20
    rgb = np.repeat(frame[:, :, None], 3, axis=2)
    found_rgb = detector.detect(rgb)
    assert found_rgb["centre_px"] == pytest.approx(found["centre_px"], abs=1e-6)
    # A strided view is taken as the picture it shows.
    assert detector.detect(np.asfortranarray(frame))["centre_px"] == found["centre_px"]
    assert touchdown.Detector(kind="ORB").kind == "orb"


def test_detector_rejects_noise_and_bad_frames(detector):
    rng = np.random.default_rng(0)
    assert detector.detect(rng.integers(0, 255, (480, 640), dtype=np.uint8)) is None
    assert isinstance(detector.last_miss, str) and detector.last_miss
    assert isinstance(detector.last_miss_detail, str)
    assert detector.detect(np.zeros((480, 640), np.uint8)) is None
    assert detector.last_miss == "no_features"
    with pytest.raises(TypeError, match="uint8"):
        detector.detect(np.zeros((480, 640), np.float32))
    with pytest.raises(TypeError, match="numpy"):
        detector.detect([[0] * 64] * 64)
    with pytest.raises(ValueError, match="shape"):
        detector.detect(np.zeros((480, 640, 4), np.uint8))
    with pytest.raises(ValueError, match="shape"):
        detector.detect(np.zeros(640, np.uint8))
    with pytest.raises(ValueError, match="16"):
        detector.detect(np.zeros((4, 4), np.uint8))
    with pytest.raises(ValueError, match="unknown detector"):
        touchdown.Detector(kind="surf")
    with pytest.raises(FileNotFoundError):
        touchdown.Detector(template="/nonexistent/pad.png")
    with pytest.raises(ValueError, match="side_m"):
        touchdown.Detector(side_m=-1)


def test_tracker_replays_the_logged_track(log):
    """The paper tracker, fed the logged detections frame by frame, gives the logged track."""
    obs = log.tables["/pipeline/observation"]
    track = log.tables["/pipeline/track"]
    by_t = {t: i for i, t in enumerate(obs["t_ns"])}
    tracker = touchdown.PadTracker("paper")
    for k, t in enumerate(track["t_ns"]):
        i = by_t.get(t)
        o = None
        if i is not None:
            o = {"centre_px": [obs["centre_px.0"][i], obs["centre_px.1"][i]],
                 "width_px": obs["width_px"][i], "height_px": obs["height_px"][i],
                 "theta_deg": obs["theta_deg"][i]}
        state = tracker.step(int(t), o)
        assert state["status"] == track["status"][k], k
        assert state["centre_px"] == [track["centre_px.0"][k], track["centre_px.1"][k]], k
        assert state["theta_deg"] == track["theta_deg"][k]


def test_tracker_states_and_bad_input():
    tracker = touchdown.PadTracker()
    assert tracker.step(0)["status"] == "uninitialised"
    o = {"centre_px": [320.0, 240.0], "width_px": 50.0, "height_px": 50.0, "theta_deg": 0.0}
    s = tracker.step(100_000_000, o)
    assert s["status"] == "locked" and s["centre_px"] == [320.0, 240.0]
    assert tracker.step(200_000_000, None)["status"] == "coasting"
    assert tracker.step(2_000_000_000, None)["status"] == "lost"
    tracker.reset()
    assert tracker.step(0)["status"] == "uninitialised"
    with pytest.raises(ValueError, match="width_px"):
        tracker.step(0, {"centre_px": [1.0, 2.0], "height_px": 1.0, "theta_deg": 0.0})
    with pytest.raises(TypeError, match="dict"):
        tracker.step(0, [1, 2, 3])
    with pytest.raises(ValueError, match="t_ns"):
        tracker.step(-5)
    with pytest.raises(ValueError, match="preset"):
        touchdown.PadTracker("fast")
    assert touchdown.PadTracker("responsive").step(0, o)["status"] == "locked"


def test_version_and_exports():
    assert touchdown.__version__.count(".") == 2
    for name in ("read_log", "simulate", "campaign", "campaign_stats", "Detector", "PadTracker",
                 "Log", "Table", "SimResult"):
        assert getattr(touchdown, name).__doc__, name
