"""MAVSDK-Python (4.x, in-process C++ library) flies `quadapt sitl`:
connect, health, arm, take off, offboard velocity, hold, land, disarm.

Usage: sitl_mavsdk.py --connect HOST:PORT [--vehicle px4|ardupilot]
(udpout to the SITL's API address; it answers whoever speaks to it)
Prints one JSON line with the measurements; exits non-zero on any failure.
"""

import argparse
import asyncio
import json
import sys
import time

from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.action import ActionAsync, ActionError
from mavsdk.asyncio.plugins.offboard import OffboardAsync, VelocityNedYaw
from mavsdk.asyncio.plugins.telemetry import FlightMode, TelemetryAsync

# Commanded velocity (m/s, NED) and the tolerance on the measured mean velocity.
V_NORTH, V_EAST = 1.0, 0.5
TOL_MPS = 0.15
# Seconds the vehicle has to stop in HOLD; altitude kept while flying offboard.
HOLD_S = 2.0
# Stopped: both horizontal components under STOP_MPS; holding: never faster
# than HOLD_CREEP_MPS after that.
STOP_MPS = 0.2
HOLD_CREEP_MPS = 0.6
ALT_TOL_M = 0.3


def fail(msg):
    print(f"FAIL: {msg}", file=sys.stderr, flush=True)
    sys.exit(1)


async def wait_for(what, predicate, timeout_s, period_s=0.1):
    deadline = time.monotonic() + timeout_s
    last = None
    while time.monotonic() < deadline:
        last = await predicate()
        if last:
            return last
        await asyncio.sleep(period_s)
    fail(f"timed out after {timeout_s} s waiting for {what} (last: {last!r})")


