"""A minimal MAVLink vehicle written with pymavlink, to test our link against a peer that
nobody on this project wrote.

It streams PX4-like telemetry (HEARTBEAT, ATTITUDE, LOCAL_POSITION_NED, EXTENDED_SYS_STATE,
SYS_STATUS, DISTANCE_SENSOR, one STATUSTEXT), answers COMMAND_LONG with COMMAND_ACK (and
obeys DO_SET_MODE, NAV_LAND, ARM_DISARM), and prints every message it decodes as one JSON
line on stdout, then a summary line with pymavlink's signing counters.

    python vehicle.py --connect udpout:127.0.0.1:PORT   # our link listens (udpin)
    python vehicle.py --connect udpin:127.0.0.1:0       # our link sends to us (udpout)
    options: --duration S, --key HEX (MAVLink 2 signing, pymavlink's setup_signing),
             --autopilot px4|ardupilot
"""

import argparse
import json
import math
import os
import sys
import time

# MAVLink 2 for everything we send (pymavlink defaults to MAVLink 1).
os.environ["MAVLINK20"] = "1"

from pymavlink import mavutil  # noqa: E402

# The values the Rust test expects.
ROLL, PITCH, YAW = 0.1, -0.2, 1.5
POS = (1.0, 2.0, -3.0)
VEL = (1.0, 0.0, 0.5)
RANGE_CM = (10, 1200, 350)
VOLTAGE_MV, CURRENT_CA, REMAINING = 15800, 1234, 77
STATUS_TEXT = "touchdown interop"


def jsonable(v):
    if isinstance(v, float) and math.isnan(v):
        return "NaN"
    if isinstance(v, (bytes, bytearray)):
        return v.hex()
    if isinstance(v, list):
        return [jsonable(x) for x in v]
    return v


def emit(obj):
    print(json.dumps(obj), flush=True)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--connect", required=True)
    ap.add_argument("--duration", type=float, default=3.0)
    ap.add_argument("--key", default=None)
    ap.add_argument("--autopilot", default="px4", choices=["px4", "ardupilot"])
    args = ap.parse_args()

    m = mavutil.mavlink_connection(
        args.connect, source_system=1, source_component=1, dialect="common"
    )
    if args.key:
        m.setup_signing(bytes.fromhex(args.key), sign_outgoing=True)
    emit({"event": "ready", "port": m.port.getsockname()[1]})

    px4 = args.autopilot == "px4"
    mav = m.mav
    autopilot = (
        mavutil.mavlink.MAV_AUTOPILOT_PX4 if px4 else mavutil.mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA
    )
    custom_mode = (3 << 16) if px4 else 5  # POSCTL / LOITER
    armed = False
    t0 = time.time()
    next_at = {"hb": t0, "att": t0, "pos": t0, "ext": t0, "sys": t0, "dist": t0}
    periods = {"hb": 0.1, "att": 0.05, "pos": 0.05, "ext": 0.2, "sys": 0.5, "dist": 0.1}
    text_sent = False
    counts = {}
    # With udpin we can only answer once our link has spoken.
    can_send = lambda: not args.connect.startswith("udpin") or len(m.clients) > 0

    while time.time() - t0 < args.duration:
        now = time.time()
        boot_ms = int((now - t0) * 1000)
        if can_send():
            for k in next_at:
                if now < next_at[k]:
                    continue
                next_at[k] = now + periods[k]
                if k == "hb":
                    base = mavutil.mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
                    if armed:
                        base |= mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED
                    mav.heartbeat_send(
                        mavutil.mavlink.MAV_TYPE_QUADROTOR, autopilot, base, custom_mode,
                        mavutil.mavlink.MAV_STATE_ACTIVE,
                    )
                elif k == "att":
                    mav.attitude_send(boot_ms, ROLL, PITCH, YAW, 0.01, 0.02, 0.03)
                elif k == "pos":
                    mav.local_position_ned_send(boot_ms, *POS, *VEL)
                elif k == "ext":
                    mav.extended_sys_state_send(0, mavutil.mavlink.MAV_LANDED_STATE_IN_AIR)
                elif k == "sys":
                    mav.sys_status_send(0, 0, 0, 250, VOLTAGE_MV, CURRENT_CA, REMAINING,
                                        0, 0, 0, 0, 0, 0)
                elif k == "dist":
                    mav.distance_sensor_send(boot_ms, RANGE_CM[0], RANGE_CM[1], RANGE_CM[2],
                                             mavutil.mavlink.MAV_DISTANCE_SENSOR_LASER, 0,
                                             mavutil.mavlink.MAV_SENSOR_ROTATION_PITCH_270, 0)
            if not text_sent:
                mav.statustext_send(mavutil.mavlink.MAV_SEVERITY_INFO, STATUS_TEXT.encode())
                text_sent = True

        msg = m.recv_msg()
        if msg is None:
            time.sleep(0.001)
            continue
        kind = msg.get_type()
        counts[kind] = counts.get(kind, 0) + 1
        record = {
            "event": "rx",
            "t": time.time() - t0,
            "type": kind,
            "src": [msg.get_srcSystem(), msg.get_srcComponent()],
            "signed": bool(getattr(msg, "_signed", False)),
        }
        if kind == "BAD_DATA":
            record["reason"] = str(msg.reason)
        else:
            record["fields"] = {k: jsonable(v) for k, v in msg.to_dict().items()}
        emit(record)

        if kind == "COMMAND_LONG":
            result = mavutil.mavlink.MAV_RESULT_ACCEPTED
            if msg.command == mavutil.mavlink.MAV_CMD_DO_SET_MODE:
                if px4:
                    custom_mode = (int(msg.param2) << 16) | (int(msg.param3) << 24)
                else:
                    custom_mode = int(msg.param2)
            elif msg.command == mavutil.mavlink.MAV_CMD_NAV_LAND:
                custom_mode = ((4 << 16) | (6 << 24)) if px4 else 9
            elif msg.command == mavutil.mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
                armed = msg.param1 == 1.0
            else:
                result = mavutil.mavlink.MAV_RESULT_UNSUPPORTED
            mav.command_ack_send(msg.command, result)

    s = mav.signing
    emit({
        "event": "done",
        "counts": counts,
        "signing": {
            "goodsig": s.goodsig_count,
            "badsig": s.badsig_count,
            "unsigned": s.unsigned_count,
            "reject": s.reject_count,
        },
    })


if __name__ == "__main__":
    sys.exit(main())
