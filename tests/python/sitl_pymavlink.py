"""pymavlink drives `quadapt sitl --vehicle px4` message by message and checks
what a PX4 would answer: mode encoding, COMMAND_ACK results, stream rates
after SET_MESSAGE_INTERVAL, the offboard-loss failsafe timing, frame refusal,
parameters, TIMESYNC, PING, REQUEST_MESSAGE, landing and disarm.

Usage: sitl_pymavlink.py --port PORT (0: the OS chooses; the first stderr line says)
Prints one JSON line with the measurements; exits non-zero on any failure.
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
RESULT = {}

ACCEPTED = mav.MAV_RESULT_ACCEPTED
TEMPORARILY_REJECTED = mav.MAV_RESULT_TEMPORARILY_REJECTED
DENIED = mav.MAV_RESULT_DENIED
UNSUPPORTED = mav.MAV_RESULT_UNSUPPORTED

OFFBOARD = 6 << 16
LOITER = (4 << 16) | (3 << 24)
TAKEOFF = (4 << 16) | (2 << 24)
LAND = (4 << 16) | (6 << 24)
VEL_YAW_MASK = 0x09C7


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
        self.last_hb = None
        self.statustexts = []
        self.setpoint = None
        self.frame = mav.MAV_FRAME_LOCAL_NED
        self.next_sp = 0.0
        self.local = None

    def _note(self, msg):
        t = msg.get_type()
        if t == "HEARTBEAT" and msg.get_srcComponent() == 1:
            self.last_hb = (time.monotonic(), msg)
        elif t == "STATUSTEXT":
            self.statustexts.append((time.monotonic(), msg.text))
        elif t == "LOCAL_POSITION_NED":
            self.local = msg

    def _send_setpoint_if_due(self):
        now = time.monotonic()
        if self.setpoint is not None and now >= self.next_sp:
            vn, ve, vd, yaw = self.setpoint
            self.m.mav.set_position_target_local_ned_send(
                0, 1, 1, self.frame, VEL_YAW_MASK, 0, 0, 0, vn, ve, vd, 0, 0, 0, yaw, 0
            )
            self.last_sp_sent = now
            self.next_sp = now + 0.05  # 20 Hz, as MAVSDK

    def pump(self, seconds, on_msg=None):
        """Read for `seconds`, streaming the current setpoint at 20 Hz."""
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self._send_setpoint_if_due()
            msg = self.m.recv_match(blocking=True, timeout=0.01)
            while msg is not None:
                self._note(msg)
                if on_msg is not None:
                    on_msg(msg)
                msg = self.m.recv_match(blocking=False)

    def wait(self, pred, timeout, what):
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            self._send_setpoint_if_due()
            msg = self.m.recv_match(blocking=True, timeout=0.01)
            if msg is None:
                continue
            self._note(msg)
            if pred(msg):
                return msg
        fail(f"timed out waiting for {what}")

    def command(self, cmd, *params, target=1):
        p = list(params) + [0.0] * (7 - len(params))
        for attempt in range(4):  # MAVSDK-style retries
            self.m.mav.command_long_send(target, 1, cmd, attempt, *p)
            end = time.monotonic() + 0.5
            while time.monotonic() < end:
                self._send_setpoint_if_due()
                msg = self.m.recv_match(blocking=True, timeout=0.01)
                if msg is None:
                    continue
                self._note(msg)
                if msg.get_type() == "COMMAND_ACK" and msg.command == cmd:
                    check(msg.target_system == 245 and msg.target_component == 190,
                          f"ACK of {cmd} addressed to {msg.target_system}/{msg.target_component}")
                    return msg.result
        return None

    def set_mode(self, main, sub=0):
        return self.command(mav.MAV_CMD_DO_SET_MODE, 1 | 128, main, sub)

    def heartbeat_mode(self):
        return self.wait(
            lambda m: m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 1, 3.0, "HEARTBEAT"
        )


def vehicle_time_s(m):
    """The vehicle's own clock in a message, if it carries one."""
    if hasattr(m, "time_boot_ms"):
        return m.time_boot_ms / 1e3
    if m.get_type() == "ODOMETRY":
        return m.time_usec / 1e6
    return None


