"""pymavlink flies scripted laws along the paper's figure-eight (omega = 1)
against a real autopilot (PX4 in OFFBOARD, ArduPilot Copter in GUIDED) or
`quadapt sitl`, one after the other on the same vehicle: the calibration
flights of `sitl/px4-sih.toml` and `sitl/ardupilot-copter.toml`.

Each law starts from hover at the figure-eight's first pose (held with a
position setpoint for --settle seconds) and flies --duration seconds of
setpoints at 50 Hz in LOCAL_NED. Laws:
  posvel      the autopilot's position controller, position + velocity
  posvelacc   position + velocity + acceleration
  kinematic   the paper's kinematic law as velocity setpoints
  vel:K       v_d + K e
  velacc:K    v_d + K e with a_d in the acceleration fields

Usage: scripted_laws.py --autopilot px4|ardupilot --port PORT --laws L1,L2
       [--duration 60] [--settle 8] [--arm-timeout 90]
Prints one JSON line per law: {"law", "whole", "first10", "last30", "max",
"windows": [rms of each 10 s]}; exits non-zero on a failure.
"""

import argparse
import json
import math
import os
import sys
import time

os.environ["MAVLINK20"] = "1"
from pymavlink import mavutil  # noqa: E402

mav = mavutil.mavlink
RHO, CX, CY, CZ, YS, ZA, YA = 1.75, 0.1, -0.2, 1.0, 1.25, 0.5, math.pi / 6


def reference(t):
    """Eq. 31 in the paper's frame (ENU, yaw CCW), relative to home: pose, velocity, acceleration."""
    s, c = math.sin(t), math.cos(t)
    sh, ch = math.sin(0.5 * t), math.cos(0.5 * t)
    ry = YS * RHO
    pose = [RHO * s + CX, ry * ch + CY, CZ + ZA * s, YA * s]
    vel = [RHO * c, -0.5 * ry * sh, ZA * c, YA * c]
    acc = [-RHO * s, -0.25 * ry * ch, -ZA * s, -YA * s]
    return pose, vel, acc


def enu_to_ned(v):
    return [v[1], v[0], -v[2]]


def send_law(m, law, p, v, acc, err):
    """One setpoint of a scripted law: reference pose p (local ENU, yaw CCW),
    velocity v, acceleration acc, pose error err."""
    gain = float(law.split(":")[1]) if ":" in law else 0.0
    if law in ("posvel", "posvelacc"):
        mask = 0x09C0 if law == "posvel" else 0x0800  # yaw rate ignored (and acceleration for posvel)
        pn, pe, pd = enu_to_ned(p[:3])
        vn, ve, vd = enu_to_ned(v[:3])
        an, ae, ad = enu_to_ned(acc[:3])
        m.mav.set_position_target_local_ned_send(0, 1, 1, mav.MAV_FRAME_LOCAL_NED, mask, pn, pe, pd, vn, ve, vd, an, ae, ad, math.pi / 2 - p[3], 0)
        return
    if law == "kinematic":
        cmd = [v[i] + 1.2 * math.tanh(1.2 * err[i]) for i in range(4)]
    else:
        cmd = [v[i] + gain * err[i] for i in range(4)]
    vn, ve, vd = enu_to_ned(cmd[:3])
    if law.startswith("velacc"):
        an, ae, ad = enu_to_ned(acc[:3])
        mask = 0x0407  # velocity, acceleration and yaw rate
    else:
        an, ae, ad = 0.0, 0.0, 0.0
        mask = 0x05C7  # velocity and yaw rate
    m.mav.set_position_target_local_ned_send(0, 1, 1, mav.MAV_FRAME_LOCAL_NED, mask, 0, 0, 0, vn, ve, vd, an, ae, ad, 0, -cmd[3])


def fail(msg):
    print(f"FAIL: {msg}", file=sys.stderr, flush=True)
    sys.exit(1)


