"""Start, watch and abort a quadapt mission from a ground-station script.

    python examples/gcs_mission.py --connect udpout:127.0.0.1:14550 list
    python examples/gcs_mission.py --connect udpout:127.0.0.1:14550 start paper-flight-experiment
    python examples/gcs_mission.py --connect udpout:127.0.0.1:14550 start figure8 --abort-after 10

The bridge (`quadapt fly --config F` with a `[[gcs]]` endpoint) answers
COMMAND_LONG on its own component 191:
MAV_CMD_USER_1 start (param1 = index in the list), USER_2 abort, USER_3
adaptation (param1 1/0), USER_4 save xi_hat, USER_5 status (param1 1 = list).
It streams NAMED_VALUE_FLOAT err, xi1..xi8 and DEBUG_VECT pos_err while it
flies, and STATUSTEXT for progress and the result.
"""
import argparse
import os
import sys
import time

# MAVLink 2 (pymavlink speaks 1 by default): signing needs it.
os.environ["MAVLINK20"] = "1"
from pymavlink import mavutil  # noqa: E402

USER_1, USER_2, USER_3, USER_4, USER_5 = 31010, 31011, 31012, 31013, 31014
BRIDGE_COMPONENT = 191


def connect(url, system_id, key=None, timeout=10.0):
    m = mavutil.mavlink_connection(url, source_system=system_id, source_component=190, dialect="common")
    if key:
        # Sign what we send; accept the autopilot's unsigned frames routed through the bridge.
        m.setup_signing(key, sign_outgoing=True, link_id=1, allow_unsigned_callback=lambda *_: True)
    deadline = time.time() + timeout
    while time.time() < deadline:
        m.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_GCS, mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        hb = m.recv_match(type="HEARTBEAT", blocking=True, timeout=0.5)
        if hb is not None and hb.get_srcComponent() == BRIDGE_COMPONENT:
            return m, hb.get_srcSystem()
    raise SystemExit("no bridge HEARTBEAT (component 191)")


def command(m, sysid, cmd, p1=0.0, timeout=3.0):
    """COMMAND_LONG to the bridge; returns (result, STATUSTEXT lines seen)."""
    texts = []
    for attempt in range(4):
        m.mav.command_long_send(sysid, BRIDGE_COMPONENT, cmd, attempt, p1, 0, 0, 0, 0, 0, 0)
        end = time.time() + timeout / 4
        while time.time() < end:
            msg = m.recv_match(type=["COMMAND_ACK", "STATUSTEXT"], blocking=True, timeout=0.2)
            if msg is None or msg.get_srcComponent() != BRIDGE_COMPONENT:
                continue
            if msg.get_type() == "STATUSTEXT":
                texts.append(msg.text)
            elif msg.command == cmd:
                # Collect the STATUSTEXT lines that follow the ACK (a list).
                linger = time.time() + 0.5
                while time.time() < linger:
                    t = m.recv_match(type="STATUSTEXT", blocking=True, timeout=0.1)
                    if t is not None and t.get_srcComponent() == BRIDGE_COMPONENT:
                        texts.append(t.text)
                return msg.result, texts
    raise SystemExit(f"no COMMAND_ACK for {cmd}")


def missions(m, sysid):
    _, texts = command(m, sysid, USER_5, 1)
    out = {}
    for t in texts:
        if t.startswith("mission "):
            index, rest = t[len("mission "):].split(": ", 1)
            out[rest.split(" (")[0]] = int(index)
    return out


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--connect", default="udpout:127.0.0.1:14550")
    ap.add_argument("--system-id", type=int, default=255)
    ap.add_argument("--key-file", help="MAVLink 2 signing key (64 hex digits)")
    ap.add_argument("--abort-after", type=float, help="abort this many seconds after the start")
    ap.add_argument("action", choices=["list", "start", "abort", "status"])
    ap.add_argument("name", nargs="?")
    a = ap.parse_args()
    key = bytes.fromhex(open(a.key_file).read().strip()) if a.key_file else None
    m, sysid = connect(a.connect, a.system_id, key)
    if a.action == "list":
        for name, i in sorted(missions(m, sysid).items(), key=lambda x: x[1]):
            print(i, name)
        return
    if a.action == "status":
        print(command(m, sysid, USER_5, 0))
        return
    if a.action == "abort":
        result, _ = command(m, sysid, USER_2)
        sys.exit(0 if result == 0 else 1)
    index = missions(m, sysid).get(a.name)
    if index is None:
        raise SystemExit(f"no mission {a.name!r}")
    result, texts = command(m, sysid, USER_1, index)
    if result != mavutil.mavlink.MAV_RESULT_IN_PROGRESS:
        raise SystemExit(f"start refused ({result}): {texts}")
    started = time.time()
    xi = [None] * 8
    while True:
        m.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_GCS, mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        if a.abort_after is not None and time.time() - started > a.abort_after:
            result, texts = command(m, sysid, USER_2)
            print("abort:", "accepted" if result == 0 else f"refused ({result})")
            a.abort_after = None
            for t in texts:
                print("bridge:", t)
                if t.startswith("result "):
                    sys.exit(0 if " completed" in t else 2)
        msg = m.recv_match(type=["NAMED_VALUE_FLOAT", "STATUSTEXT"], blocking=True, timeout=1.0)
        if msg is None or msg.get_srcComponent() != BRIDGE_COMPONENT:
            continue
        if msg.get_type() == "NAMED_VALUE_FLOAT":
            if msg.name == "err":
                print(f"err {msg.value:.3f}")
            elif msg.name.startswith("xi"):
                xi[int(msg.name[2:]) - 1] = msg.value
                if msg.name == "xi8":
                    print("xi_hat", " ".join(f"{x:.3f}" for x in xi if x is not None))
        else:
            print("bridge:", msg.text)
            if msg.text.startswith("result "):
                sys.exit(0 if " completed" in msg.text else 2)


if __name__ == "__main__":
    main()
