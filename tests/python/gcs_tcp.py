"""Two pymavlink ground stations on the bridge's TCP endpoints: one a
client (`tcp:`) of its `tcpin` endpoint, one a server (`tcpin:`) its
`tcpout` endpoint connects to. Each sees the autopilot's and the bridge's
HEARTBEAT through the router and reads a parameter through it. Prints JSON.

The server binds first (`--server-at HOST:0` lets the OS choose the port)
and says where on its first line, `{"server_at": "HOST:PORT"}`, so the
bridge can be told to connect there; without `--client-of` the address of
the bridge's `tcpin` endpoint is then read from stdin (one line)."""
import argparse
import json
import os
import sys
import time

os.environ["MAVLINK20"] = "1"
from pymavlink import mavutil  # noqa: E402


def connect(url, sysid):
    return mavutil.mavlink_connection(url, source_system=sysid, source_component=190, dialect="common")


def ground_station(m):
    seen = {}
    end = time.time() + 15
    last_beat = 0
    autopilot = None
    last_ask = 0
    requests = 0
    while time.time() < end and not ("autopilot" in seen and "bridge" in seen and "param" in seen):
        if time.time() - last_beat > 0.5:
            m.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_GCS, mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            last_beat = time.time()
        # The parameter protocol's retry, as QGroundControl does: ask again
        # when no PARAM_VALUE came within 2 s.
        if autopilot is not None and "param" not in seen and time.time() - last_ask > 2.0:
            m.mav.param_request_read_send(autopilot, 1, b"COM_OF_LOSS_T", -1)
            last_ask = time.time()
            requests += 1
        x = m.recv_match(blocking=True, timeout=0.2)
        if x is None:
            continue
        if x.get_type() == "HEARTBEAT" and x.get_srcComponent() == 1:
            seen["autopilot"] = x.autopilot
            autopilot = x.get_srcSystem()
        elif x.get_type() == "HEARTBEAT" and x.get_srcComponent() == 191:
            seen["bridge"] = x.type
        elif x.get_type() == "PARAM_VALUE" and x.param_id == "COM_OF_LOSS_T":
            seen["param"] = x.param_value
    m.close()
    seen["param_requests"] = requests
    return seen


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--client-of", help="the bridge's tcpin endpoint, HOST:PORT (default: a line on stdin)")
    ap.add_argument("--server-at", required=True, help="where the bridge's tcpout endpoint connects, HOST:PORT (port 0: any)")
    a = ap.parse_args()
    server = connect("tcpin:" + a.server_at, 254)
    host, port = server.listen.getsockname()[:2]
    print(json.dumps({"server_at": f"{host}:{port}"}), flush=True)
    client_of = a.client_of or sys.stdin.readline().strip()
    print(json.dumps({
        "client": ground_station(connect("tcp:" + client_of, 255)),
        "server": ground_station(server),
    }))


if __name__ == "__main__":
    main()
