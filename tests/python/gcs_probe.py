"""Issue 29's probe of a running `quadapt fly` as a stranger on a ground-station
network would run it: `quadapt sitl` (PX4) behind a relay that records what
the bridge writes to the autopilot, and `quadapt fly` with a `udpin`
ground-station endpoint and signing on, then
  - one unsigned HEARTBEAT from system 77, and the datagrams it receives in 5 s;
  - the ids issue 29 found an unlisted system could send (SERIAL_CONTROL,
    SETUP_SIGNING, LOG_ERASE, GPS_INJECT_DATA, GPS_RTCM_DATA, vision and
    odometry inputs, gimbal manager, an ardupilotmega-only command) from
    system 77, signed with the key (so that the allowlist, not the signing
    gate, decides), three times each: how many of each reach the autopilot,
    and the same from system 255 (allowed) for comparison;
  - floods of unsigned frames of each kind (COMMAND_LONG with command 42424,
    outside the common dialect; HEARTBEAT; PARAM_REQUEST_LIST; garbage) and
    of frames signed with another key, and the bridge's RSS before and after each.
Prints one JSON line. Usage:
    python tests/python/gcs_probe.py --bin target/release/quadapt [--frames 1000000]
"""
import argparse, json, os, re, select, shutil, socket, struct, subprocess, sys, tempfile, threading, time

