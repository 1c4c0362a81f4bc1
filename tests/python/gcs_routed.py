"""A pymavlink ground station on the bridge's routed endpoint (`quadapt fly`
waiting, `quadapt sitl` behind it). Checks, in order: the autopilot's
HEARTBEAT and LOCAL_POSITION_NED arrive through the bridge; a parameter is
read and set through it; a mission plan is uploaded, read back and
cleared through it; the autopilot arms and disarms through it;
commands from an unlisted system id, unsigned, wrongly signed and replayed
are refused; a signed one is accepted; a mission started by command streams
err and xi1..xi8; an abort half-way leaves the vehicle holding. Prints JSON."""
import argparse
import os
import json
import time

# MAVLink 2 (pymavlink speaks 1 by default): signing needs it.
os.environ["MAVLINK20"] = "1"
from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import common as mavlink2  # noqa: E402

USER_1, USER_2, USER_5 = 31010, 31011, 31014
HOLD = (4 << 16) | (3 << 24)


def conn(url, sysid, key=None):
    m = mavutil.mavlink_connection(url, source_system=sysid, source_component=190, dialect="common")
    if key is not None:
        m.setup_signing(key, sign_outgoing=True, link_id=1, allow_unsigned_callback=lambda *_: True)
    return m


def beat(m):
    m.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_GCS, mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)


def wait(m, pred, timeout, what, types=None):
    end = time.time() + timeout
    last_beat = 0
    while time.time() < end:
        if time.time() - last_beat > 0.5:
            beat(m)
            last_beat = time.time()
        msg = m.recv_match(type=types, blocking=True, timeout=0.2)
        if msg is not None and pred(msg):
            return msg
    raise SystemExit(f"timed out waiting for {what}")


def drain(m):
    """Read what is queued on `m` now (a ground station reads its link all
    the time: one left unread overflows its socket's receive buffer with the
    routed telemetry, and the kernel then drops what comes next, our ACK too)."""
    for _ in range(10000):
        if m.recv_match(blocking=False) is None:
            return


def socket_drops(m):
    """Datagrams the kernel dropped on `m`'s socket (its receive buffer full)."""
    port = m.port.getsockname()[1]
    for line in open("/proc/net/udp").read().splitlines()[1:]:
        f = line.split()
        if int(f[1].split(":")[1], 16) == port:
            return int(f[-1])
    return None


def ack_for(m, comp, cmd, timeout=2.0, keep_reading=None):
    end = time.time() + timeout
    while time.time() < end:
        if keep_reading is not None:
            drain(keep_reading)
        msg = m.recv_match(type="COMMAND_ACK", blocking=True, timeout=0.2)
        # Addressed to this ground station (ACKs to the others may pass by).
        mine = msg is not None and msg.target_system in (0, m.mav.srcSystem)
        if mine and msg.get_srcComponent() == comp and msg.command == cmd:
            return msg.result
    return None


def upload_plan(m, sysid, waypoints):
    """The mission protocol's upload: MISSION_COUNT, then one
    MISSION_ITEM_INT per MISSION_REQUEST_INT, until the MISSION_ACK."""
    m.mav.mission_count_send(sysid, 1, len(waypoints), 0)
    end = time.time() + 10
    while time.time() < end:
        msg = m.recv_match(type=["MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"], blocking=True, timeout=0.5)
        if msg is None or msg.get_srcComponent() != 1 or msg.target_system != m.mav.srcSystem:
            continue
        if msg.get_type() == "MISSION_ACK":
            return msg.type
        n, e, d = waypoints[msg.seq]
        m.mav.mission_item_int_send(
            sysid, 1, msg.seq, mavutil.mavlink.MAV_FRAME_LOCAL_NED, mavutil.mavlink.MAV_CMD_NAV_WAYPOINT,
            1 if msg.seq == 0 else 0, 1, 0, 0, 0, float("nan"), int(round(n * 1e4)), int(round(e * 1e4)), d, 0)
    raise SystemExit("timed out uploading the plan")