def say(msg):
    print(f"# {msg}", file=sys.stderr, flush=True)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--autopilot", choices=["px4", "ardupilot"], required=True)
    ap.add_argument("--port", type=int, required=True)
    ap.add_argument("--laws", required=True)
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--settle", type=float, default=8.0)
    ap.add_argument("--arm-timeout", type=float, default=90.0)
    a = ap.parse_args()
    px4 = a.autopilot == "px4"
    m = mavutil.mavlink_connection(f"udpin:127.0.0.1:{a.port}", source_system=1, source_component=191)
    local = [None]
    home = [None]

    def pump(seconds):
        end = time.monotonic() + seconds
        while True:
            msg = m.recv_match(blocking=True, timeout=max(0.0, min(0.005, end - time.monotonic())))
            if msg is not None:
                if msg.get_type() == "LOCAL_POSITION_NED":
                    local[0] = msg
                elif msg.get_type() == "STATUSTEXT":
                    say(f"autopilot: {msg.text}")
            if time.monotonic() >= end:
                return

    def command(cmd, *params):
        p = list(params) + [0.0] * (7 - len(params))
        for attempt in range(4):
            m.mav.command_long_send(1, 1, cmd, attempt, *p)
            end = time.monotonic() + 0.5
            while time.monotonic() < end:
                msg = m.recv_match(blocking=True, timeout=0.05)
                if msg is None:
                    continue
                if msg.get_type() == "LOCAL_POSITION_NED":
                    local[0] = msg
                elif msg.get_type() == "COMMAND_ACK" and msg.command == cmd:
                    return msg.result
        return None

    def hold_at(pose_rel, seconds):
        """Position setpoint at a pose relative to home (ENU, yaw CCW)."""
        n, e, d = enu_to_ned([pose_rel[i] + home[0][i] for i in range(3)])
        yaw_ned = math.pi / 2 - pose_rel[3]
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            m.mav.set_position_target_local_ned_send(0, 1, 1, mav.MAV_FRAME_LOCAL_NED, 0x09F8, n, e, d, 0, 0, 0, 0, 0, 0, yaw_ned, 0)
            pump(0.02)

    if m.wait_heartbeat(timeout=30) is None:
        fail("no HEARTBEAT")
    for msg_id, hz in ((mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 50), (mav.MAVLINK_MSG_ID_ATTITUDE, 50)):
        command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, 1e6 / hz)
    t_wait = time.monotonic()
    while local[0] is None:
        if time.monotonic() - t_wait > a.arm_timeout:
            fail("no LOCAL_POSITION_NED")
        command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 1e6 / 50)
        pump(1.0)
    lp = local[0]
    home[0] = [lp.y, lp.x, -lp.z]
    say(f"home {home[0]}")
    if px4:
        # Proof of life, then OFFBOARD, then arm (refused while the estimator settles).
        hold_at([0.0, 0.0, 0.0, 0.0], 1.0)
        while True:
            r = command(mav.MAV_CMD_DO_SET_MODE, 1, 6, 0)
            if r == mav.MAV_RESULT_ACCEPTED:
                break
            if time.monotonic() - t_wait > a.arm_timeout:
                fail(f"OFFBOARD refused ({r})")
            hold_at([0.0, 0.0, 0.0, 0.0], 1.0)
        while True:
            r = command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1)
            if r == mav.MAV_RESULT_ACCEPTED:
                break
            if time.monotonic() - t_wait > a.arm_timeout:
                fail(f"arm refused ({r})")
            hold_at([0.0, 0.0, 0.0, 0.0], 1.0)
    else:
        if command(mav.MAV_CMD_DO_SET_MODE, 1, 4) != mav.MAV_RESULT_ACCEPTED:
            fail("GUIDED")
        while command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1) != mav.MAV_RESULT_ACCEPTED:
            if time.monotonic() - t_wait > a.arm_timeout:
                fail("arm refused")
            pump(1.0)
        if command(mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 1.0) != mav.MAV_RESULT_ACCEPTED:
            fail("take-off")
        pump(4.0)
    say(f"armed after {time.monotonic() - t_wait:.1f} s")
    for law in a.laws.split(","):
        start, _, _ = reference(0.0)
        hold_at(start, a.settle)
        t0 = time.monotonic()
        errs = []
        k = 0
        while True:
            t = time.monotonic() - t0
            if t >= a.duration:
                break
            p, v, acc = reference(t)
            lp = local[0]
            x = [lp.y - home[0][0], lp.x - home[0][1], -lp.z - home[0][2]]
            att = m.messages.get("ATTITUDE")
            psi = math.pi / 2 - att.yaw if att is not None else 0.0
            err = [p[i] - x[i] for i in range(3)] + [math.atan2(math.sin(p[3] - psi), math.cos(p[3] - psi))]
            errs.append((t, math.sqrt(sum(e * e for e in err))))
            send_law(m, law, [p[i] + home[0][i] for i in range(3)] + [p[3]], v, acc, err)
            k += 1
            pump(max(0.0, t0 + k * 0.02 - time.monotonic()))

        def rms(lo, hi):
            xs = [e for (t, e) in errs if lo <= t < hi]
            return math.sqrt(sum(x * x for x in xs) / len(xs)) if xs else float("nan")

        out = {
            "law": law,
            "whole": rms(0.0, a.duration),
            "first10": rms(0.0, 10.0),
            "last30": rms(a.duration - 30.0, a.duration),
            "max": max(e for (_, e) in errs),
            "windows": [round(rms(w, w + 10.0), 3) for w in range(0, int(a.duration), 10)],
        }
        print(json.dumps(out), flush=True)
    hold_at(reference(0.0)[0], 2.0)


if __name__ == "__main__":
    main()
