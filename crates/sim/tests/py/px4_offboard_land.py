#!/usr/bin/env python3
"""A pymavlink client written for PX4 SITL, run against touchdown's simulated vehicle.

It does what an offboard script does with PX4: waits for the autopilot's heartbeat, reads the
mode the way pymavlink does (mode_string_v10), checks the telemetry, is refused OFFBOARD
without a setpoint stream, streams velocity setpoints, switches to OFFBOARD with set_mode,
checks the acks (addressed to it), flies, commands MAV_CMD_NAV_LAND with NaN parameters, and
waits until the vehicle reports LANDING, ON_GROUND and disarmed.

Usage: px4_offboard_land.py --port PORT [--timeout SECONDS]
Prints a JSON summary with "ok": true and exits 0 when every step passed; exits 1 with the
failed step on stderr otherwise. Run by crates/sim/tests/mavlink_vehicle.rs.
"""

import os

# MAVLink 2 from the first packet (COMMAND_ACK's target fields are MAVLink 2 extensions).
os.environ.setdefault("MAVLINK20", "1")

import argparse  # noqa: E402
import json  # noqa: E402
import math  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402

from pymavlink import mavutil  # noqa: E402

ML = mavutil.mavlink
OUR_SYS, OUR_COMP = 255, 190  # a GCS
MASK_VEL_YAWRATE = 1479  # ignore position, acceleration, yaw: vx, vy, vz and yaw rate
HOME_LAT, HOME_LON = 47.397742, 8.545594


class Failed(Exception):
    pass


class Client:
    def __init__(self, port, timeout_s):
        self.deadline = time.monotonic() + timeout_s
        self.conn = mavutil.mavlink_connection(
            f"udpout:127.0.0.1:{port}", source_system=OUR_SYS, source_component=OUR_COMP
        )
        self.last = {}  # message type -> last message
        self.landed_states = []
        self.modes = []
        self.acks = []
        self.stream = None  # (vx, vy, vz, yaw_rate) to stream at 20 Hz, or None
        self.next_sp = 0.0
        self.setpoints_sent = 0
        self.t0 = time.monotonic()

    def check_deadline(self, what):
        if time.monotonic() > self.deadline:
            raise Failed(f"timed out waiting for {what}")

    def send_setpoint(self):
        vx, vy, vz, yr = self.stream
        self.conn.mav.set_position_target_local_ned_send(
            int((time.monotonic() - self.t0) * 1000),
            1,
            1,
            ML.MAV_FRAME_BODY_NED,
            MASK_VEL_YAWRATE,
            0, 0, 0,
            vx, vy, vz,
            0, 0, 0,
            0, yr,
        )
        self.setpoints_sent += 1

    def pump(self, until, what, timeout_s):
        """Reads messages (streaming setpoints if asked) until until() is true."""
        end = time.monotonic() + timeout_s
        while True:
            if until():
                return
            now = time.monotonic()
            if now > end:
                raise Failed(f"no {what} within {timeout_s} s")
            self.check_deadline(what)
            if self.stream is not None and now >= self.next_sp:
                self.send_setpoint()
                self.next_sp = now + 0.05
            msg = self.conn.recv_match(blocking=True, timeout=0.02)
            if msg is None:
                continue
            t = msg.get_type()
            if t == "BAD_DATA":
                raise Failed(f"pymavlink could not parse a packet: {msg}")
            if msg.get_srcSystem() != 1 or msg.get_srcComponent() != 1:
                raise Failed(f"message from {msg.get_srcSystem()}/{msg.get_srcComponent()}, not 1/1")
            self.last[t] = msg
            if t == "HEARTBEAT":
                mode = mavutil.mode_string_v10(msg)
                if not self.modes or self.modes[-1] != mode:
                    self.modes.append(mode)
            elif t == "EXTENDED_SYS_STATE":
                if not self.landed_states or self.landed_states[-1] != msg.landed_state:
                    self.landed_states.append(msg.landed_state)
            elif t == "COMMAND_ACK":
                self.acks.append(msg)

    def wait_ack(self, command):
        n = len(self.acks)
        found = []

        def got():
            found.extend(a for a in self.acks[n:] if a.command == command)
            return bool(found)

        self.pump(got, f"COMMAND_ACK for command {command}", 2.0)
        ack = found[0]
        if (ack.target_system, ack.target_component) != (OUR_SYS, OUR_COMP):
            raise Failed(
                f"ack for {command} addressed to {ack.target_system}/{ack.target_component}, "
                f"not to us ({OUR_SYS}/{OUR_COMP})"
            )
        return ack.result

    def heartbeat_mode(self):
        hb = self.last.get("HEARTBEAT")
        return None if hb is None else mavutil.mode_string_v10(hb)

    def armed(self):
        hb = self.last.get("HEARTBEAT")
        return hb is not None and bool(hb.base_mode & ML.MAV_MODE_FLAG_SAFETY_ARMED)


