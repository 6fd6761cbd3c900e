"""touchdown.campaign at absurd sizes: a ValueError up front, Ctrl-C within 2 s, bounded memory."""

from __future__ import annotations

import signal
import subprocess
import sys
import textwrap
import time

import pytest

import touchdown

LIMIT = 10_000_000
SHORT = "{'scenario.start_height_m': [2.0, 2.0], 'scenario.start_offset_m': [0.3, 0.6]}"


@pytest.mark.parametrize("episodes", [LIMIT + 1, 10**9, 10**12, 10**40])
def test_absurd_sizes_raise_value_error_naming_the_limit(episodes):
    t0 = time.monotonic()
    with pytest.raises(ValueError, match="10000000") as raised:
        touchdown.campaign(episodes)
    assert "touchdown campaign" in str(raised.value)
    # Refused before anything is allocated or flown.
    assert time.monotonic() - t0 < 1.0


def test_other_bad_sizes():
    with pytest.raises(ValueError, match="≥ 0"):
        touchdown.campaign(-(10**40))
    with pytest.raises(TypeError, match="int"):
        touchdown.campaign(1.5)


def test_ctrl_c_stops_a_campaign_at_the_limit_within_2_s_in_bounded_memory():
    # The old code allocated a slot for every episode before the first flight (2.4 GB for
    # 10**7); now rows are kept only as episodes finish.
    code = textwrap.dedent(f"""
        import resource, signal, sys
        import touchdown
        # A child started from a background job inherits SIGINT ignored: give it Python's.
        signal.signal(signal.SIGINT, signal.default_int_handler)
        print("started", flush=True)
        try:
            touchdown.campaign({LIMIT}, seed=1, workers=2, overrides={SHORT})
        finally:
            print(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss, flush=True)
    """)
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "started"
        time.sleep(1.5)
        assert proc.poll() is None, proc.stderr.read()
        proc.send_signal(signal.SIGINT)
        t0 = time.monotonic()
        out, err = proc.communicate(timeout=30)
        after = time.monotonic() - t0
    finally:
        if proc.poll() is None:
            proc.kill()
    assert "KeyboardInterrupt" in err, err
    assert proc.returncode != 0
    assert after < 2.0, f"{after:.2f} s from Ctrl-C to the end"
    peak_mb = int(out.split()[-1]) / 1024
    assert peak_mb < 1024, f"peak RSS {peak_mb:.0f} MB"
