"""pymavlink drives `quadapt sitl --vehicle ardupilot` and checks Copter's
conventions: autopilot id, custom_mode = mode number, GUIDED take-off with
the height in param7, velocity commands that stop after GUID_TIMEOUT, the
frames Copter accepts, LAND and disarm.

Usage: sitl_pymavlink_ardupilot.py --port PORT (0: the OS chooses; the first stderr line says)
Prints one JSON line with the measurements; exits non-zero on any failure.
"""

import argparse
import json
import os
import sys
import time

os.environ["MAVLINK20"] = "1"
from pymavlink import mavutil  # noqa: E402

mav = mavutil.mavlink
RESULT = {}
STABILIZE, GUIDED, LOITER, LAND, BRAKE = 0, 4, 5, 9, 17
VEL_MASK = 0x0DC7  # velocity only


def fail(msg):
    print(f"FAIL: {msg}", file=sys.stderr, flush=True)
    print(json.dumps(RESULT), flush=True)
    sys.exit(1)


def check(cond, msg):
    if not cond:
        fail(msg)


class Client:
    def __init__(self, port):
        self.m = mavutil.mavlink_connection(
            f"udpin:127.0.0.1:{port}", source_system=245, source_component=190
        )
        # First stderr line: where it listens (--port 0: the OS chose).
        host, bound = self.m.port.getsockname()[:2]
        print(f"client bound on {host}:{bound}", file=sys.stderr, flush=True)
        self.local = None
        self.statustexts = []

    def recv(self, timeout=0.01):
        msg = self.m.recv_match(blocking=True, timeout=timeout)
        if msg is not None:
            if msg.get_type() == "LOCAL_POSITION_NED":
                self.local = msg
            elif msg.get_type() == "STATUSTEXT":
                self.statustexts.append(msg.text)
        return msg

    def wait(self, pred, timeout, what):
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            msg = self.recv()
            if msg is not None and pred(msg):
                return msg
        fail(f"timed out waiting for {what}")

    def pump(self, seconds):
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.recv()

    def command(self, cmd, *params):
        p = list(params) + [0.0] * (7 - len(params))
        for attempt in range(4):
            self.m.mav.command_long_send(1, 1, cmd, attempt, *p)
            end = time.monotonic() + 0.5
            while time.monotonic() < end:
                msg = self.recv()
                if msg is not None and msg.get_type() == "COMMAND_ACK" and msg.command == cmd:
                    return msg.result
        return None

    def set_mode(self, number):
        return self.command(mav.MAV_CMD_DO_SET_MODE, 1, number)

    def mode(self):
        hb = self.wait(lambda m: m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 1, 3.0, "HEARTBEAT")
        return hb

    def velocity(self, vn, ve, vd, frame=mav.MAV_FRAME_LOCAL_NED):
        self.m.mav.set_position_target_local_ned_send(0, 1, 1, frame, VEL_MASK, 0, 0, 0, vn, ve, vd, 0, 0, 0, 0, 0)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--port", type=int, required=True)
    c = Client(ap.parse_args().port)

    hb = c.mode()
    check(hb.autopilot == mav.MAV_AUTOPILOT_ARDUPILOTMEGA, f"autopilot {hb.autopilot}")
    check(hb.custom_mode == STABILIZE, f"boot mode {hb.custom_mode}")
    # REQUEST_DATA_STREAM (ArduPilot's stream groups): position at 20 Hz.
    c.m.mav.request_data_stream_send(1, 1, mav.MAV_DATA_STREAM_POSITION, 20, 1)
    c.pump(0.3)
    # Counted against the vehicle's own clock (time_boot_ms), first stamp to
    # last, so a starved test process measures the vehicle's schedule.
    stamps = []
    end = time.monotonic() + 2.0
    while time.monotonic() < end:
        msg = c.recv()
        if msg is not None and msg.get_type() == "LOCAL_POSITION_NED":
            stamps.append(msg.time_boot_ms / 1e3)
    check(len(stamps) > 2 and stamps[-1] - stamps[0] > 1.0, f"LOCAL_POSITION_NED stamps {stamps}")
    hz = (len(stamps) - 1) / (stamps[-1] - stamps[0])
    RESULT["position_rate_hz"] = hz
    check(17 <= hz <= 23, f"LOCAL_POSITION_NED at {hz:.2f} Hz after REQUEST_DATA_STREAM")

    check(c.set_mode(GUIDED) == mav.MAV_RESULT_ACCEPTED, "GUIDED")
    check(c.mode().custom_mode == GUIDED, "HEARTBEAT shows GUIDED (4)")
    r = c.command(mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 3.0)
    check(r == mav.MAV_RESULT_FAILED, f"take-off while disarmed: {r}")
    check(c.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mav.MAV_RESULT_ACCEPTED, "arm")
    check(c.command(mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 3.0) == mav.MAV_RESULT_ACCEPTED, "take-off")
    c.wait(lambda m: m.get_type() == "LOCAL_POSITION_NED" and m.z < -2.85, 10.0, "3 m")
    c.pump(1.0)
    check(abs(c.local.z + 3.0) < 0.15, f"hover at z = {c.local.z}")
    check(c.mode().custom_mode == GUIDED, "still GUIDED after take-off")

    # One velocity command, then silence: Copter flies GUID_TIMEOUT (3 s), then stops.
    c.velocity(1.0, 0.0, 0.0)
    t0 = time.monotonic()
    c.wait(lambda m: m.get_type() == "LOCAL_POSITION_NED" and m.vx > 0.9, 2.0, "moving north")
    c.pump(max(0.0, 2.5 - (time.monotonic() - t0)))
    check(c.local.vx > 0.8, f"stopped before GUID_TIMEOUT: vx {c.local.vx}")
    c.wait(lambda m: m.get_type() == "LOCAL_POSITION_NED" and m.vx < 0.5, 3.0, "stop after GUID_TIMEOUT")
    RESULT["guided_stop_after_s"] = time.monotonic() - t0
    check(3.0 <= RESULT["guided_stop_after_s"] <= 4.5, f"stopped after {RESULT['guided_stop_after_s']:.2f} s")

    # Body frames rotate by heading: the vehicle faces east (NED yaw 90 deg), forward is east.
    end = time.monotonic() + 3.0
    while time.monotonic() < end:
        c.velocity(1.0, 0.0, 0.0, frame=mav.MAV_FRAME_BODY_OFFSET_NED)
        c.pump(0.05)
    check(c.local.vy > 0.8 and abs(c.local.vx) < 0.2, f"BODY_OFFSET_NED forward: {c.local.vx}, {c.local.vy}")
    c.statustexts.clear()
    c.velocity(1.0, 0.0, 0.0, frame=mav.MAV_FRAME_LOCAL_ENU)
    c.pump(0.3)
    check(any("frame" in t for t in c.statustexts), f"LOCAL_ENU not refused: {c.statustexts}")

    check(c.set_mode(LAND) == mav.MAV_RESULT_ACCEPTED, "LAND")
    check(c.mode().custom_mode == LAND, "HEARTBEAT shows LAND (9)")
    c.wait(lambda m: m.get_type() == "HEARTBEAT" and not m.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED,
           15.0, "disarm after landing")
    check(abs(c.local.z) < 0.1, f"landed at z = {c.local.z}")
    check(c.set_mode(6) == mav.MAV_RESULT_TEMPORARILY_REJECTED, "RTL is not available here")
    print(json.dumps(RESULT), flush=True)


if __name__ == "__main__":
    main()