def run(port, timeout_s):
    c = Client(port, timeout_s)
    steps = []

    # 1. Hello, and the autopilot's heartbeat (udpout: we must speak first).
    while "HEARTBEAT" not in c.last:
        c.check_deadline("the vehicle's HEARTBEAT")
        c.conn.mav.heartbeat_send(ML.MAV_TYPE_GCS, ML.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        try:
            c.pump(lambda: "HEARTBEAT" in c.last, "HEARTBEAT", 1.0)
        except Failed:
            pass
    hb = c.last["HEARTBEAT"]
    if hb.autopilot != ML.MAV_AUTOPILOT_PX4 or hb.type != ML.MAV_TYPE_QUADROTOR:
        raise Failed(f"not a PX4 quadrotor: {hb}")
    if c.heartbeat_mode() != "LOITER" or not c.armed():
        raise Failed(f"expected armed LOITER (hovering start), got {c.heartbeat_mode()} armed={c.armed()}")
    c.conn.target_system, c.conn.target_component = 1, 1
    steps.append("heartbeat: PX4 quadrotor, armed, LOITER")

    # 2. The telemetry a PX4 onboard link streams.
    need = ["ATTITUDE", "LOCAL_POSITION_NED", "GLOBAL_POSITION_INT", "EXTENDED_SYS_STATE", "SYS_STATUS"]
    c.pump(lambda: all(n in c.last for n in need), "telemetry " + ", ".join(need), 3.0)
    g = c.last["GLOBAL_POSITION_INT"]
    if abs(g.lat * 1e-7 - HOME_LAT) > 1e-4 or abs(g.lon * 1e-7 - HOME_LON) > 1e-4:
        raise Failed(f"GLOBAL_POSITION_INT not at PX4 SITL's home: {g}")
    if c.last["EXTENDED_SYS_STATE"].landed_state != ML.MAV_LANDED_STATE_IN_AIR:
        raise Failed(f"hovering but {c.last['EXTENDED_SYS_STATE']}")
    steps.append(f"telemetry: relative_alt {g.relative_alt} mm")

    # 3. OFFBOARD without a setpoint stream: PX4 refuses.
    c.conn.set_mode("OFFBOARD")
    r = c.wait_ack(ML.MAV_CMD_DO_SET_MODE)
    if r != ML.MAV_RESULT_TEMPORARILY_REJECTED:
        raise Failed(f"OFFBOARD without setpoints: result {r}, want TEMPORARILY_REJECTED")
    steps.append("OFFBOARD refused without a stream")

    # 4. Stream for a second, then OFFBOARD.
    c.stream = (0.0, 0.0, 0.0, 0.0)
    start = time.monotonic()
    c.pump(lambda: time.monotonic() - start > 1.0, "one second of streaming", 2.0)
    c.conn.set_mode("OFFBOARD")
    r = c.wait_ack(ML.MAV_CMD_DO_SET_MODE)
    if r != ML.MAV_RESULT_ACCEPTED:
        raise Failed(f"OFFBOARD with setpoints: result {r}")
    c.pump(lambda: c.heartbeat_mode() == "OFFBOARD", "heartbeat in OFFBOARD", 2.5)
    steps.append("OFFBOARD accepted, heartbeat says OFFBOARD")

    # 5. Fly forward (north: heading 0) at 0.5 m/s.
    c.stream = (0.5, 0.0, 0.0, 0.0)
    start = time.monotonic()
    c.pump(lambda: time.monotonic() - start > 2.0, "two seconds of flight", 3.0)
    lp = c.last["LOCAL_POSITION_NED"]
    if not (0.3 < lp.vx < 0.7 and abs(lp.vy) < 0.15):
        raise Failed(f"not flying north at 0.5 m/s: {lp}")
    steps.append(f"flying: vx {lp.vx:.2f} m/s, x {lp.x:.2f} m")

    # 6. Land, parameters NaN as MAVSDK sends them.
    c.stream = None
    nan = math.nan
    c.conn.mav.command_long_send(1, 1, ML.MAV_CMD_NAV_LAND, 0, nan, nan, nan, nan, nan, nan, nan)
    r = c.wait_ack(ML.MAV_CMD_NAV_LAND)
    if r != ML.MAV_RESULT_ACCEPTED:
        raise Failed(f"NAV_LAND: result {r}")
    c.pump(lambda: c.heartbeat_mode() == "LAND", "heartbeat in LAND", 2.5)
    c.pump(
        lambda: ML.MAV_LANDED_STATE_ON_GROUND in c.landed_states and not c.armed(),
        "ON_GROUND and disarmed",
        12.0,
    )
    if ML.MAV_LANDED_STATE_LANDING not in c.landed_states:
        raise Failed(f"never reported LANDING: {c.landed_states}")
    steps.append(f"landed and disarmed; heartbeat mode {c.heartbeat_mode()}")
    return {
        "ok": True,
        "steps": steps,
        "modes": c.modes,
        "landed_states": c.landed_states,
        "setpoints_sent": c.setpoints_sent,
        "wall_s": round(time.monotonic() - c.t0, 2),
    }


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--port", type=int, required=True, help="the vehicle's UDP port on 127.0.0.1")
    ap.add_argument("--timeout", type=float, default=18.0, help="give up after this many seconds")
    args = ap.parse_args()
    try:
        summary = run(args.port, args.timeout)
    except Failed as e:
        print(f"FAIL: {e}", file=sys.stderr)
        return 1
    print(json.dumps(summary))
    return 0


if __name__ == "__main__":
    sys.exit(main())
