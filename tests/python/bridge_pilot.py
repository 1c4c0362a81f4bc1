"""A "pilot" at a ground station: waits until the vehicle flies in OFFBOARD
(armed), lets it fly for --delay seconds, then switches it to POSCTL with
DO_SET_MODE (1|128, 3, 0) and watches for --watch seconds whether anything
switches it back. Prints JSON: when the switch was sent and ACKed (Unix s)
and the modes seen afterwards."""
import argparse
import json
import sys
import time

from pymavlink import mavutil

OFFBOARD = 6 << 16
POSCTL = 3 << 16


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--listen", required=True)
    ap.add_argument("--delay", type=float, default=4.0)
    ap.add_argument("--watch", type=float, default=3.0)
    ap.add_argument("--timeout", type=float, default=40.0)
    a = ap.parse_args()
    m = mavutil.mavlink_connection(a.listen, source_system=255, source_component=190, dialect="common")
    # First stderr line: where it listens (--listen udpin:127.0.0.1:0 lets
    # the OS choose; the test points the vehicle at it).
    host, port = m.port.getsockname()[:2]
    print(f"pilot bound on {host}:{port}", file=sys.stderr, flush=True)
    deadline = time.time() + a.timeout
    flying_since = None
    while True:
        if time.time() > deadline:
            raise SystemExit("the vehicle never flew in OFFBOARD")
        hb = m.recv_match(type="HEARTBEAT", blocking=True, timeout=1.0)
        if hb is None or hb.get_srcComponent() != 1:
            continue
        armed = hb.base_mode & 128 != 0
        if hb.custom_mode == OFFBOARD and armed:
            flying_since = flying_since or time.time()
            if time.time() - flying_since >= a.delay:
                break
    sent = time.time()
    m.mav.command_long_send(1, 1, mavutil.mavlink.MAV_CMD_DO_SET_MODE, 0, 129, 3, 0, 0, 0, 0, 0)
    ack = m.recv_match(type="COMMAND_ACK", blocking=True, timeout=2.0)
    acked = time.time()
    if ack is None or ack.result != 0:
        raise SystemExit(f"DO_SET_MODE POSCTL not accepted: {ack}")
    modes = []
    end = time.time() + a.watch
    while time.time() < end:
        hb = m.recv_match(type="HEARTBEAT", blocking=True, timeout=0.5)
        if hb is not None and hb.get_srcComponent() == 1:
            modes.append(hb.custom_mode)
    print(json.dumps({"sent": sent, "acked": acked, "modes_after": modes, "posctl": POSCTL}))


if __name__ == "__main__":
    main()
