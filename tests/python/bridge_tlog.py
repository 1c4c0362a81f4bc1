"""Read a flight's .tlog with pymavlink (as a ground station would) and
report what it finds as JSON: our HEARTBEATs and setpoints, the autopilot's
messages, and anything pymavlink could not parse."""
import json
import sys

from pymavlink import mavutil


def main(path):
    log = mavutil.mavlink_connection(path, dialect="common")
    out = {
        "heartbeats_ours": 0,
        "heartbeats_autopilot": 0,
        "setpoints": 0,
        "setpoint_masks": [],
        "setpoint_frames": [],
        "commands": [],
        "bad": 0,
        "messages": 0,
        "first_ts": None,
        "last_ts": None,
    }
    while True:
        msg = log.recv_match(blocking=False)
        if msg is None:
            break
        kind = msg.get_type()
        if kind == "BAD_DATA":
            out["bad"] += 1
            continue
        out["messages"] += 1
        ts = getattr(msg, "_timestamp", None)
        if out["first_ts"] is None:
            out["first_ts"] = ts
        out["last_ts"] = ts
        comp = msg.get_srcComponent()
        if kind == "HEARTBEAT":
            if comp == 191 and msg.type == 18:
                out["heartbeats_ours"] += 1
            elif comp == 1:
                out["heartbeats_autopilot"] += 1
        elif kind == "SET_POSITION_TARGET_LOCAL_NED" and comp == 191:
            out["setpoints"] += 1
            if msg.type_mask not in out["setpoint_masks"]:
                out["setpoint_masks"].append(msg.type_mask)
            if msg.coordinate_frame not in out["setpoint_frames"]:
                out["setpoint_frames"].append(msg.coordinate_frame)
        elif kind == "COMMAND_LONG" and comp == 191:
            out["commands"].append([msg.command, msg.param1, msg.param2, msg.param3, msg.confirmation])
    print(json.dumps(out))


if __name__ == "__main__":
    main(sys.argv[1])
