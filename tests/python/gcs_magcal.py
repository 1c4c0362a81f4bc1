"""A pymavlink ground station (ardupilotmega dialect, system 255, unsigned)
on the bridge's routed endpoint asks for ArduCopter's EXTRA3 stream (where
its calibration frames go) and starts ArduPilot's compass calibration,
MAV_CMD_DO_START_MAG_CAL (42424, ardupilotmega only: outside the common
dialect the bridge decodes), to the autopilot through the router; collects
the COMMAND_ACK and the MAG_CAL_PROGRESS / MAG_CAL_REPORT frames
(ardupilotmega ids 191, 192) that come back for `--watch-s`, then cancels
(MAV_CMD_DO_CANCEL_MAG_CAL, 42426) and collects that ACK. Prints JSON."""
import argparse
import json
import os
import time

os.environ["MAVLINK20"] = "1"
from pymavlink import mavutil  # noqa: E402

START, CANCEL = 42424, 42426


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--connect", required=True)
    ap.add_argument("--watch-s", type=float, default=8.0)
    a = ap.parse_args()
    m = mavutil.mavlink_connection(a.connect, source_system=255, source_component=190, dialect="ardupilotmega")
    mav = mavutil.mavlink
    out = {"autopilot_heartbeat": False, "start_acks": [], "cancel_acks": [], "progress": 0, "report": 0,
           "progress_percent": [], "autopilot_type": None, "statustext": []}
    last_beat = [0.0]

    def pump(until, done=lambda: False):
        while time.time() < until and not done():
            if time.time() - last_beat[0] > 0.5:
                m.mav.heartbeat_send(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, 0)
                last_beat[0] = time.time()
            msg = m.recv_match(blocking=True, timeout=0.2)
            if msg is None or msg.get_srcSystem() != 1:
                continue
            t = msg.get_type()
            if t == "HEARTBEAT" and msg.get_srcComponent() == 1:
                out["autopilot_heartbeat"] = True
                out["autopilot_type"] = msg.autopilot
            elif t == "COMMAND_ACK" and msg.command == START:
                out["start_acks"].append(msg.result)
            elif t == "COMMAND_ACK" and msg.command == CANCEL:
                out["cancel_acks"].append(msg.result)
            elif t == "MAG_CAL_PROGRESS":
                out["progress"] += 1
                out["progress_percent"].append(msg.completion_pct)
            elif t == "MAG_CAL_REPORT":
                out["report"] += 1
            elif t == "STATUSTEXT" and len(out["statustext"]) < 20:
                out["statustext"].append(msg.text)

    pump(time.time() + 60, lambda: out["autopilot_heartbeat"])
    # ArduCopter sends the calibration's frames in its EXTRA3 stream, off
    # unless a ground station asks: as MAVProxy and QGroundControl do, through
    # the router (REQUEST_DATA_STREAM; and MAV_CMD_SET_MESSAGE_INTERVAL, 511).
    m.mav.request_data_stream_send(1, 1, mav.MAV_DATA_STREAM_EXTRA3, 4, 1)
    for msg_id in (191, 192):
        m.mav.command_long_send(1, 1, 511, 0, msg_id, 250000, 0, 0, 0, 0, 0)
    # param1 mag mask (0: all), param2 retry, param3 autosave, param4 delay, param5 autoreboot.
    # ArduCopter refuses (FAILED) while its sensors are still coming up:
    # asked again every 2 s until it accepts, for up to a minute.
    end = time.time() + 60
    while time.time() < end and 0 not in out["start_acks"]:
        n = len(out["start_acks"])
        m.mav.command_long_send(1, 1, START, 0, 0, 0, 0, 0, 0, 0, 0)
        pump(time.time() + 2.0, lambda: len(out["start_acks"]) > n and out["start_acks"][-1] == 0)
    pump(time.time() + a.watch_s)
    for _ in range(5):
        m.mav.command_long_send(1, 1, CANCEL, 0, 0, 0, 0, 0, 0, 0, 0)
        pump(time.time() + 1.0, lambda: out["cancel_acks"])
        if out["cancel_acks"]:
            break
    # Progress stops once cancelled.
    before = out["progress"]
    pump(time.time() + 2.0)
    out["progress_after_cancel"] = out["progress"] - before
    out["progress_percent"] = out["progress_percent"][-5:]
    print(json.dumps(out))


if __name__ == "__main__":
    main()
