"""The companion over real MAVLink (MAVSDK ⇄ the built-in copters) and real Zenoh.

Each test flies a short mission in real time: take-off and the QP's velocity, the battery
cycle, losing the ground station, a pilot taking over, neighbours beyond 2R.
"""

from __future__ import annotations

import asyncio
import time

import msgspec
import numpy as np
import pytest

from gammawatch.companion.link import BATTERY_HZ
from gammawatch.protocol import Ack, Certificate, Command, DroneState, Fsm, Refusal, Verb, encode, search_spec
from gammawatch.protocol.session import companion_session
from gammawatch.sitl.vehicles.ardupilot import CopterMode

pytestmark = [pytest.mark.slow, pytest.mark.timeout(180)]


def velocity(world, k: int = 0) -> np.ndarray:
    return np.array(world.server.vehicles[k].dynamics.velocity[:2])


def position(world, k: int = 0) -> np.ndarray:
    return np.array(world.server.vehicles[k].dynamics.position[:2])


async def test_takes_off_and_flies_the_qp_velocity(world_factory) -> None:
    async with world_factory() as world:
        c = world.companions["d1"]
        await world.until(lambda: world.fsm() is Fsm.AIRBORNE, 40, "airborne")
        await world.until(lambda: c.last_step is not None, 5, "a first QP")
        start = position(world)
        commanded, flown = [], []
        for _ in range(60):  # 6 s
            commanded.append(c.last_step.solution.u.copy())
            flown.append(velocity(world))
            assert c.last_step.solution.ok
            await asyncio.sleep(0.1)
        commanded, flown = np.array(commanded), np.array(flown)
        assert np.abs(commanded).max() <= world.cfg.controller.u_max + 1e-6  # the box of eq. 17
        assert np.linalg.norm(commanded, axis=1).mean() > 0.1  # the search asks to move
        # the vehicle follows the setpoints a few ticks late (MAVLink, then its 0.3 s response)
        lag = 5
        error = np.linalg.norm(flown[lag:] - commanded[:-lag], axis=1).mean()
        assert error < 0.08, error
        assert np.linalg.norm(position(world) - start) > 0.3


async def test_returns_lands_on_low_battery_and_takes_off_after_charging(world_factory) -> None:
    # K_chg six times the paper's: 17 s of flight from full, 8 s of charge
    async with world_factory(battery_speed=6.0) as world:
        c, seen = world.companions["d1"], []
        lowest = np.inf
        landed_at = []  # where it was when it reached CHARGING after a landing

        def track() -> bool:
            f = world.fsm()
            if not seen or seen[-1] is not f:
                if f is Fsm.CHARGING and seen and seen[-1] is Fsm.LANDING:
                    landed_at.append(position(world))
                seen.append(f)
            nonlocal lowest
            if world.server.vehicles[0].dynamics.position[2] > 0.2 and f is not Fsm.LANDING:
                lowest = min(lowest, world.server.vehicles[0].battery.remaining_mah)
            return Fsm.CHARGING in seen and seen[-1] is Fsm.AIRBORNE and seen.count(Fsm.AIRBORNE) >= 2

        await world.until(track, 120, "a flight, a landing, a charge and a second take-off")
        assert Fsm.LANDING in seen and seen.index(Fsm.LANDING) < seen.index(Fsm.CHARGING, seen.index(Fsm.LANDING))
        pad = np.array(world.cfg.drones[0].pad)
        cfg = world.cfg
        mah_per_E = 5000.0 / cfg.companion.E_full
        # it landed when E reached E_min over its pad. Before the descent E stayed above E_min
        # but for what the drone drains while the gauge catches up: one battery report (2 Hz),
        # one control tick, and one whole percent (the gauge's resolution)
        margin = cfg.controller.K_chg * (1 / BATTERY_HZ + 1 / cfg.companion.control_rate) + cfg.companion.E_full / 100
        assert lowest >= (cfg.controller.E_min - margin) * mah_per_E, (lowest / mah_per_E, cfg.controller.E_min, margin)
        assert c.drain.value == pytest.approx(world.cfg.controller.K_chg, rel=0.3)
        assert landed_at, seen
        # it landed on its pad, within the distance at which a pad charges
        assert np.linalg.norm(landed_at[0] - pad) <= cfg.controller.d_chg, (landed_at[0], pad)


