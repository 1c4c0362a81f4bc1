"""The signing probe of issue 20: with signing on at the bridge, ground
stations on the bridge's routed endpoint try to change the autopilot
(PARAM_SET MPC_XY_VEL_MAX, COMMAND_LONG arm, DO_SET_MODE), in turn:
an unsigned stranger (system 255), a wrongly signed one (system 255), a
signed one whose system id is not allowed (77), and the signed ground
station (255). After each, the autopilot is read back on its own
ground-station port (not through the bridge). Last, the bridge's refusal
counters (status param1 = 2). Prints JSON; never fails on what it finds
(the caller asserts), so that it can probe any build."""
import argparse
import json
import os
import time

os.environ["MAVLINK20"] = "1"
from pymavlink import mavutil  # noqa: E402

USER_5 = 31014
PARAM = "MPC_XY_VEL_MAX"
HOLD = (4 << 16) | (3 << 24)
POSCTL = 3 << 16


def conn(url, sysid, key=None, comp=190):
    m = mavutil.mavlink_connection(url, source_system=sysid, source_component=comp, dialect="common")
    if key is not None:
        m.setup_signing(key, sign_outgoing=True, link_id=1, allow_unsigned_callback=lambda *_: True)
    return m


def beat(m):
    m.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_GCS, mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)


def wait(m, pred, timeout):
    end = time.time() + timeout
    last = 0
    while time.time() < end:
        if time.time() - last > 0.5:
            beat(m)
            last = time.time()
        msg = m.recv_match(blocking=True, timeout=0.2)
        if msg is not None and pred(msg):
            return msg
    return None


def drain(m):
    for _ in range(10000):
        if m.recv_match(blocking=False) is None:
            return


def state(obs):
    """The autopilot as its own ground-station port shows it."""
    drain(obs)
    obs.mav.param_request_read_send(1, 1, PARAM.encode(), -1)
    p = wait(obs, lambda x: x.get_type() == "PARAM_VALUE" and x.param_id == PARAM, 3)
    hb = wait(obs, lambda x: x.get_type() == "HEARTBEAT" and x.get_srcComponent() == 1, 3)
    return {
        "param": None if p is None else round(p.param_value, 4),
        "armed": None if hb is None else bool(hb.base_mode & 128),
        "custom_mode": None if hb is None else hb.custom_mode,
    }


def attempt(m, mode):
    """The three changes, each sent twice (a lost datagram is not a refusal)."""
    for _ in range(2):
        beat(m)
        m.mav.param_set_send(1, 1, PARAM.encode(), 1.0, mavutil.mavlink.MAV_PARAM_TYPE_REAL32)
        m.mav.command_long_send(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)
        m.mav.command_long_send(1, 1, 176, 0, 1, (mode >> 16) & 0xFF, (mode >> 24) & 0xFF, 0, 0, 0, 0)
        time.sleep(0.3)
    time.sleep(1.0)


def restore(obs, base):
    """Undo what an attempt changed, straight on the SITL's own port, so that
    each attempt starts from the baseline (on a bridge that lets it through)."""
    for _ in range(2):
        obs.mav.command_long_send(1, 1, 400, 0, 0, 0, 0, 0, 0, 0, 0)
        if base["param"] is not None:
            obs.mav.param_set_send(1, 1, PARAM.encode(), base["param"], mavutil.mavlink.MAV_PARAM_TYPE_REAL32)
        if base["custom_mode"] is not None:
            c = base["custom_mode"]
            obs.mav.command_long_send(1, 1, 176, 0, 1, (c >> 16) & 0xFF, (c >> 24) & 0xFF, 0, 0, 0, 0)
        time.sleep(0.3)
    time.sleep(0.5)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--bridge", required=True, help="the bridge's ground-station endpoint")
    ap.add_argument("--sitl-gcs", required=True, help="the SITL's own ground-station port")
    ap.add_argument("--key", required=True)
    a = ap.parse_args()
    key = bytes.fromhex(open(a.key).read().strip())
    out = {}
    obs = conn(a.sitl_gcs, 250)
    if wait(obs, lambda x: x.get_type() == "HEARTBEAT" and x.get_srcComponent() == 1, 10) is None:
        raise SystemExit("no HEARTBEAT on the SITL's own ground-station port")
    out["baseline"] = state(obs)
    mode = POSCTL if out["baseline"]["custom_mode"] == HOLD else HOLD
    out["mode_asked"] = mode
    gcs = conn(a.bridge, 255, key)
    hb = wait(gcs, lambda x: x.get_type() == "HEARTBEAT" and x.get_srcComponent() == 1, 10)
    out["autopilot_through_bridge"] = hb is not None
    for name, m in [
        ("unsigned", conn(a.bridge, 255)),
        ("wrong_key", conn(a.bridge, 255, bytes(32))),
        ("unlisted_signed", conn(a.bridge, 77, key)),
    ]:
        attempt(m, mode)
        out[name] = state(obs)
        if out[name] != out["baseline"]:
            restore(obs, out["baseline"])
            out[name + "_then_restored"] = state(obs)
    attempt(gcs, mode)
    out["signed"] = state(obs)
    # The refusals, per endpoint, from the bridge.
    drain(gcs)
    gcs.mav.command_long_send(1, 191, USER_5, 0, 2, 0, 0, 0, 0, 0, 0)
    t = wait(gcs, lambda x: x.get_type() == "STATUSTEXT" and x.text.startswith("gcs0 refused:"), 3)
    out["refusals"] = None if t is None else t.text
    restore(obs, out["baseline"])
    print(json.dumps(out))


if __name__ == "__main__":
    main()