from pymavlink.dialects.v20 import common as mav

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def rss_kb(pid):
    with open(f"/proc/{pid}/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1])


class Relay:
    """UDP between the bridge and the SITL; counts the bridge's frames to the
    autopilot by (source system, message id, command id of a COMMAND_LONG/INT)."""

    def __init__(self, sitl_api):
        self.to_bridge = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.to_bridge.bind(("127.0.0.1", 0))
        self.to_sitl = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.to_sitl.bind(("127.0.0.1", 0))
        self.sitl, self.bridge = sitl_api, None
        self.seen, self.stop = {}, False
        threading.Thread(target=self.run, daemon=True).start()

    def addr(self):
        return "%s:%d" % self.to_bridge.getsockname()

    def count(self, data):
        i = 0
        while i + 8 <= len(data):
            if data[i] == 0xFD and i + 12 <= len(data):
                n, flags, sysid = data[i + 1], data[i + 2], data[i + 5]
                msgid = data[i + 7] | data[i + 8] << 8 | data[i + 9] << 16
                payload, hdr = data[i + 10:i + 10 + n], 10
            elif data[i] == 0xFE:
                n, flags, sysid, msgid = data[i + 1], 0, data[i + 3], data[i + 5]
                payload, hdr = data[i + 6:i + 6 + n], 6
            else:
                i += 1
                continue
            cmd = None
            if msgid in (75, 76):
                at = 28 if msgid == 76 else 30
                p = payload + bytes(40)
                cmd = p[at] | p[at + 1] << 8
            key = (sysid, msgid, cmd)
            self.seen[key] = self.seen.get(key, 0) + 1
            i += hdr + n + 2 + (13 if flags & 1 else 0)

    def run(self):
        while not self.stop:
            r, _, _ = select.select([self.to_bridge, self.to_sitl], [], [], 0.2)
            for s in r:
                data, frm = s.recvfrom(65536)
                if s is self.to_bridge:
                    self.bridge = frm
                    self.count(data)
                    self.to_sitl.sendto(data, self.sitl)
                elif self.bridge:
                    self.to_bridge.sendto(data, self.bridge)

    def reached(self, sysid, msgid, cmd=None):
        return self.seen.get((sysid, msgid, cmd), 0)


def signed_link(key, sysid):
    link = mav.MAVLink(None, srcSystem=sysid, srcComponent=190)
    link.signing.secret_key = key
    link.signing.link_id = 3
    link.signing.sign_outgoing = True
    link.signing.timestamp = int((time.time() - 1420070400) * 100000)
    return link


def blocklisted(link):
    """Frames issue 29 found an unlisted system id could send the autopilot."""
    return {
        "SERIAL_CONTROL": (126, None, mav.MAVLink_serial_control_message(10, 0, 0, 0, 4, [0] * 70).pack(link)),
        "SETUP_SIGNING": (256, None, mav.MAVLink_setup_signing_message(1, 1, [0] * 32, 0).pack(link)),
        "LOG_ERASE": (121, None, mav.MAVLink_log_erase_message(1, 1).pack(link)),
        "GPS_INJECT_DATA": (123, None, mav.MAVLink_gps_inject_data_message(1, 1, 4, [0] * 110).pack(link)),
        "GPS_RTCM_DATA": (233, None, mav.MAVLink_gps_rtcm_data_message(0, 4, [0] * 180).pack(link)),
        "VISION_POSITION_ESTIMATE": (102, None, mav.MAVLink_vision_position_estimate_message(0, 1, 2, 3, 0, 0, 0).pack(link)),
        "ODOMETRY": (331, None, mav.MAVLink_odometry_message(0, 1, 0, 1, 2, 3, [1, 0, 0, 0], 0, 0, 0, 0, 0, 0, [0] * 21, [0] * 21).pack(link)),
        "GIMBAL_MANAGER_SET_ATTITUDE": (282, None, mav.MAVLink_gimbal_manager_set_attitude_message(1, 1, 0, 0, [1, 0, 0, 0], 0, 0, 0).pack(link)),
        "COMMAND_LONG 42424 (ardupilotmega DO_START_MAG_CAL)": (76, 42424, mav.MAVLink_command_long_message(1, 1, 42424, 0, 0, 0, 0, 0, 0, 0, 0).pack(link)),
    }


def udp_drops(port):
    """Datagrams the kernel dropped at the socket bound to 127.0.0.1:port."""
    for line in open("/proc/net/udp").read().splitlines()[1:]:
        f = line.split()
        if f[1] == "0100007F:%04X" % port:
            return int(f[-1])


def refusal_counters(bridge, key):
    """The bridge's own counters for the endpoint (MAV_CMD_USER_5, param1 = 2,
    signed): the line "gcs0 refused: unsigned N badsig N replay N sysid N"."""
    link = signed_link(key, 255)
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.settimeout(0.2)
    rx = mav.MAVLink(None)
    rx.robust_parsing = True
    parts, end = {}, time.time() + 5
    while time.time() < end:
        s.sendto(mav.MAVLink_command_long_message(1, 191, 31014, 0, 2, 0, 0, 0, 0, 0, 0).pack(link), bridge)
        t_ask = time.time()
        while time.time() < t_ask + 0.5:
            try:
                data = s.recv(65536)
            except socket.timeout:
                continue
            for m in rx.parse_buffer(data) or []:
                if m.get_type() != "STATUSTEXT":
                    continue
                text = parts.pop(m.id, "") + m.text
                if m.id and len(m.text) == 50:
                    parts[m.id] = text
                elif text.startswith("gcs0 refused: "):
                    w = text.split()[2:]
                    return {w[i]: int(w[i + 1]) for i in range(0, len(w) - 1, 2)}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--bin", required=True)
    ap.add_argument("--frames", type=int, default=1_000_000)
    a = ap.parse_args()
    a.bin = os.path.abspath(a.bin)
    d = tempfile.mkdtemp(prefix="gcs-probe-")
    key = os.path.join(d, "signing.key")
    with open(key, "wb") as f:
        f.write(bytes(range(32)))
    os.chmod(key, 0o600)
    sitl = subprocess.Popen([a.bin, "sitl", "--vehicle", "px4", "--api", "udpin:127.0.0.1:0", "--gcs", "none",
                             "--duration", "600"], cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    first = sitl.stdout.readline()
    api = re.search(r"api=(\S+)", first).group(1)
    cfg = os.path.join(d, "px4.toml")
    text = open(os.path.join(ROOT, "config/px4-sitl.toml")).read()
    h, p = api.rsplit(":", 1)
    relay = Relay((h, int(p)))
    text = text.replace('url = "udpin:127.0.0.1:14540"', f'url = "udpout:{relay.addr()}"')
    text += f'\n[[gcs]]\nurl = "udpin:127.0.0.1:0"\n\n[ground]\nsigning_key_file = "{key}"\n'
    open(cfg, "w").write(text)
    err = open(os.path.join(d, "fly.stderr"), "w")
    fly = subprocess.Popen([a.bin, "fly", "--config", cfg, "--out", os.path.join(d, "runs")], cwd=d,
                           stdout=subprocess.DEVNULL, stderr=err, env=dict(os.environ, RUST_LOG="quadapt=info"))
    out = {"bin": a.bin}
    try:
        bridge = None
        for _ in range(400):
            m = re.search(r"ground-station endpoint open.*local=(\S+)", open(os.path.join(d, "fly.stderr")).read())
            if m:
                h, p = m.group(1).rsplit(":", 1)
                bridge = (h, int(p))
                break
            time.sleep(0.05)
        time.sleep(5)  # the autopilot found, its telemetry flowing
        link = mav.MAVLink(None, srcSystem=77, srcComponent=190)
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.sendto(mav.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3).pack(link), bridge)
        s.settimeout(0.2)
        got, end = 0, time.time() + 5
        while time.time() < end:
            try:
                s.recv(65536)
                got += 1
            except socket.timeout:
                pass
        out["stranger_datagrams_5s"] = got
        reached = {}
        for sysid in (77, 255):
            frames = blocklisted(signed_link(bytes(range(32)), sysid))
            for name, (msgid, cmd, _) in frames.items():
                reached.setdefault(name, {})["before_%d" % sysid] = relay.reached(sysid, msgid, cmd)
            for _ in range(3):
                for name, (_, _, frame) in blocklisted(signed_link(bytes(range(32)), sysid)).items():
                    s.sendto(frame, bridge)
                    time.sleep(0.01)
            time.sleep(1.5)
            for name, (msgid, cmd, _) in frames.items():
                r = reached[name]
                r["from_%d_signed_reached_autopilot" % sysid] = relay.reached(sysid, msgid, cmd) - r.pop("before_%d" % sysid)
        out["blocklisted_of_3_each"] = reached
        wrong = signed_link(bytes([0xEE] * 32), 255)
        floods = {
            "command_long_42424": mav.MAVLink_command_long_message(1, 1, 42424, 0, 0, 0, 0, 0, 0, 0, 0).pack(link),
            "heartbeat": mav.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3).pack(link),
            "param_request_list": mav.MAVLink_param_request_list_message(1, 1).pack(link),
            "garbage_40_bytes": bytes((i * 97 + 13) & 0xFF for i in range(40)),
            "command_long_signed_other_key": mav.MAVLink_command_long_message(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0).pack(wrong),
        }
        for name, frame in floods.items():
            before = rss_kb(fly.pid)
            flood = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            for i in range(a.frames):
                flood.sendto(frame, bridge)
                if i % 2000 == 0:
                    time.sleep(0.002)  # paced, so that the kernel does not drop most of them
            time.sleep(2)
            out[name] = {"frames": a.frames, "rss_kb_before": before, "rss_kb_after": rss_kb(fly.pid),
                         "kernel_drops_so_far": udp_drops(bridge[1]),
                         "refused_so_far": refusal_counters(bridge, bytes(range(32)))}
    finally:
        relay.stop = True
        fly.kill()
        sitl.kill()
        fly.wait()
        sitl.wait()
        shutil.rmtree(d, ignore_errors=True)
    print(json.dumps(out))


if __name__ == "__main__":
    sys.exit(main())