async def test_a_commanded_landing_descends_in_guided_over_the_pad_and_the_autopilot_touches_down(world_factory) -> None:
    """``companion.commanded_landing`` (PX4's default) on the built-in ArduCopter: the descent is
    the companion's, in GUIDED under the QP, down to the touchdown altitude; LAND does the rest."""
    async with world_factory(battery_speed=6.0, commanded_landing=True) as world:
        c, vehicle = world.companions["d1"], world.server.vehicles[0]
        trace = []  # (fsm, mode, altitude, setpoints sent so far) while landing

        def track() -> bool:
            if world.fsm() is Fsm.LANDING:
                trace.append((c.state.touchdown, vehicle.mode, float(vehicle.dynamics.position[2]), len(c.latencies)))
            return bool(trace) and world.fsm() is Fsm.CHARGING

        await world.until(track, 90, "a landing")
        cfg = world.cfg.companion
        descent = [t for t in trace if not t[0]]
        handed = [t for t in trace if t[0]]
        assert descent and handed, trace[:5]
        assert {t[1] for t in descent} == {CopterMode.GUIDED}  # ours all the way down
        assert descent[-1][3] > descent[0][3]  # setpoints sent through it
        assert descent[0][2] >= cfg.altitude - cfg.altitude_tolerance - 0.05
        # handed over at the touchdown altitude (a tick's descent and a telemetry period late at most)
        assert cfg.touchdown - 0.1 <= handed[0][2] <= cfg.touchdown + 0.02, handed[0]
        assert CopterMode.LAND in {t[1] for t in handed}
        pad = np.array(world.cfg.drones[0].pad)
        assert np.linalg.norm(position(world) - pad) <= world.cfg.controller.d_chg
        assert not vehicle.armed


async def test_a_companion_stopped_during_its_commanded_descent_still_hands_it_to_the_autopilot(world_factory) -> None:
    """Stopped mid-descent, the companion lands before it exits as in any other flying state:
    it descends on, then LAND touches down. It once returned at once, the vehicle left hovering."""
    async with world_factory(battery_speed=6.0, commanded_landing=True) as world:
        c, vehicle = world.companions["d1"], world.server.vehicles[0]
        await world.until(lambda: world.fsm() is Fsm.LANDING and not c.state.touchdown, 90, "a commanded descent")
        await world.stop_companions()
        assert c.state.fsm is Fsm.CHARGING, c.state
        assert vehicle.mode is CopterMode.LAND and not vehicle.armed
        assert vehicle.dynamics.position[2] == 0.0


async def test_ground_station_lost_hover_then_return_and_land(world_factory) -> None:
    async with world_factory() as world:
        await world.until(lambda: world.fsm() is Fsm.AIRBORNE, 40, "airborne")
        await asyncio.sleep(2.0)
        await world.stop_ground()
        lost = time.monotonic()
        took = await world.until(lambda: world.fsm() is Fsm.HOLDING, 5, "holding")
        assert took <= world.cfg.companion.ground_timeout + 0.5
        await asyncio.sleep(1.0)
        speeds = []
        while world.fsm() is Fsm.HOLDING:
            speeds.append(np.linalg.norm(velocity(world)))
            await asyncio.sleep(0.1)
        assert max(speeds) < 0.05  # hovering in place
        assert world.fsm() is Fsm.RETURNING and time.monotonic() - lost >= 5.0
        await world.until(lambda: world.fsm() is Fsm.CHARGING, 60, "landed on the pad")
        pad = np.array(world.cfg.drones[0].pad)
        assert np.linalg.norm(position(world) - pad) <= world.cfg.controller.d_chg + 0.05
        assert not world.server.vehicles[0].armed


async def test_stops_commanding_when_the_mode_is_changed_under_it(world_factory) -> None:
    async with world_factory() as world:
        await world.until(lambda: world.fsm() is Fsm.AIRBORNE, 40, "airborne")
        await asyncio.sleep(1.0)
        server, vehicle = world.server, world.server.vehicles[0]
        with server._lock:  # as a pilot's mode switch would, between two simulator steps
            assert vehicle.set_mode(CopterMode.LOITER, server.clock.now())
        await world.until(lambda: world.fsm() is Fsm.OVERRIDDEN, 3, "overridden")
        await asyncio.sleep(4.0)  # MAVSDK repeats the last setpoint for up to 3 s, then stops
        ignored = vehicle.counters.ignored_targets
        await asyncio.sleep(2.0)
        assert vehicle.mode is CopterMode.LOITER  # never switched back: the companion does not fight
        assert vehicle.counters.ignored_targets == ignored  # and sends nothing any more
        assert world.fsm() is Fsm.OVERRIDDEN