def download_plan(m, sysid):
    m.mav.mission_request_list_send(sysid, 1, 0)
    c = wait(m, lambda x: x.get_type() == "MISSION_COUNT" and x.get_srcComponent() == 1, 3, "MISSION_COUNT")
    items = []
    for seq in range(c.count):
        m.mav.mission_request_int_send(sysid, 1, seq, 0)
        it = wait(m, lambda x: x.get_type() == "MISSION_ITEM_INT" and x.seq == seq, 3, f"MISSION_ITEM_INT {seq}")
        items.append([round(it.x / 1e4, 4), round(it.y / 1e4, 4), round(it.z, 4)])
    m.mav.mission_ack_send(sysid, 1, 0, 0)
    return items


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--connect", required=True)
    ap.add_argument("--key", required=True)
    ap.add_argument("--mission", required=True)
    a = ap.parse_args()
    key = bytes.fromhex(open(a.key).read().strip())
    out = {}
    m = conn(a.connect, 255, key)
    hb = wait(m, lambda x: x.get_type() == "HEARTBEAT" and x.get_srcComponent() == 1, 10, "the autopilot's HEARTBEAT")
    sysid = hb.get_srcSystem()
    bridge = wait(m, lambda x: x.get_type() == "HEARTBEAT" and x.get_srcComponent() == 191, 5, "the bridge's HEARTBEAT")
    out["bridge_type"] = bridge.type
    wait(m, lambda x: x.get_type() == "LOCAL_POSITION_NED" and x.get_srcComponent() == 1, 5, "LOCAL_POSITION_NED")
    out["local_position"] = True
    # Parameters through the bridge.
    m.mav.param_request_read_send(sysid, 1, b"COM_OF_LOSS_T", -1)
    p = wait(m, lambda x: x.get_type() == "PARAM_VALUE" and x.param_id == "COM_OF_LOSS_T", 3, "PARAM_VALUE")
    out["param_before"] = p.param_value
    m.mav.param_set_send(sysid, 1, b"COM_OF_LOSS_T", 1.5, mavutil.mavlink.MAV_PARAM_TYPE_REAL32)
    p = wait(m, lambda x: x.get_type() == "PARAM_VALUE" and x.param_id == "COM_OF_LOSS_T" and abs(x.param_value - 1.5) < 1e-6, 3, "PARAM_VALUE 1.5")
    out["param_after"] = p.param_value
    m.mav.param_set_send(sysid, 1, b"COM_OF_LOSS_T", 1.0, mavutil.mavlink.MAV_PARAM_TYPE_REAL32)
    # A mission plan uploaded through it, read back and cleared, as
    # QGroundControl does on every connection.
    plan = [(0.0, 0.0, -2.0), (3.0, 1.5, -2.5), (-1.0, 4.0, -3.0)]
    out["plan_upload"] = upload_plan(m, sysid, plan)
    out["plan_readback"] = download_plan(m, sysid)
    out["plan_sent"] = [[round(v, 4) for v in w] for w in plan]
    m.mav.mission_clear_all_send(sysid, 1, 0)
    out["plan_clear"] = wait(m, lambda x: x.get_type() == "MISSION_ACK" and x.get_srcComponent() == 1, 3, "MISSION_ACK of the clear").type
    out["plan_after_clear"] = len(download_plan(m, sysid))
    # Arm and disarm through it.
    m.mav.command_long_send(sysid, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)
    out["arm_ack"] = ack_for(m, 1, 400)
    wait(m, lambda x: x.get_type() == "HEARTBEAT" and x.get_srcComponent() == 1 and x.base_mode & 128, 3, "armed")
    m.mav.command_long_send(sysid, 1, 400, 0, 0, 0, 0, 0, 0, 0, 0)
    out["disarm_ack"] = ack_for(m, 1, 400)
    wait(m, lambda x: x.get_type() == "HEARTBEAT" and x.get_srcComponent() == 1 and not x.base_mode & 128, 3, "disarmed")
    # Who may command. Meanwhile our own link `m` is kept read (keep_reading).
    stranger = conn(a.connect, 77, key)
    beat(stranger)
    time.sleep(0.3)
    drain(m)
    stranger.mav.command_long_send(sysid, 191, USER_5, 0, 0, 0, 0, 0, 0, 0, 0)
    out["unlisted_ack"] = ack_for(stranger, 191, USER_5, keep_reading=m)
    unsigned = conn(a.connect, 255)
    beat(unsigned)
    unsigned.mav.command_long_send(sysid, 191, USER_5, 0, 0, 0, 0, 0, 0, 0, 0)
    out["unsigned_ack"] = ack_for(unsigned, 191, USER_5, 1.0, keep_reading=m)
    wrong = conn(a.connect, 255, bytes(32))
    wrong.mav.command_long_send(sysid, 191, USER_5, 0, 0, 0, 0, 0, 0, 0, 0)
    out["wrong_key_ack"] = ack_for(wrong, 191, USER_5, 1.0, keep_reading=m)
    # A signed command, sent once and answered once; then the very same bytes
    # again (a replay). The drops on our socket over that exchange say
    # whether anything addressed to us was lost on our side.
    drain(m)
    drops_before = socket_drops(m)
    buf = mavlink2.MAVLink_command_long_message(sysid, 191, USER_5, 0, 0, 0, 0, 0, 0, 0, 0).pack(m.mav)
    m.write(buf)
    out["signed_ack"] = ack_for(m, 191, USER_5)
    drops_after = socket_drops(m)
    out["signed_exchange_socket_drops"] = None if drops_before is None else drops_after - drops_before
    m.write(buf)
    out["replayed_ack"] = ack_for(m, 191, USER_5, 1.0)
    # The status line counts the refusals.
    m.mav.command_long_send(sysid, 191, USER_5, 0, 0, 0, 0, 0, 0, 0, 0)
    st = wait(m, lambda x: x.get_type() == "STATUSTEXT" and x.text.startswith("status:"), 3, "status")
    out["status"] = st.text
    # Missions: find ours, start it, watch, abort half-way.
    m.mav.command_long_send(sysid, 191, USER_5, 0, 1, 0, 0, 0, 0, 0, 0)
    index = None
    end = time.time() + 3
    while time.time() < end and index is None:
        t = m.recv_match(type="STATUSTEXT", blocking=True, timeout=0.2)
        if t is not None and t.text.startswith("mission ") and t.text.split(": ", 1)[1].startswith(a.mission + " "):
            index = int(t.text[len("mission "):].split(":")[0])
    if index is None:
        raise SystemExit(f"mission {a.mission} not listed")
    m.mav.command_long_send(sysid, 191, USER_1, 0, index, 0, 0, 0, 0, 0, 0)
    out["start_ack"] = ack_for(m, 191, USER_1)
    names = set()
    errs = []
    end = time.time() + 40
    while time.time() < end:
        v = wait(m, lambda x: x.get_srcComponent() == 191, 40, "telemetry", ["NAMED_VALUE_FLOAT", "DEBUG_VECT"])
        if v.get_type() == "NAMED_VALUE_FLOAT":
            names.add(v.name)
            if v.name == "err":
                errs.append(v.value)
        else:
            names.add("DEBUG_VECT:" + v.name)
        # Half-way through the 12 s mission (telemetry at 5 Hz, the climb first).
        if len(errs) >= 30 and len(names) >= 10:
            break
    out["named_values"] = sorted(names)
    out["err_samples"] = len(errs)
    m.mav.command_long_send(sysid, 191, USER_2, 0, 0, 0, 0, 0, 0, 0, 0)
    out["abort_ack"] = ack_for(m, 191, USER_2)
    # The HOLD and the result, in whichever order they come.
    end = time.time() + 8
    while time.time() < end and ("hold_armed" not in out or "result" not in out):
        x = wait(m, lambda x: x.get_type() in ("HEARTBEAT", "STATUSTEXT"), 8, "HOLD and the result")
        if x.get_type() == "HEARTBEAT" and x.get_srcComponent() == 1 and x.custom_mode == HOLD:
            out["hold_armed"] = bool(x.base_mode & 128)
        elif x.get_type() == "STATUSTEXT" and x.text.startswith("result "):
            out["result"] = x.text
    print(json.dumps(out))


if __name__ == "__main__":
    main()
