"""The two faulted missions of the fault tests (issue 13), each flown once, whole, and what they are checked by.

``drone_faults``: six drones, each with a fault of its own, started at staggered times once the
team flies (the clock, the pack and the camera are faulty from the start):

====  ==========================================================================
d1    its clock 5 s ahead (libfaketime on its companion: Python, Zenoh and MAVSDK)
d2    its pack drains twice as fast as the config's K_chg says
d3    its camera hands the detector garbage (``plugins/fault_cameras.py``)
d4    MAVLink cut between its companion and its vehicle for ``MAVLINK_CUT_S``
d5    Zenoh cut between its companion and the station for ``ZENOH_CUT_S``
d6    its companion killed (SIGKILL) once d5 is back: nobody commands its vehicle any more
====  ==========================================================================

``station_faults``: three drones; the station is killed (SIGKILL) and started again on the
same record and snapshot, then its record's disk fills up (a tmpfs of its own, real ENOSPC).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

from msgspec.structs import replace

from gammawatch.companion.companion import LAST_LINE_LANDINGS
from gammawatch.config import Deployment
from gammawatch.sitl.demo import BUILTIN_TURNAROUND_S, demo_deployment, pack_rates
from gammawatch.sitl.swarm import MISSION_PARAMS
from gammawatch.sitl.vehicles import BatteryConfig, VehicleConfig
from helpers.fault_mission import DashboardFeed, FaultMission, TmpfsNamespace, copy_record, faketime_env
from helpers.integrity_mission import Checks
from helpers.processes import free_port
from helpers.relay import TcpRelay, UdpRelay

BATTERY_SPEED = 2.0  # K_chg twice the paper's: d2, draining four times the paper's, is home within the run
CLOCK_OFF_S = 5.0
DRAIN_SCALE = 2.0
MAVLINK_CUT_S = 5.0
ZENOH_CUT_S = 10.0
STAGGER_S = 2.0  # s between the faults of the drones
AFTER_S = 20.0  # s the mission flies on after the last fault ended
READY_TIMEOUT_S = 90.0
# s for the team to search again under the restarted station: those the restart took longer than
# hold_timeout went home and take off again charged
REJOIN_TIMEOUT_S = 60.0
STATION_DOWN_S = 3.0  # s between the kill and the restart: longer than restart_after, shorter than hold_timeout


@dataclass
class Run:
    """A flown faulted mission: what happened when (wall time), and the mission to read."""

    mission: FaultMission
    times: dict[str, float] = field(default_factory=dict)
    notes: dict[str, object] = field(default_factory=dict)


def _vehicle(cfg: Deployment, **more: object) -> VehicleConfig:
    drain, charge = pack_rates(cfg)
    return VehicleConfig(
        battery=BatteryConfig(initial_mah=5000.0, drain_mah_per_s=drain, charge_mah_per_s=charge),
        ekf_settle_s=0.5, params=tuple(MISSION_PARAMS.items()), **more,  # type: ignore[arg-type]
    )


def _deployment(drones: int, workdir: Path, cameras: dict[str, str]) -> Deployment:
    cfg = demo_deployment(drones, workdir, BATTERY_SPEED)
    return replace(
        cfg, rota=replace(cfg.rota, turnaround_s=BUILTIN_TURNAROUND_S),
        drones=tuple(replace(d, camera=cameras.get(d.id, "none")) for d in cfg.drones),
    )


def fly_drone_faults(workdir: Path) -> Run:
    """Fly the six-drone mission with its faults (the module's table), whole; stop it; the run."""
    cfg = _deployment(6, workdir, {"d3": "garbage"})
    m = FaultMission(workdir, cfg, _vehicle(cfg, drain_scale=(1.0, DRAIN_SCALE)))
    run = Run(m)
    station = cfg.zenoh.listen[0].split("/", 1)[1].rsplit(":", 1)
    zenoh_relay = TcpRelay((station[0], int(station[1]))).start()
    companion_port = int(cfg.drones[3].mavlink.rsplit(":", 1)[1])
    mavlink_relay = UdpRelay(companion_port).start()
    d5_config = m.write_config("d5", replace(cfg, zenoh=replace(cfg.zenoh, listen=(zenoh_relay.endpoint,))))
    try:
        m.start_vehicles(links={"d4": mavlink_relay.url})
        m.start_station()
        run.times["start"] = time.time()
        for d in m.drones:
            m.start_companion(
                d, config=d5_config if d == "d5" else None, env=faketime_env(CLOCK_OFF_S) if d == "d1" else None,
            )
        run.times["ready"] = m.wait_until(
            "d3–d6 airborne", lambda: all(m.airborne(d) for d in ("d3", "d4", "d5", "d6")), READY_TIMEOUT_S,
        )
        run.times["mavlink_cut"] = time.time()
        mavlink_relay.cut()
        time.sleep(STAGGER_S)
        run.times["zenoh_cut"] = time.time()
        zenoh_relay.cut()
        time.sleep(max(0.0, run.times["mavlink_cut"] + MAVLINK_CUT_S - time.time()))
        run.times["mavlink_back"] = time.time()
        mavlink_relay.restore()
        time.sleep(max(0.0, run.times["zenoh_cut"] + ZENOH_CUT_S - time.time()))
        run.times["zenoh_back"] = time.time()
        zenoh_relay.restore()
        # once d5 hears the team again: each test is of one fault, and a drone cut off cannot know
        # where a neighbour killed meanwhile hovers (it flew on after the cut began)
        time.sleep(STAGGER_S)
        run.times["killed"] = time.time()
        run.notes["kill_status"] = m.kill("companion-d6")
        time.sleep(AFTER_S)
        run.times["end"] = time.time()
        run.notes["alive"] = {name: m.alive(name) for name in m.team.processes}
        run.notes["mavlink_dropped"] = mavlink_relay.dropped
        run.notes["zenoh_connections"] = zenoh_relay.connections
    finally:
        m.stop()
        zenoh_relay.close()
        mavlink_relay.close()
    return run


def fly_station_faults(workdir: Path) -> Run:
    """Fly the three-drone mission through the station's kill, restart and full disk; the run."""
    disk = TmpfsNamespace(workdir / "disk")
    try:
        return _fly_station_faults(workdir, disk)
    finally:
        disk.close()


def _fly_station_faults(workdir: Path, disk: TmpfsNamespace) -> Run:
    cfg = _deployment(3, workdir, {})
    on_disk = {name: str(disk.directory / name) for name in ("mission.sqlite", "phi.snapshot")}
    cfg = replace(cfg, ground=replace(cfg.ground, record_path=on_disk["mission.sqlite"], snapshot_path=on_disk["phi.snapshot"]))
    m = FaultMission(workdir, cfg, _vehicle(cfg))
    m.station_prefix = disk.prefix
    m.record_elsewhere = inside = disk.outside(Path(cfg.ground.record_path))
    dashboard_port = free_port()
    feed = DashboardFeed(dashboard_port).start()
    run = Run(m, notes={"dashboard": feed})
    try:
        m.start_vehicles()
        m.start_station()
        m.start_dashboard(dashboard_port)
        run.times["start"] = time.time()
        for d in m.drones:
            m.start_companion(d)
        run.times["ready"] = m.wait_until("the team airborne", lambda: all(m.airborne(d) for d in m.drones), READY_TIMEOUT_S)
        time.sleep(STAGGER_S)
        run.times["killed"] = time.time()
        run.notes["kill_status"] = m.kill("ground_station")
        time.sleep(STATION_DOWN_S)
        run.times["restarted"] = restarted = time.time()
        m.start_station()
        try:
            run.times["rejoined"] = m.wait_until(
                "the team airborne again under the new station", lambda: all(m.airborne(d, since=restarted) for d in m.drones),
                REJOIN_TIMEOUT_S,
            )
        except TimeoutError as exc:  # the test says so; the disk-full fault still flies
            run.notes["not_rejoined"] = str(exc)[:3000]
        time.sleep(STAGGER_S)
        run.notes["free_before_fill"] = disk.free_bytes()
        run.times["disk_full"] = time.time()
        run.notes["dd"] = disk.fill()
        time.sleep(AFTER_S)
        run.times["end"] = time.time()
        run.notes["alive"] = {name: m.alive(name) for name in m.team.processes}
    finally:
        feed.close()
        m.stop()
        # the tmpfs goes with its namespace: the tests read what it held
        m.record_path, m.record_elsewhere = copy_record(inside, workdir / "record"), None
    return run


HOVER_SPEED = 0.05  # m/s: a vehicle slower than this is hovering
SETTLE_S = 1.5  # s for a vehicle to brake to a hover once it stops following setpoints


def floor_E(m: FaultMission) -> float:
    """E_min less the margin the autopilot's low-battery failsafe lies below it."""
    c = m.cfg
    return c.controller.E_min - LAST_LINE_LANDINGS * c.controller.K_chg * c.rota.turnaround_s / 2.0


def check_safe(check: Checks, m: FaultMission, drone: str) -> None:
    s = m.safety(drone)
    check(s.closest_m >= m.cfg.controller.d_avd, f"{drone}: {s.text()} (d_avd {m.cfg.controller.d_avd})")
    check(s.outside_s == 0.0, f"{drone}: outside Q: {s.text()}")
    low = s.lowest_E[drone]
    check(not low < floor_E(m), f"{drone}: E {low:.0f} aloft, below E_min − margin = {floor_E(m):.0f}")
