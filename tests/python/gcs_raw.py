"""A pymavlink ground station speaking the ardupilotmega dialect on the
bridge's routed endpoint, requiring signatures (unsigned frames are
rejected): waits for EKF_STATUS_REPORT (id 193, ardupilotmega only) from the
autopilot side, checks its fields arrived intact, then sends RALLY_FETCH_POINT
(id 176, ardupilotmega only) to the autopilot a few times. Prints JSON."""
import argparse
import json
import os
import time

os.environ["MAVLINK20"] = "1"
from pymavlink import mavutil  # noqa: E402


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--connect", required=True)
    ap.add_argument("--key", required=True)
    a = ap.parse_args()
    key = bytes.fromhex(open(a.key).read().strip())
    m = mavutil.mavlink_connection(a.connect, source_system=255, source_component=190, dialect="ardupilotmega")
    # No allow_unsigned_callback: a frame that is not signed with our key is refused.
    m.setup_signing(key, sign_outgoing=True, link_id=2)
    out = {"ekf": None, "autopilot_heartbeat_signed": None, "unsigned_seen": 0}
    end = time.time() + 20
    last_beat = 0
    while time.time() < end and (out["ekf"] is None or out["autopilot_heartbeat_signed"] is None):
        if time.time() - last_beat > 0.5:
            m.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_GCS, mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            last_beat = time.time()
        msg = m.recv_match(blocking=True, timeout=0.2)
        if msg is None:
            continue
        if msg.get_type() == "BAD_DATA":
            out["unsigned_seen"] += 1
            continue
        if msg.get_srcSystem() != 1 or msg.get_srcComponent() != 1:
            continue
        if msg.get_type() == "HEARTBEAT":
            out["autopilot_heartbeat_signed"] = bool(msg._signed)
        elif msg.get_type() == "EKF_STATUS_REPORT":
            out["ekf"] = {
                "flags": msg.flags,
                "velocity_variance": round(msg.velocity_variance, 6),
                "pos_horiz_variance": round(msg.pos_horiz_variance, 6),
                "compass_variance": round(msg.compass_variance, 6),
                "signed": bool(msg._signed),
            }
    # The other way: an ardupilotmega-only message to the autopilot.
    for _ in range(10):
        m.mav.rally_fetch_point_send(1, 1, 7)
        time.sleep(0.2)
    print(json.dumps(out))


if __name__ == "__main__":
    main()