def rates(c, seconds, types):
    """Messages per second of the vehicle's clock, for each of `types`.

    Read for `seconds` of wall time, but counted against the vehicle's own
    timestamps (time_boot_ms / time_usec), from the first stamped message
    to the last, so a test process starved of CPU on a loaded machine
    measures the vehicle's schedule, not its own: a message belongs to the
    window when it comes after the first stamp and no later than the last.
    """
    seen = []  # (type, vehicle time of the newest stamp so far)
    clock = [None]

    def note(m):
        t = vehicle_time_s(m)
        if t is not None and m.get_srcComponent() == 1:
            clock[0] = t if clock[0] is None else max(clock[0], t)
        if clock[0] is not None:
            seen.append((m.get_type(), clock[0]))

    c.pump(seconds, note)
    check(len(seen) > 1, f"no stamped message in {seconds} s")
    t0, t1 = seen[0][1], seen[-1][1]
    check(t1 - t0 > 0.5 * seconds, f"the vehicle clock moved {t1 - t0:.2f} s in {seconds} s")
    counted = [(k, t) for k, t in seen if t > t0]
    return {k: sum(1 for kk, _ in counted if kk == k) / (t1 - t0) for k in types}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--port", type=int, required=True)
    args = ap.parse_args()
    c = Client(args.port)

    # --- identity and mode encoding
    hb = c.heartbeat_mode()
    check(hb.autopilot == mav.MAV_AUTOPILOT_PX4, f"autopilot {hb.autopilot}")
    check(hb.type == mav.MAV_TYPE_QUADROTOR, f"type {hb.type}")
    check(hb.base_mode & mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, "custom mode flag")
    check(not hb.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED, "armed at boot")
    check(hb.custom_mode == LOITER, f"boot mode {hb.custom_mode:#x}")
    RESULT["boot_custom_mode"] = hb.custom_mode

    # --- default rates (PX4 onboard profile), then SET_MESSAGE_INTERVAL
    RESULT["default_rate_hz"] = rates(c, 2.0, ["LOCAL_POSITION_NED"])
    check(25 <= RESULT["default_rate_hz"]["LOCAL_POSITION_NED"] <= 35, f"default rate {RESULT}")
    r = c.command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, 32, 100_000)
    check(r == ACCEPTED, f"SET_MESSAGE_INTERVAL 32: {r}")
    r = c.command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, 30, -1)
    check(r == ACCEPTED, f"SET_MESSAGE_INTERVAL 30 off: {r}")
    r = c.command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, 0, 100_000)
    check(r == ACCEPTED, f"SET_MESSAGE_INTERVAL HEARTBEAT 10 Hz: {r}")
    r = c.command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, 12345, 100_000)
    check(r == UNSUPPORTED, f"SET_MESSAGE_INTERVAL unknown id: {r}")
    c.pump(0.3)  # let the new schedule start
    after = rates(c, 3.0, ["LOCAL_POSITION_NED", "ATTITUDE", "HEARTBEAT", "ODOMETRY"])
    RESULT["rate_after_interval_hz"] = after
    check(8.5 <= after["LOCAL_POSITION_NED"] <= 11.5, f"LOCAL_POSITION_NED at {after}")
    check(after["ATTITUDE"] == 0, f"ATTITUDE still streaming: {after}")
    check(8.5 <= after["HEARTBEAT"] <= 11.5, f"HEARTBEAT at {after}")
    check(25 <= after["ODOMETRY"] <= 35, f"ODOMETRY at {after}")
    r = c.command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, 30, 0)
    check(r == ACCEPTED, "ATTITUDE back to default")

    # --- REQUEST_MESSAGE, TIMESYNC, PING, parameters
    r = c.command(mav.MAV_CMD_REQUEST_MESSAGE, 148)
    check(r == ACCEPTED, f"REQUEST_MESSAGE 148: {r}")
    av = c.wait(lambda m: m.get_type() == "AUTOPILOT_VERSION", 2.0, "AUTOPILOT_VERSION")
    check(av.capabilities & mav.MAV_PROTOCOL_CAPABILITY_MAVLINK2, "MAVLINK2 capability")
    r = c.command(mav.MAV_CMD_REQUEST_MESSAGE, 242)
    check(r == ACCEPTED, f"REQUEST_MESSAGE 242: {r}")
    c.wait(lambda m: m.get_type() == "HOME_POSITION", 2.0, "HOME_POSITION")
    c.m.mav.timesync_send(0, 123456789)
    ts = c.wait(lambda m: m.get_type() == "TIMESYNC" and m.ts1 == 123456789, 2.0, "TIMESYNC reply")
    check(ts.tc1 > 0, f"TIMESYNC tc1 {ts.tc1}")
    c.m.mav.ping_send(42, 7, 0, 0)
    c.wait(lambda m: m.get_type() == "PING" and m.seq == 7 and m.target_system == 245, 2.0, "PING reply")
    c.m.mav.param_request_read_send(1, 1, b"COM_OF_LOSS_T", -1)
    pv = c.wait(lambda m: m.get_type() == "PARAM_VALUE" and m.param_id == "COM_OF_LOSS_T", 2.0, "PARAM_VALUE")
    check(abs(pv.param_value - 1.0) < 1e-6, f"COM_OF_LOSS_T = {pv.param_value}")
    c.m.mav.param_set_send(1, 1, b"MPC_XY_VEL_MAX", 10.0, mav.MAV_PARAM_TYPE_REAL32)
    pv = c.wait(lambda m: m.get_type() == "PARAM_VALUE" and m.param_id == "MPC_XY_VEL_MAX", 2.0, "PARAM_SET echo")
    check(abs(pv.param_value - 10.0) < 1e-6, f"MPC_XY_VEL_MAX = {pv.param_value}")
    c.m.mav.param_request_list_send(1, 1)
    names = set()
    first = c.wait(lambda m: m.get_type() == "PARAM_VALUE", 2.0, "PARAM list")
    names.add(first.param_id)
    c.pump(0.5, lambda m: names.add(m.param_id) if m.get_type() == "PARAM_VALUE" else None)
    check(len(names) == first.param_count, f"param list {len(names)} of {first.param_count}")
    check({"COM_OF_LOSS_T", "MIS_TAKEOFF_ALT", "MPC_XY_VEL_MAX"} <= names, f"params {names}")
    RESULT["param_count"] = first.param_count

    # --- ACK results before flight
    nan = float("nan")
    r = c.command(mav.MAV_CMD_NAV_TAKEOFF, nan, 0, 0, nan, nan, nan, nan)
    check(r == TEMPORARILY_REJECTED, f"take-off while disarmed: {r}")
    r = c.set_mode(42)
    check(r == DENIED, f"main mode 42: {r}")
    r = c.set_mode(6)
    check(r == TEMPORARILY_REJECTED, f"OFFBOARD without setpoints: {r}")
    r = c.command(mav.MAV_CMD_DO_REPOSITION)
    check(r == UNSUPPORTED, f"DO_REPOSITION: {r}")
    # A command id outside every dialect the vehicle knows is still answered.
    r = c.command(42424)
    check(r == UNSUPPORTED, f"command 42424 (no such id): {r}")
    r = c.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1, target=99)
    check(r is None, "a command for system 99 was answered")
    # The packed word in param2 is cast to a byte (0): ACKed, no change.
    r = c.command(mav.MAV_CMD_DO_SET_MODE, 1, 0x60000, 0)
    check(r == ACCEPTED, f"packed DO_SET_MODE: {r}")
    check(c.heartbeat_mode().custom_mode == LOITER, "packed DO_SET_MODE changed the mode")

    # --- arm, take off
    r = c.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    check(r == ACCEPTED, f"arm: {r}")
    r = c.command(mav.MAV_CMD_NAV_TAKEOFF, nan, 0, 0, nan, nan, nan, nan)
    check(r == ACCEPTED, f"take-off: {r}")
    hb = c.heartbeat_mode()
    check(hb.custom_mode == TAKEOFF and hb.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED,
          f"take-off mode {hb.custom_mode:#x}, base {hb.base_mode}")
    c.wait(lambda m: m.get_type() == "LOCAL_POSITION_NED" and m.z < -2.3, 10.0, "take-off altitude")
    c.wait(lambda m: m.get_type() == "HEARTBEAT" and m.custom_mode == LOITER, 3.0, "AUTO.LOITER after take-off")
    c.wait(lambda m: m.get_type() == "EXTENDED_SYS_STATE" and m.landed_state == mav.MAV_LANDED_STATE_IN_AIR,
           2.0, "landed state IN_AIR")

    # --- offboard velocity
    c.setpoint = (0.0, 1.0, 0.0, math.pi / 2)  # 1 m/s east, keep heading east
    c.pump(0.3)
    r = c.set_mode(6)
    check(r == ACCEPTED, f"OFFBOARD with setpoints: {r}")
    hb = c.heartbeat_mode()
    check(hb.custom_mode == OFFBOARD, f"mode {hb.custom_mode:#x}")
    c.pump(1.5)
    y0, t0 = c.local.y, time.monotonic()
    c.pump(3.0)
    ve = (c.local.y - y0) / (time.monotonic() - t0)
    RESULT["offboard_east_mps"] = ve
    check(abs(ve - 1.0) < 0.15, f"east velocity {ve}")

    # --- offboard loss: stop streaming, time the fall-back to hold
    c.statustexts.clear()
    c.setpoint = None
    t_stop = c.last_sp_sent
    hb = c.wait(lambda m: m.get_type() == "HEARTBEAT" and m.custom_mode != OFFBOARD, 3.0, "leaving OFFBOARD")
    t_mode = time.monotonic()
    check(hb.custom_mode == LOITER, f"failsafe mode {hb.custom_mode:#x}")
    failsafe = [t for t, text in c.statustexts if "offboard" in text.lower()]
    check(failsafe, f"no failsafe STATUSTEXT: {c.statustexts}")
    RESULT["offboard_loss_statustext_s"] = failsafe[0] - t_stop
    RESULT["offboard_loss_heartbeat_s"] = t_mode - t_stop
    # COM_OF_LOSS_T = 1 s; the heartbeat is at 10 Hz here, physics at 4 ms.
    check(0.95 <= failsafe[0] - t_stop <= 1.3, f"failsafe after {failsafe[0] - t_stop:.3f} s")
    check(0.95 <= t_mode - t_stop <= 1.4, f"mode change seen after {t_mode - t_stop:.3f} s")

    # --- a frame other than LOCAL_NED / BODY_NED is refused and is no proof of life
    c.statustexts.clear()
    c.frame = mav.MAV_FRAME_LOCAL_ENU
    c.setpoint = (0.0, 1.0, 0.0, math.pi / 2)
    c.pump(0.5)
    check(any("frame" in text for _, text in c.statustexts), f"no refusal text: {c.statustexts}")
    r = c.set_mode(6)
    check(r == TEMPORARILY_REJECTED, f"OFFBOARD on ENU-frame setpoints: {r}")
    c.setpoint = None
    c.frame = mav.MAV_FRAME_LOCAL_NED
    RESULT["refusal_text"] = [text for _, text in c.statustexts][:1]

    # --- land and disarm
    r = c.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 0)
    check(r == DENIED, f"disarm in the air: {r}")
    r = c.command(mav.MAV_CMD_NAV_LAND, 0, 0, 0, nan)
    check(r == ACCEPTED, f"land: {r}")
    c.wait(lambda m: m.get_type() == "HEARTBEAT" and m.custom_mode == LAND, 2.0, "AUTO.LAND")
    c.wait(lambda m: m.get_type() == "EXTENDED_SYS_STATE" and m.landed_state == mav.MAV_LANDED_STATE_ON_GROUND,
           10.0, "on the ground")
    c.wait(lambda m: m.get_type() == "HEARTBEAT" and not m.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED,
           5.0, "auto-disarm after landing")
    check(abs(c.local.z) < 0.1, f"landed at z = {c.local.z}")
    print(json.dumps(RESULT), flush=True)


if __name__ == "__main__":
    main()
