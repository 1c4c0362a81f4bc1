"""The position estimate against the simulator's truth around a fault:
LOCAL_POSITION_NED (the autopilot's estimate) against SIMSTATE (164,
ArduCopter SITL, on the test link) or HIL_STATE_QUATERNION (115, PX4 SIH,
streamed on the offboard link), both turned into metres north/east/down.
The estimate's offset from the truth over the 10 s before the fault is
taken out, and what is left is printed every STEP seconds: how far the
estimate was off (and, from the truth, how far the vehicle itself moved off
its pre-fault track is in log.csv).

usage: fault_truth.py TLOG FAULT_UNIX_S [FROM_S TO_S STEP_S]
"""
import bisect
import math
import sys

from pymavlink import mavutil


def main(path, fault, lo=-2.0, hi=15.0, step=0.25):
    log = mavutil.mavlink_connection(path, dialect="ardupilotmega")
    truth = []  # (t, lat deg, lon deg, alt m)
    est = []  # (t, n, e, d)
    while True:
        m = log.recv_match(blocking=False)
        if m is None:
            break
        k = m.get_type()
        t = getattr(m, "_timestamp", 0.0)
        if k == "SIMSTATE":
            truth.append((t, m.lat / 1e7, m.lng / 1e7, 0.0))
        elif k == "HIL_STATE_QUATERNION":
            truth.append((t, m.lat / 1e7, m.lon / 1e7, m.alt / 1e3))
        elif k == "LOCAL_POSITION_NED" and m.get_srcComponent() == 1:
            est.append((t, m.x, m.y, m.z))
    if not truth or not est:
        print(f"no truth ({len(truth)}) or estimate ({len(est)}) in {path}")
        return
    lat0, lon0, alt0 = truth[0][1], truth[0][2], truth[0][3]
    k_n = 111_320.0
    k_e = 111_320.0 * math.cos(math.radians(lat0))
    tt = [x[0] for x in truth]

    def truth_at(t):
        i = min(max(bisect.bisect_left(tt, t), 1), len(tt) - 1)
        a, b = truth[i - 1], truth[i]
        w = 0.0 if b[0] == a[0] else min(max((t - a[0]) / (b[0] - a[0]), 0.0), 1.0)
        lat = a[1] + w * (b[1] - a[1])
        lon = a[2] + w * (b[2] - a[2])
        alt = a[3] + w * (b[3] - a[3])
        return ((lat - lat0) * k_n, (lon - lon0) * k_e, -(alt - alt0))

    diffs = []
    for t, n, e, d in est:
        tn, te, td = truth_at(t)
        diffs.append((t - fault, n - tn, e - te, d - td))
    pre = [x for x in diffs if -10.0 <= x[0] < 0.0]
    if not pre:
        print("no samples before the fault")
        return
    off = [sum(x[i] for x in pre) / len(pre) for i in (1, 2, 3)]
    # Truth has no height for SIMSTATE: say so instead of printing noise.
    has_alt = any(x[3] for x in truth)
    print(f"estimate - truth, offset of the 10 s before taken out ({len(pre)} samples); N E{' D' if has_alt else ''} m")
    nxt = lo
    worst = (0.0, None)
    for t, dn, de, dd in diffs:
        if t < lo or t > hi:
            continue
        r = (dn - off[0], de - off[1], dd - off[2])
        h = math.hypot(r[0], r[1])
        if h > worst[0]:
            worst = (h, t)
        if t >= nxt:
            nxt = t + step
            z = f" {r[2]:+6.2f}" if has_alt else ""
            print(f"{t:+7.2f} s  {r[0]:+6.2f} {r[1]:+6.2f}{z}  |h| {h:.2f}")
    print(f"largest horizontal estimate error {worst[0]:.2f} m at {worst[1]:+.2f} s")


if __name__ == "__main__":
    a = sys.argv[1:]
    main(a[0], float(a[1]), *(float(x) for x in a[2:5]))
