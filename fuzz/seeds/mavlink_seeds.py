"""Seed inputs of the mavlink_input fuzz target, written with pymavlink.

The target cuts its input into datagrams: a length byte L, then 2L+1
bytes. Each seed is a short exchange a ground station or the bridge would
send (and the telemetry an autopilot sends), one MAVLink 2 frame per
datagram, padded to the odd length with zeros (the decoder drops a partial
frame at a datagram's end).

    python fuzz/seeds/mavlink_seeds.py fuzz/corpus/mavlink_input
"""
import os
import sys

from pymavlink.dialects.v20 import common as m

out = sys.argv[1]
os.makedirs(out, exist_ok=True)
mav = m.MAVLink(None, srcSystem=255, srcComponent=190)
mav.robust_parsing = True


def datagram(msg):
    b = msg.pack(mav)
    n = max(len(b), 1)
    if n % 2 == 0:
        n += 1
    b = b + bytes(n - len(b))
    return bytes([(len(b) - 1) // 2]) + b


def seed(name, msgs):
    with open(os.path.join(out, name), "wb") as f:
        f.write(b"".join(datagram(x) for x in msgs))


hb_gcs = m.MAVLink_heartbeat_message(m.MAV_TYPE_GCS, m.MAV_AUTOPILOT_INVALID, 0, 0, m.MAV_STATE_ACTIVE, 3)
hb_px4 = m.MAVLink_heartbeat_message(m.MAV_TYPE_QUADROTOR, m.MAV_AUTOPILOT_PX4, 0x81 | 0x80, 6 << 16, m.MAV_STATE_ACTIVE, 3)
arm = m.MAVLink_command_long_message(1, 1, m.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
offboard = m.MAVLink_command_long_message(1, 1, m.MAV_CMD_DO_SET_MODE, 0, 1, 6, 0, 0, 0, 0, 0)
takeoff = m.MAVLink_command_long_message(1, 1, m.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 0, 2.5)
land = m.MAVLink_command_long_message(1, 1, m.MAV_CMD_NAV_LAND, 0, 0, 0, 0, 0, 0, 0, 0)
interval = m.MAVLink_command_long_message(1, 1, m.MAV_CMD_SET_MESSAGE_INTERVAL, 0, 32, 20000, 0, 0, 0, 0, 0)
pos_sp = m.MAVLink_set_position_target_local_ned_message(1000, 1, 1, m.MAV_FRAME_LOCAL_NED, 0b0000_1111_1100_0000, 1.0, 2.0, -2.0, 0.1, 0.2, 0.0, 0, 0, 0, 0.3, 0)
vel_sp = m.MAVLink_set_position_target_local_ned_message(1000, 1, 1, m.MAV_FRAME_BODY_OFFSET_NED, 0b0000_1101_1100_0111, 0, 0, 0, 0.5, 0.0, -0.2, 0, 0, 0, 0, 0.1)
param_set = m.MAVLink_param_set_message(1, 1, b"MPC_XY_VEL_MAX", 1.0, m.MAV_PARAM_TYPE_REAL32)
param_read = m.MAVLink_param_request_read_message(1, 1, b"MAV_SYS_ID", -1)
param_list = m.MAVLink_param_request_list_message(1, 1)
mission_count = m.MAVLink_mission_count_message(1, 1, 2, m.MAV_MISSION_TYPE_MISSION)
item = m.MAVLink_mission_item_int_message(1, 1, 0, m.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, m.MAV_CMD_NAV_WAYPOINT, 0, 1, 0, 0, 0, 0, 473977420, 85455940, 10, m.MAV_MISSION_TYPE_MISSION)
mission_req = m.MAVLink_mission_request_list_message(1, 1, m.MAV_MISSION_TYPE_MISSION)
set_mode = m.MAVLink_set_mode_message(1, 0x81, 4 << 16)
ping = m.MAVLink_ping_message(1, 0, 0, 0)
att = m.MAVLink_attitude_message(1000, 0.01, -0.02, 0.3, 0, 0, 0)
lpos = m.MAVLink_local_position_ned_message(1000, 1.0, 2.0, -1.0, 0.1, 0.2, 0.0)
ack = m.MAVLink_command_ack_message(m.MAV_CMD_COMPONENT_ARM_DISARM, m.MAV_RESULT_ACCEPTED, 0, 0, 255, 190)
ext = m.MAVLink_extended_sys_state_message(m.MAV_VTOL_STATE_UNDEFINED, m.MAV_LANDED_STATE_IN_AIR)

seed("offboard_flight", [hb_gcs, interval, arm, offboard] + [pos_sp] * 6 + [vel_sp] * 3 + [land])
seed("takeoff_guided", [hb_gcs, set_mode, arm, takeoff, pos_sp, land])
seed("params", [hb_gcs, param_list, param_read, param_set, param_read])
seed("mission_upload", [hb_gcs, mission_count, item, item, mission_req])
seed("telemetry", [hb_px4, att, lpos, ext, ack, att, lpos, ping])