async def fly(connect, vehicle):
    config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with Mavsdk(config) as mavsdk:
        await mavsdk.add_any_connection(f"udpout://{connect}")
        system = await mavsdk.first_autopilot(timeout_s=15.0)
        if system is None:
            fail("no autopilot discovered")
        tel = TelemetryAsync(system)
        action = ActionAsync(system)
        offboard = OffboardAsync(system)
        result = {"vehicle": vehicle}

        async def healthy():
            return await tel.health_all_ok()

        await wait_for("health_all_ok", healthy, 20.0)
        health = await tel.health()
        result["health"] = {
            k: getattr(health, k)
            for k in (
                "is_gyrometer_calibration_ok",
                "is_accelerometer_calibration_ok",
                "is_local_position_ok",
                "is_global_position_ok",
                "is_home_position_ok",
                "is_armable",
            )
        }

        async def down():
            return (await tel.position_velocity_ned()).position.down_m

        if vehicle == "ardupilot":
            # Copter flies offboard in GUIDED: take off from GUIDED.
            await action.set_takeoff_altitude(2.5)
        # PX4 refuses to arm for its first seconds (SIH: "heading estimate
        # not stable") after MAVSDK's health is all ok: ask again, as a
        # ground station's pilot would, for up to 15 s.
        deadline = time.monotonic() + 15.0
        while True:
            try:
                await action.arm()
                break
            except ActionError as e:
                if time.monotonic() > deadline:
                    fail(f"arming refused for 15 s: {e}")
                await asyncio.sleep(0.5)

        async def armed():
            return await tel.armed()

        await wait_for("armed", armed, 5.0)
        # The climb is measured from where the vehicle armed: PX4's local
        # origin can sit tenths of a metre off the ground when its estimator
        # has just come good (SIH: "position valid again" a second before).
        ground_down = await down()
        result["ground_down_m"] = ground_down
        await action.takeoff()

        async def at_altitude():
            return await down() < ground_down - 2.2

        await wait_for("take-off to 2.5 m", at_altitude, 15.0)

        async def in_air():
            return await tel.in_air()

        await wait_for("in_air", in_air, 5.0)

        # Within 0.3 m of the take-off altitude PX4 (and `quadapt sitl
        # --vehicle px4`) is still in TAKEOFF for a moment, and holds once it
        # is done; Copter stays in GUIDED.
        if vehicle == "px4":

            async def holding():
                return (await tel.flight_mode()) == FlightMode.HOLD

            await wait_for("HOLD after the take-off", holding, 10.0)
        await asyncio.sleep(1.0)
        result["takeoff_down_m"] = await down()
        result["mode_after_takeoff"] = (await tel.flight_mode()).name

        # MAVSDK sends one setpoint, then asks for OFFBOARD; it then streams at 20 Hz.
        # Yaw 90 deg: keep the heading the vehicle booted with (east).
        await offboard.set_velocity_ned(VelocityNedYaw(0.0, 0.0, 0.0, 90.0))
        await offboard.start()

        async def offboard_mode():
            return (await tel.flight_mode()) == FlightMode.OFFBOARD

        if vehicle == "px4":
            await wait_for("OFFBOARD in HEARTBEAT", offboard_mode, 3.0)
        await offboard.set_velocity_ned(VelocityNedYaw(V_NORTH, V_EAST, 0.0, 90.0))
        # Let the velocity loop settle (tau 0.45 s), then measure over 4 s.
        # The check is on the vehicle's own velocity, sampled at 10 Hz over
        # the window: PX4 SIH runs in lockstep, below real time on a loaded
        # machine, so distance over wall-clock time reads slow (0.65 x the
        # commanded velocity in one fresh-machine run) while the vehicle flies
        # the setpoint. The distance over wall time is reported beside it.
        await asyncio.sleep(2.0)
        p0 = (await tel.position_velocity_ned()).position
        t0 = time.monotonic()
        samples = []
        while time.monotonic() - t0 < 4.0:
            v = (await tel.position_velocity_ned()).velocity
            samples.append((v.north_m_s, v.east_m_s))
            await asyncio.sleep(0.1)
        pv = await tel.position_velocity_ned()
        t1 = time.monotonic()
        p1 = pv.position
        vn = sum(s[0] for s in samples) / len(samples)
        ve = sum(s[1] for s in samples) / len(samples)
        result["mean_velocity_ned"] = [vn, ve]
        result["velocity_samples"] = len(samples)
        result["distance_over_wall_time_ned"] = [
            (p1.north_m - p0.north_m) / (t1 - t0),
            (p1.east_m - p0.east_m) / (t1 - t0),
        ]
        result["reported_velocity_ned"] = [pv.velocity.north_m_s, pv.velocity.east_m_s]
        result["tolerance_mps"] = TOL_MPS
        if abs(vn - V_NORTH) > TOL_MPS or abs(ve - V_EAST) > TOL_MPS:
            fail(f"flew at a mean ({vn:.3f}, {ve:.3f}) m/s over {len(samples)} samples, commanded ({V_NORTH}, {V_EAST})")
        if abs(p1.down_m - result["takeoff_down_m"]) > ALT_TOL_M:
            fail(f"altitude drifted: {p1.down_m} vs {result['takeoff_down_m']}")

        await offboard.stop()
        t_stop = time.monotonic()
        # Position and velocity from the stop on, every 0.5 s, so that a
        # failure shows how the vehicle came to rest (or did not).
        hold_trace = []
        result["hold_trace_t_n_e_vn_ve"] = hold_trace

        async def sample():
            pv = await tel.position_velocity_ned()
            t = time.monotonic() - t_stop
            if not hold_trace or t - hold_trace[-1][0] >= 0.5:
                p, v = pv.position, pv.velocity
                hold_trace.append([round(x, 3) for x in (t, p.north_m, p.east_m, v.north_m_s, v.east_m_s)])
            return pv.velocity

        async def hold_mode():
            await sample()
            return (await tel.flight_mode()) == FlightMode.HOLD

        await wait_for("HOLD after offboard.stop()", hold_mode, 3.0)
        result["mode_after_offboard_stop"] = (await tel.flight_mode()).name

        # Hold means the vehicle brakes to a stop within HOLD_S of the stop,
        # then stays put until HOLD_S. Staying put is a looser bound:
        # PX4 holds its estimated position, and its estimator pulls the
        # position toward GPS after a fast leg, so the vehicle creeps back
        # (up to 0.68 m/s measured on PX4 SIH, 2-8 s into HOLD, while the
        # estimated position still moved on by 0.8 m); the emulator's
        # position hold overshoots and comes back at up to 0.3 m/s.
        def speed_ne(v):
            return max(abs(v.north_m_s), abs(v.east_m_s))

        stopped_after = None
        fastest_after_stop = 0.0
        while time.monotonic() - t_stop < HOLD_S:
            v = await sample()
            result["velocity_in_hold_ned"] = [v.north_m_s, v.east_m_s, v.down_m_s]
            if stopped_after is None and speed_ne(v) <= STOP_MPS:
                stopped_after = time.monotonic() - t_stop
            elif stopped_after is not None:
                fastest_after_stop = max(fastest_after_stop, speed_ne(v))
            await asyncio.sleep(0.1)
        result["stopped_after_s"] = stopped_after
        result["fastest_after_stop_mps"] = fastest_after_stop
        if stopped_after is None:
            fail(
                f"not stopped {HOLD_S} s into HOLD: velocity {result['velocity_in_hold_ned']} m/s (NED);"
                f" t, north, east, vn, ve since the stop: {hold_trace}"
            )
        if fastest_after_stop > HOLD_CREEP_MPS:
            fail(
                f"stopped {stopped_after:.1f} s into HOLD, then moved at {fastest_after_stop:.2f} m/s;"
                f" t, north, east, vn, ve since the stop: {hold_trace}"
            )

        await action.land()
        t_land = time.monotonic()

        async def landed():
            return not await tel.in_air()

        # PX4 SIH descends at MPC_LAND_SPEED and its land detector then
        # waits for low thrust: 15.0 s from "Landing at current position"
        # to "Landing detected" in one run (30 s is the bridge's own
        # flight.landing_timeout_s default).
        await wait_for("landed", landed, 30.0)
        result["landed_after_s"] = time.monotonic() - t_land
        try:
            await action.disarm()
        except Exception as e:  # already disarmed by the land detector is fine
            result["disarm_note"] = str(e)

        async def disarmed():
            return not await tel.armed()

        await wait_for("disarmed", disarmed, 8.0)
        result["home_ok"] = (await tel.health()).is_home_position_ok
        print(json.dumps(result), flush=True)


def main():
    global TOL_MPS, HOLD_S, HOLD_CREEP_MPS, ALT_TOL_M
    ap = argparse.ArgumentParser()
    ap.add_argument("--connect", required=True)
    ap.add_argument("--vehicle", default="px4", choices=["px4", "ardupilot"])
    # Real firmware (PX4 SIH) still accelerates over the measured window.
    ap.add_argument("--tolerance", type=float, default=TOL_MPS, help="m/s on the mean velocity")
    ap.add_argument("--hold-s", type=float, default=HOLD_S, help="seconds to stop in HOLD")
    ap.add_argument("--hold-creep", type=float, default=HOLD_CREEP_MPS, help="m/s allowed in HOLD once stopped")
    ap.add_argument("--alt-tol", type=float, default=ALT_TOL_M, help="m of altitude drift in offboard")
    args = ap.parse_args()
    TOL_MPS, HOLD_S, HOLD_CREEP_MPS, ALT_TOL_M = args.tolerance, args.hold_s, args.hold_creep, args.alt_tol
    asyncio.run(asyncio.wait_for(fly(args.connect, args.vehicle), timeout=90))


if __name__ == "__main__":
    main()
