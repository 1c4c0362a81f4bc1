"""What the autopilot said around a fault: read a fault flight's tlogs
(`proxy.tlog`: the offboard link both ways; `test-link.tlog`: ArduCopter's
SERIAL1) with pymavlink's ardupilotmega dialect and print, with times
relative to the fault (Unix seconds, or the mission time given), every change
of the fields the fault table reads:

  HEARTBEAT custom_mode / base_mode armed bit / system_status,
  STATUSTEXT, EVENT (id 410) ids, GPS_RAW_INT fix_type / satellites,
  EKF_STATUS_REPORT (193) flags, ESTIMATOR_STATUS (230) flags,
  ODOMETRY reset_counter, LOCAL_POSITION_NED jumps (a step the velocity
  does not explain), SYS_STATUS / BATTERY_STATUS voltage and remaining,
  and the gaps in our setpoints (SET_POSITION_TARGET_LOCAL_NED, id 84).

usage: fault_timeline.py TLOG FAULT_UNIX_S [FROM_S TO_S]
"""
import sys

from pymavlink import mavutil

EKF_FLAGS = [
    (1, "ATTITUDE"), (2, "VEL_HORIZ"), (4, "VEL_VERT"), (8, "POS_HORIZ_REL"),
    (16, "POS_HORIZ_ABS"), (32, "POS_VERT_ABS"), (64, "POS_VERT_AGL"),
    (128, "CONST_POS_MODE"), (256, "PRED_POS_HORIZ_REL"), (512, "PRED_POS_HORIZ_ABS"),
]
# EKF_STATUS_REPORT (ardupilotmega EKF_STATUS_FLAGS) and ESTIMATOR_STATUS
# (common ESTIMATOR_STATUS_FLAGS) share bits 1..512, not the higher ones.
AP_EXTRA = [(1024, "EKF_UNINITIALIZED"), (32768, "EKF_GPS_GLITCHING")]
PX4_EXTRA = [(1024, "GPS_GLITCH"), (2048, "ACCEL_ERROR")]


def flag_names(v, extra):
    return "|".join(n for b, n in EKF_FLAGS + extra if v & b) or "0"


def main(path, fault, lo=-5.0, hi=60.0):
    log = mavutil.mavlink_connection(path, dialect="ardupilotmega")
    last = {}
    prev_pos = None
    last_sp = None
    n_sp_after = 0

    def say(t, what):
        rel = t - fault
        if lo <= rel <= hi:
            print(f"{rel:+8.3f} s  {what}")

    shown = {}

    def changed(key, value, t, what):
        # A change, or the state at the window's start.
        if last.get(key) != value or (not shown.get(key) and t - fault >= lo):
            last[key] = value
            if lo <= t - fault <= hi:
                shown[key] = True
            say(t, what)

    while True:
        m = log.recv_match(blocking=False)
        if m is None:
            break
        k = m.get_type()
        if k == "BAD_DATA":
            continue
        t = m._timestamp
        comp = m.get_srcComponent()
        if k == "SET_POSITION_TARGET_LOCAL_NED" and comp == 191:
            if last_sp is not None and t - last_sp > 0.15:
                say(t, f"our setpoints: gap of {t - last_sp:.3f} s ended")
            if t > fault:
                n_sp_after += 1
            last_sp = t
            continue
        if comp != 1:
            continue
        if k == "HEARTBEAT":
            changed("mode", m.custom_mode, t, f"HEARTBEAT custom_mode {m.custom_mode} ({m.custom_mode:#x})")
            changed("armed", m.base_mode & 128, t, f"HEARTBEAT armed={bool(m.base_mode & 128)}")
            changed("status", m.system_status, t, f"HEARTBEAT system_status {m.system_status}")
        elif k == "STATUSTEXT":
            say(t, f"STATUSTEXT sev {m.severity}: {m.text}")
        elif k == "EVENT":
            say(t, f"EVENT id {m.id} ({m.id:#x}) seq {m.sequence}")
        elif k == "GPS_RAW_INT":
            changed("fix", (m.fix_type, m.satellites_visible), t, f"GPS_RAW_INT fix_type {m.fix_type} sats {m.satellites_visible} eph {m.eph}")
        elif k == "EKF_STATUS_REPORT":
            changed("ekf", m.flags, t, f"EKF_STATUS_REPORT flags {m.flags:#06x} {flag_names(m.flags, AP_EXTRA)} (vel {m.velocity_variance:.2f} pos_h {m.pos_horiz_variance:.2f} pos_v {m.pos_vert_variance:.2f})")
            changed("ekfvar", m.pos_horiz_variance > 0.5, t, f"EKF_STATUS_REPORT pos_horiz_variance {m.pos_horiz_variance:.2f} vel {m.velocity_variance:.2f}")
        elif k == "ESTIMATOR_STATUS":
            changed("est", m.flags, t, f"ESTIMATOR_STATUS flags {m.flags:#06x} {flag_names(m.flags, PX4_EXTRA)} (pos_horiz_ratio {m.pos_horiz_ratio:.2f} vel_ratio {m.vel_ratio:.2f})")
        elif k == "ODOMETRY":
            changed("reset", m.reset_counter, t, f"ODOMETRY reset_counter {m.reset_counter} pos ({m.x:.2f}, {m.y:.2f}, {m.z:.2f})")
        elif k == "LOCAL_POSITION_NED":
            if prev_pos is not None:
                pt, px, py, pz, vx, vy, vz = prev_pos
                dt = m.time_boot_ms / 1e3 - pt
                if 0 < dt < 1.0:
                    ex = (m.x - px) - vx * dt
                    ey = (m.y - py) - vy * dt
                    ez = (m.z - pz) - vz * dt
                    if (ex * ex + ey * ey + ez * ez) ** 0.5 > 0.15:
                        say(t, f"LOCAL_POSITION_NED step not explained by velocity: ({ex:+.2f}, {ey:+.2f}, {ez:+.2f}) m over {dt * 1e3:.0f} ms")
                elif dt <= 0:
                    say(t, f"LOCAL_POSITION_NED time_boot_ms went back: {pt:.3f} -> {m.time_boot_ms / 1e3:.3f} s")
                elif dt >= 1.0:
                    say(t, f"LOCAL_POSITION_NED gap of {dt:.2f} s (vehicle clock)")
            prev_pos = (m.time_boot_ms / 1e3, m.x, m.y, m.z, m.vx, m.vy, m.vz)
        elif k == "SYS_STATUS":
            changed("volt", round(m.voltage_battery / 1000.0, 1), t, f"SYS_STATUS voltage {m.voltage_battery / 1000.0:.2f} V remaining {m.battery_remaining} %")
        elif k == "BATTERY_STATUS":
            changed("batt", (m.battery_remaining, getattr(m, "charge_state", None)), t, f"BATTERY_STATUS remaining {m.battery_remaining} % charge_state {getattr(m, 'charge_state', None)}")
        elif k == "EXTENDED_SYS_STATE":
            changed("landed", m.landed_state, t, f"EXTENDED_SYS_STATE landed_state {m.landed_state}")
    if last_sp is not None:
        say(last_sp, f"our last setpoint ({n_sp_after} after the fault)")


if __name__ == "__main__":
    a = sys.argv[1:]
    main(a[0], float(a[1]), *(float(x) for x in a[2:4]))
