"""PX4's SITL conventions, in one place: what ``swarm --autopilot px4`` starts and sets.

Checked against PX4 v1.16.0 (``ROMFS/px4fmu_common/init.d-posix/rcS`` and ``px4-rc.mavlink``,
``src/modules/simulation/battery_simulator``), with the SIH quadcopter: PX4's own simulator
inside the ``px4`` process, airframe 10040, no Gazebo.

* Instance k runs ``px4 -i k -d <build>/etc`` in a working directory of its own; the airframe,
  the model and the home position come from the environment (``PX4_SYS_AUTOSTART``,
  ``PX4_SIM_MODEL``, ``PX4_HOME_LAT/LON/ALT``), any parameter from ``PX4_PARAM_<NAME>``.
* Its onboard MAVLink link (the companion's) sends from UDP 14580+k to 127.0.0.1:14540+k:
  MAVSDK listens there, ``udpin://127.0.0.1:14540+k``. The ports are PX4's own, fixed by the
  instance number. PX4 binds every interface: run the swarm in its own network namespace.
* The simulated battery drains linearly while armed, in ``SIM_BAT_DRAIN`` seconds from full, never
  below ``SIM_BAT_MIN_PCT``, and is full again the moment the vehicle disarms: a landing is a
  charge, instantly. There is no way to set its charge from outside, so no pad charger.
* SIH's estimated velocity (what MAVLink reports) is noisy in v1.16, from the IMU noise SIH adds
  to every sample in flight: 0.15 m/s RMS off the truth at PX4's 200 Hz, 0.08 at the 1000 Hz set
  here (``mission_params``). The companion's response estimate sees what remains.
* A running instance k holds a lock on ``/tmp/px4_lock-k`` (a path PX4 fixes), in every network
  namespace: a second instance k on the machine refuses to start.
"""

from __future__ import annotations

import fcntl
from collections.abc import Mapping
from pathlib import Path

import msgspec

from gammawatch.config import ResponseSection

AIRFRAME_SIH_QUADX = 10040
SIM_MODEL = "sihsim_quadx"

PARAM_PREFIX = "PX4_PARAM_"  # PX4's rcS sets any parameter from an environment variable so named
ONBOARD_REMOTE_BASE = 14540  # the port instance k sends its onboard link to: 14540 + k
BIAS_CORRECTION = 0.1  # m/s of SIH's velocity estimate's drift flown against: δ's own cap (sih_response)


def connection_url(instance: int) -> str:
    """How a companion's MAVSDK reaches PX4 SITL instance ``instance``."""
    return f"udpin://127.0.0.1:{ONBOARD_REMOTE_BASE + instance}"


def instance_running(instance: int) -> bool:
    """Whether a PX4 SITL instance of this number already runs on this machine (it holds the lock)."""
    path = Path(f"/tmp/px4_lock-{instance}")
    if not path.exists():
        return False
    with path.open("a") as lock:
        try:
            fcntl.lockf(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            return True
        fcntl.lockf(lock, fcntl.LOCK_UN)
    return False


def etc_directory(binary: Path) -> Path:
    """The ROMFS a ``px4`` binary of a build tree boots from (``build/px4_sitl_default/etc``)."""
    return binary.parent.parent / "etc"


def mission_params(drain_percent_per_s: float) -> dict[str, float]:
    """What gammawatch's mission sets on every PX4 vehicle (the companion sets MPC_XY_VEL_MAX itself).

    The battery drains at the mission's rate down to empty (PX4's simulator stops at 50 % by
    default, where E_min could never be reached); PX4's battery failsafe only lands, at the
    critical level, as a last resort, since Algorithm 1 brings drones home (the default returns
    home at critical, which would take the vehicle from its companion).
    """
    return {
        "SIM_BAT_DRAIN": 100.0 / drain_percent_per_s,
        "SIM_BAT_MIN_PCT": 0.0,
        "COM_LOW_BAT_ACT": 2,  # Land mode at BAT_CRIT_THR
        "SDLOG_MODE": -1,  # no flight log: 12 MB a minute per instance otherwise
        # SIH adds the same noise to every IMU sample whatever the rate (accelerometer 0.5, 1.7,
        # 1.4 m/s² on x, y, z in flight), so the velocity the EKF integrates wanders as
        # 1/sqrt(rate): at 1000 Hz instead of 200 it is 0.076 m/s RMS off SIH's truth instead of
        # 0.150, and the vehicle truly flew at most 0.30 m/s instead of 0.47 (u_max 0.3, one drone,
        # ulog against vehicle_local_position_groundtruth). In lockstep SIH steps at the lower of
        # the two rates. It costs CPU: 18 % of a core per instance instead of 6 %
        "IMU_INTEG_RATE": 1000,
        "IMU_GYRO_RATEMAX": 1000,
        # the EKF told of that noise: with v1.16's defaults (0.35, 0.015) a take-off drifted by a
        # metre. SIH's GPS reports a speed accuracy of 0.4 m/s for a noise of 0.06-0.16, which the
        # EKF takes over EKF2_GPS_V_NOISE: the accelerometer's is set high, at its range's top
        "EKF2_ACC_NOISE": 1.0,
        "EKF2_GYR_NOISE": 0.1,
    }


def sih_response(r: ResponseSection) -> ResponseSection:
    """The companion's response tunables for SIH's velocity estimate, which drifts from its own
    position by 0.04-0.07 m/s median and up to 0.2 within seconds (docs/px4.md): the largest drift
    of the last 30 s of flight is certified, and up to 0.1 m/s of it is flown against (what δ
    certifies at most: a jump of the position would read as that much), measured
    over 1.5 s (a 3-s window lagged a change of 0.12 m/s in 2 s, and a drone left Q by 1.7 cm;
    the position's 1.1 cm steps, 1e-7 degree, read as 0.01 m/s over 1.5 s)."""
    return msgspec.structs.replace(r, velocity_error_window_s=1.5, velocity_error_hold_s=30.0, max_bias_correction=BIAS_CORRECTION)


def user_params(environ: Mapping[str, str]) -> dict[str, str]:
    """The parameters the user's environment sets (``PX4_PARAM_<NAME>``), as PX4 will read them."""
    return {key.removeprefix(PARAM_PREFIX): value for key, value in environ.items() if key.startswith(PARAM_PREFIX)}


def instance_env(home: tuple[float, float, float], params: dict[str, float]) -> dict[str, str]:
    """The environment of one instance: SIH quad, its home (lat, lon, alt) and its parameters."""
    lat, lon, alt = home
    return {
        "PX4_SYS_AUTOSTART": str(AIRFRAME_SIH_QUADX),
        "PX4_SIM_MODEL": SIM_MODEL,
        "PX4_HOME_LAT": f"{lat:.8f}",
        "PX4_HOME_LON": f"{lon:.8f}",
        "PX4_HOME_ALT": f"{alt:.3f}",
        **{f"{PARAM_PREFIX}{name}": f"{value:g}" for name, value in params.items()},
    }