async def test_neighbours_beyond_2R_are_ignored(world_factory) -> None:
    # d9 is a drone the deployment lists (with no vehicle): the test speaks as it
    async with world_factory(listed=("d9",)) as world:
        c = world.companions["d1"]
        await world.until(lambda: world.fsm() is Fsm.AIRBORNE and c.last_step is not None, 40, "airborne")
        session = companion_session(world.cfg.zenoh)
        R = world.cfg.search.R
        field = c.field.fingerprint()
        seq = 0
        try:
            for offset, expect_near in ((2 * R + 0.08, False), (2 * R - 0.25, True)):
                for _ in range(30):  # 1.5 s at 20 Hz, following the drone
                    seq += 1
                    p = position(world) + np.array([0.0, offset if position(world)[1] < 0 else -offset])
                    session.put(c.tiling.state_key(c.keys, "d9", p), encode(DroneState(
                        field=field, t=time.time(), id="d9", seq=seq, pos=(float(p[0]), float(p[1])), alt=1.2,
                        vel=(0.0, 0.0), E=3000.0, fsm=Fsm.AIRBORNE, delta=0, cert=Certificate(h_J_share=0.0),
                        loop_period=0.05, search=search_spec(world.cfg.search.params()),
                    )))
                    await asyncio.sleep(0.05)
                near = c.neighbours.near(position(world), time.monotonic())
                assert ("d9" in near.ids) is expect_near
                h_avd = c.last_step.certificate.h_avd
                if expect_near:
                    assert h_avd is not None and h_avd > 0  # one avoidance row, and it holds
                else:
                    assert h_avd is None  # no avoidance row for a drone beyond 2R
        finally:
            session.close()


async def test_mavlink_lost_is_reported_and_picked_up_again(world_factory) -> None:
    async with world_factory() as world:
        await world.until(lambda: world.fsm() is Fsm.AIRBORNE, 40, "airborne")

        def silence(seconds: float) -> None:
            with world.server._lock:  # the simulator neither reads nor sends while we hold it
                time.sleep(seconds)

        silent = asyncio.create_task(asyncio.to_thread(silence, 3.0))
        took = await world.until(lambda: world.fsm() is Fsm.LINK_LOST, 3, "link lost reported")
        assert took <= world.cfg.companion.link_timeout + 0.5
        await silent
        await world.until(lambda: world.fsm() in (Fsm.HOLDING, Fsm.AIRBORNE), 5, "picked up again")
        await world.until(lambda: world.fsm() is Fsm.AIRBORNE, 5, "searching again")
        assert world.server.vehicles[0].mode is CopterMode.GUIDED


async def test_operator_commands_are_carried_out_and_acknowledged(world_factory) -> None:
    async with world_factory(listed=("d9",)) as world:  # d9: listed, with no vehicle
        c = world.companions["d1"]
        await world.until(lambda: world.fsm() is Fsm.AIRBORNE, 40, "airborne")
        session = companion_session(world.cfg.zenoh)
        acks: list[Ack] = []
        sub = session.declare_subscriber(c.keys.acks, lambda s: acks.append(msgspec.msgpack.decode(s.payload.to_bytes(), type=Ack)))
        field = c.field.fingerprint()

        def command(verb: Verb, t: float | None = None, **kw) -> float:
            t = time.time() if t is None else t
            session.put(c.keys.command(verb.value), encode(Command(field=field, t=t, verb=verb, operator="ops", **kw)))
            return t

        try:
            command(Verb.LAND, drone="d9")  # another drone's: not for d1
            landed_at = command(Verb.LAND, drone="d1")
            await world.until(lambda: any(a.command_t == landed_at for a in acks), 5, "an ack of the land")
            ack = next(a for a in acks if a.command_t == landed_at)
            assert ack.ok and ack.drone == "d1" and ack.operator == "ops" and ack.verb is Verb.LAND
            assert all(a.command_t == landed_at for a in acks)  # d9's command went unanswered by d1
            await world.until(lambda: world.fsm() is Fsm.IDLE, 60, "landed and idle")
            pad = np.array(world.cfg.drones[0].pad)
            assert np.linalg.norm(position(world) - pad) <= world.cfg.controller.d_chg + 0.05
            assert not world.server.vehicles[0].armed
            back = command(Verb.TAKE_OFF, drone="d1")
            # a land older than the take-off (delayed, or replayed within max_age) cannot undo it
            command(Verb.LAND, t=back - 0.05, drone="d1")
            await world.until(lambda: any(a.command_t == back and a.ok for a in acks), 5, "an ack of the take-off")
            await asyncio.sleep(1.0)
            assert c.inbox.counter.per_reason().get("order", 0) == 1
            assert world.fsm() in (Fsm.CHARGING, Fsm.TAKING_OFF, Fsm.AIRBORNE)  # back in Algorithm 1's cycle
        finally:
            sub.undeclare()
            session.close()


