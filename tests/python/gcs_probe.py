"""Issue 29's probe of a running `quadapt fly` as a stranger on a ground-station
network would run it: `quadapt sitl` (PX4) and `quadapt fly` with a `udpin`
ground-station endpoint and signing on, then
  - one unsigned HEARTBEAT from system 77, and the datagrams it receives in 5 s;
  - floods of unsigned frames (COMMAND_LONG with command 42424, outside the
    common dialect; HEARTBEAT) and the bridge's RSS before and after each.
Prints one JSON line. Usage:
    python tests/python/gcs_probe.py --bin target/release/quadapt [--frames 1000000]
"""
import argparse, json, os, re, shutil, socket, subprocess, sys, tempfile, time

from pymavlink.dialects.v20 import common as mav

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def rss_kb(pid):
    with open(f"/proc/{pid}/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1])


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
    text = text.replace('url = "udpin:127.0.0.1:14540"', f'url = "udpout:{api}"')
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
        floods = {
            "command_long_42424": mav.MAVLink_command_long_message(1, 1, 42424, 0, 0, 0, 0, 0, 0, 0, 0).pack(link),
            "heartbeat": mav.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3).pack(link),
        }
        for name, frame in floods.items():
            before = rss_kb(fly.pid)
            flood = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            for i in range(a.frames):
                flood.sendto(frame, bridge)
                if i % 2000 == 0:
                    time.sleep(0.002)  # paced, so that the kernel does not drop most of them
            time.sleep(2)
            out[name] = {"frames": a.frames, "rss_kb_before": before, "rss_kb_after": rss_kb(fly.pid)}
    finally:
        fly.kill()
        sitl.kill()
        fly.wait()
        sitl.wait()
        shutil.rmtree(d, ignore_errors=True)
    print(json.dumps(out))


if __name__ == "__main__":
    sys.exit(main())
