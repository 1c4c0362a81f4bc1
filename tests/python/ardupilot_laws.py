"""pymavlink flies one scripted law against `quadapt sitl --vehicle ardupilot`
as it was flown against ArduPilot Copter's own SITL for the calibration:
the paper's figure-eight (omega = 1), setpoints at 50 Hz in LOCAL_NED,
e(t) over the last `--measure` seconds of `--duration`.

Laws: posvel, posvelacc, kinematic, vel:K (v_d + K e), velacc:K (v_d + K e
with a_d in the acceleration fields).

Usage: ardupilot_laws.py --port PORT --law LAW (PORT 0: the OS chooses; stderr's first line names it) [--duration 60] [--measure 30]
Prints one JSON line {"law", "rms", "max"}; exits non-zero on a failure.
"""

import argparse
import json
import math
import os
import sys
import time

os.environ["MAVLINK20"] = "1"
from pymavlink import mavutil  # noqa: E402

from scripted_laws import enu_to_ned, fail, reference, send_law  # noqa: E402

mav = mavutil.mavlink
GUIDED = 4


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--port", type=int, required=True)
    ap.add_argument("--law", required=True)
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--measure", type=float, default=30.0)
    a = ap.parse_args()
    m = mavutil.mavlink_connection(f"udpin:127.0.0.1:{a.port}", source_system=245, source_component=190)
    # --port 0: the OS picks the port; the test reads it here and points the vehicle at it.
    host, bound = m.port.getsockname()[:2]
    print(f"client bound on {host}:{bound}", file=sys.stderr, flush=True)
    local = [None]

    def pump(seconds):
        end = time.monotonic() + seconds
        while True:
            msg = m.recv_match(blocking=True, timeout=max(0.0, min(0.005, end - time.monotonic())))
            if msg is not None and msg.get_type() == "LOCAL_POSITION_NED":
                local[0] = msg
            if time.monotonic() >= end:
                return

    def command(cmd, *params):
        p = list(params) + [0.0] * (7 - len(params))
        for attempt in range(4):
            m.mav.command_long_send(1, 1, cmd, attempt, *p)
            end = time.monotonic() + 0.5
            while time.monotonic() < end:
                msg = m.recv_match(type="COMMAND_ACK", blocking=True, timeout=0.05)
                if msg is not None and msg.command == cmd:
                    return msg.result
        return None

    if m.wait_heartbeat(timeout=5) is None:
        fail("no HEARTBEAT")
    m.mav.request_data_stream_send(1, 1, mav.MAV_DATA_STREAM_POSITION, 50, 1)
    m.mav.request_data_stream_send(1, 1, mav.MAV_DATA_STREAM_EXTRA1, 50, 1)
    if command(mav.MAV_CMD_DO_SET_MODE, 1, GUIDED) != mav.MAV_RESULT_ACCEPTED:
        fail("GUIDED")
    if command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1) != mav.MAV_RESULT_ACCEPTED:
        fail("arm")
    if command(mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 1.0) != mav.MAV_RESULT_ACCEPTED:
        fail("take-off")
    pump(4.0)
    # To the figure-eight's start and settle there, as the calibration flights did.
    start, _, _ = reference(0.0)
    n, e, d = enu_to_ned(start[:3])
    yaw_ned = math.pi / 2 - start[3]
    end = time.monotonic() + 8.0
    while time.monotonic() < end:
        m.mav.set_position_target_local_ned_send(0, 1, 1, mav.MAV_FRAME_LOCAL_NED, 0x09F8, n, e, d, 0, 0, 0, 0, 0, 0, yaw_ned, 0)
        pump(0.02)
    law = a.law
    t0 = time.monotonic()
    sq, count, worst = 0.0, 0, 0.0
    k = 0
    while True:
        t = time.monotonic() - t0
        if t >= a.duration:
            break
        p, v, acc = reference(t)
        lp = local[0]
        x = [lp.y, lp.x, -lp.z]
        att = m.messages.get("ATTITUDE")
        psi = math.pi / 2 - att.yaw if att is not None else 0.0
        err = [p[i] - x[i] for i in range(3)] + [math.atan2(math.sin(p[3] - psi), math.cos(p[3] - psi))]
        en = math.sqrt(sum(x * x for x in err))
        if t >= a.duration - a.measure:
            sq += en * en
            count += 1
            worst = max(worst, en)
        send_law(m, law, p, v, acc, err)
        k += 1
        pump(max(0.0, t0 + k * 0.02 - time.monotonic()))
    rms = math.sqrt(sq / count) if count else float("nan")
    print(json.dumps({"law": law, "rms": rms, "max": worst}), flush=True)


if __name__ == "__main__":
    main()