async def test_a_companion_whose_clock_is_5_s_off_stays_on_its_pad_and_says_why(world_factory) -> None:
    async with world_factory(clock_offset=5.0) as world:
        c = world.companions["d1"]
        await world.until(lambda: "the drone's clock is off the station's" in c.state.reason, 20, "the clock named as the cause")
        await asyncio.sleep(2.0)
        assert world.fsm() is Fsm.CHARGING and not world.server.vehicles[0].armed  # charged, and not taking off
        assert c.inbox.counter.per_reason().get("stale", 0) > 0  # the station's globals, refused for this clock


async def test_a_companion_of_another_deployment_than_the_stations_stays_on_its_pad_and_says_why(world_factory) -> None:
    # the station lists a drone the companion's deployment does not: its globals' bits would
    # name other drones, so the companion refuses them (mismatch), as it would no station at all
    async with world_factory(station_lists=("d9",)) as world:
        c = world.companions["d1"]
        await world.until(lambda: "deployments" in c.state.reason, 20, "the deployments' difference named as the cause")
        assert c.state.reason.endswith("the station's globals are refused: the two deployments list other drones")
        session = companion_session(world.cfg.zenoh)  # the station is up: its globals are refused
        states: list[DroneState] = []
        sub = session.declare_subscriber(
            c.keys.states, lambda s: states.append(msgspec.msgpack.decode(s.payload.to_bytes(), type=DroneState)),
        )
        try:
            await asyncio.sleep(2.0)
            assert world.fsm() is Fsm.CHARGING and not world.server.vehicles[0].armed  # charged, and not taking off
            assert c.inbox.counter.per_reason().get("mismatch", 0) > 0
            assert states and states[-1].refused is Refusal.DRONES  # and its states tell the station
        finally:
            sub.undeclare()
            session.close()


async def test_the_autopilots_own_fence_failsafes_and_setpoint_timeout_are_set_at_start(world_factory) -> None:
    async with world_factory() as world:
        await world.until(lambda: world.fsm() is Fsm.AIRBORNE, 40, "airborne")
        params = world.server.vehicles[0].params
        cfg = world.cfg
        landing = 1.5 * cfg.controller.K_chg * cfg.rota.turnaround_s / 2  # E a landing from E_min may cost
        low = max(0.12, (cfg.controller.E_min - landing) / cfg.companion.E_full)
        assert params["FENCE_ENABLE"] == 1 and params["FENCE_TYPE"] == 3 and params["FENCE_ACTION"] == 1
        assert params["FENCE_RADIUS"] == 30.0  # ArduPilot's smallest circle: the field is 3.3 m across
        assert params["FENCE_ALT_MAX"] == 10.0
        assert params["GUID_TIMEOUT"] == pytest.approx(cfg.companion.setpoint_timeout)
        assert params["BATT_FS_LOW_ACT"] == 1 and params["BATT_FS_CRT_ACT"] == 1  # land where it is, never RTL
        # below what a landing from E_min leaves, so the companion lands first: against the pack's capacity
        assert low < cfg.controller.E_min / cfg.companion.E_full
        assert params["BATT_LOW_MAH"] == pytest.approx(low * params["BATT_CAPACITY"], rel=1e-4)
        assert params["BATT_CRT_MAH"] == pytest.approx(max(0.06, low / 2) * params["BATT_CAPACITY"], rel=1e-4)
