import subprocess
import sys
from pathlib import Path

import msgspec
import pytest

from gammawatch.config import Deployment, load, loads
from gammawatch.controller import QpParams
from gammawatch.errors import ConfigError
from gammawatch.protocol.messages import MAX_DRONES

DEMO = Path(__file__).parents[2] / "deploy" / "demo.toml"


def test_the_demo_file_is_the_defaults_with_simulated_cameras():
    demo, defaults = load(DEMO), Deployment()
    assert all(d.camera == "sim" for d in demo.drones)  # the demo names the simulator's camera
    assert all(d.camera == "none" for d in defaults.drones)  # a deployment without the key has none
    cameras = tuple(msgspec.structs.replace(d, camera="sim") for d in defaults.drones)
    assert demo == msgspec.structs.replace(defaults, drones=cameras)


def test_defaults_build_the_shared_model():
    cfg = Deployment()
    assert cfg.field.grid().shape == (130, 165)  # the paper's 3.3 m × 2.6 m floor in 2 cm cells
    assert cfg.search.params().gamma == -2.0  # Table 1
    assert cfg.controller.qp() == QpParams()
    assert cfg.zenoh.listen == ("tcp/127.0.0.1:7447",) and not cfg.zenoh.multicast_scouting


@pytest.mark.parametrize(
    "text, names",
    [
        ("[field]\nres = 0.03", "field"),
        ("[field]\nres = 'fine'", "$.field.res"),
        ("[search]\nb = -0.1", "search.b"),
        ("[search.rates]\ngrowth = -1.0", "$.search.rates"),
        ("[controller]\nu_max = -1.0", "controller.u_max"),
        ("[controller]\nE_max = 100.0", "controller.E_max"),
        ("[controller]\nbeta = 1.0", "`beta`"),
        ("[ground]\nsnapshot_period = 5.0", "ground.snapshot_period"),
        ("[ground]\ntile_quant = 'u32'", "$.ground.tile_quant"),
        ("[zenoh]\nmode = 'mesh'", "$.zenoh.mode"),
        ("[zenoh]\nlisten = ['localhost']", "zenoh.listen"),
        ("[zenoh.tls]\nroot_ca_certificate = '/no/such/ca.pem'", "zenoh.tls.root_ca_certificate"),
        ("[zenoh.auth]\nuser = 'gs'", "zenoh.auth.user"),
        ("mission = 'lab/1'", "mission"),
        ("[[drones]]\nid = 'a'\npad = [0.0, 0.0]\nmavlink = 'udpin://127.0.0.1:1'\n"
         "[[drones]]\nid = 'a'\npad = [1.0, 0.0]\nmavlink = 'udpin://127.0.0.1:2'", "unique"),
        ("[[drones]]\nid = 'a'\npad = [7.0, 0.0]\nmavlink = 'udpin://127.0.0.1:1'", "outside the field"),
        # 0.1 m from the east side: inside Q, outside the 0.15 m the fence rows keep clear
        ("[[drones]]\nid = 'a'\npad = [1.55, 0.0]\nmavlink = 'udpin://127.0.0.1:1'", "drones.pad of a"),
        ("[controller]\nfence_margin = 0.25", "drones.pad of d3"),  # (1, 1): 0.3 m from the north side
        ("[[drones]]\nid = 'a'\npad = [0.0, 0.0]\nmavlink = '/dev/ttyUSB0'", "drones.mavlink"),
        ("[companion]\ncontrol_rate = 0", "companion.control_rate"),
        ("[companion]\nmax_control_rate = 35.0", "companion.max_control_rate"),  # above 1.5 × control_rate
        ("[companion]\ntouchdown_altitude = 1.15", "companion.touchdown_altitude"),  # above altitude less its tolerance
        ("[companion]\ntouchdown_altitude = 0.15", "companion.touchdown_altitude"),  # below flying_altitude
        ("[companion]\ncommanded_landing = 'yes'", "$.companion.commanded_landing"),
        ("[surveillance]\nrelief_distance = 0.6", "surveillance.relief_distance"),  # avoidance holds the heir there
        ("[field\nres = 1", "not valid TOML"),
    ],
)
def test_errors_name_the_bad_key(text, names):
    with pytest.raises(ConfigError) as error:
        loads(text, "deploy/x.toml")
    assert names in str(error.value) and "deploy/x.toml" in str(error.value)


def test_a_missing_file_is_a_config_error(tmp_path):
    with pytest.raises(ConfigError, match="cannot read"):
        load(tmp_path / "absent.toml")


@pytest.mark.timeout(30)
def test_the_service_refuses_a_bad_config_naming_the_key(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[ground]\nintegration_rate = -20.0\n")
    run = subprocess.run(
        [sys.executable, "-m", "gammawatch.ground_station", "--config", str(bad)], check=False, capture_output=True, text=True, timeout=25,
    )
    assert run.returncode == 2 and "ground.integration_rate" in run.stderr and str(bad) in run.stderr


def test_a_deployment_of_more_drones_than_the_globals_can_name_is_refused() -> None:
    # the globals name the covering drones as a bit each, 1 kB at most: with more, every
    # receiver would refuse them as malformed and the team would hold as if no station ran
    # a field of 100 m × 100 m, the pads on a 1 m grid (they must lie Deployment.pad_spacing() apart)
    field = "[field]\nx_min = 0.0\nx_max = 100.0\ny_min = 0.0\ny_max = 100.0\nres = 0.5\n"
    drone = "[[drones]]\nid = 'd{k}'\npad = [{x}.5, {y}.5]\nmavlink = 'udpin://127.0.0.1:{port}'\n"
    text = lambda n: field + "".join(drone.format(k=k, x=k % 100, y=k // 100, port=20000 + k) for k in range(n))
    assert len(loads(text(MAX_DRONES)).drones) == MAX_DRONES
    with pytest.raises(ConfigError, match=f"at most {MAX_DRONES} in one deployment, got {MAX_DRONES + 1}"):
        loads(text(MAX_DRONES + 1))


def test_a_pad_must_lie_where_the_fence_rows_let_its_drone_fly() -> None:
    """Q shrunk by fence_margin + max_velocity_error / beta_fence: 0.15 m with the defaults."""
    pad = "[[drones]]\nid = 'a'\npad = [{x}, 0.0]\nmavlink = 'udpin://127.0.0.1:1'\n"
    assert loads(pad.format(x=1.5)).drones[0].pad == (1.5, 0.0)  # 0.15 m in: on the set's edge
    with pytest.raises(ConfigError, match=r"within 0\.15 m of the field's edge"):
        loads(pad.format(x=1.51))
    assert loads("[controller]\nfence_error_margin = false\n" + pad.format(x=1.55)).drones[0].pad == (1.55, 0.0)  # 0.05 m


@pytest.mark.parametrize(("second", "apart"), [((0.0, 0.0), "0 m"), ((0.89, 0.0), "0.89 m"), ((0.6, -0.6), "0.8485 m")])
def test_pads_nearer_than_a_landing_beside_a_kept_clear_pad_are_refused(second: tuple[float, float], apart: str) -> None:
    """A returning drone's pad is kept clear by d_avd + avoid_margin and a drone lands within d_chg
    of its own: pads nearer than 0.9 m, one copied and left unchanged included, would hold a drone
    off its own pad or land it on another."""
    drone = "[[drones]]\nid = '{id}'\npad = [{x}, {y}]\nmavlink = 'udpin://127.0.0.1:{port}'\n"
    text = lambda b: drone.format(id="d1", x=0.0, y=0.0, port=1) + drone.format(id="d2", x=b[0], y=b[1], port=2)
    with pytest.raises(ConfigError, match=rf"pad of d1 \(0\.0, 0\.0\) and of d2 .* are {apart} apart, less than .*\(0\.9 m\)"):
        loads(text(second))
    assert len(loads(text((0.9, 0.0))).drones) == 2  # 0.9 m is apart
    assert len(loads("[controller]\navoid_margin = 0.0\n" + text((0.8, 0.0))).drones) == 2


def test_crowded_pads_are_found_wherever_they_lie_among_many() -> None:
    """The pair need not be neighbours in any sort order; five in one cell of side 0.9 m, one of
    8192 pads on a grid moved near another, and the default drones under a wider spacing all are
    refused, naming the pads the deployment has."""
    def deployment(pads: list[tuple[float, float]], side: float = 20.0, extra: str = "") -> str:
        field = f"[field]\nx_min = 0.0\nx_max = {side}\ny_min = 0.0\ny_max = {side}\nres = 0.5\n"
        return extra + field + "".join(
            f"[[drones]]\nid = 'd{k}'\npad = [{x}, {y}]\nmavlink = 'udpin://127.0.0.1:{20000 + k}'\n" for k, (x, y) in enumerate(pads)
        )

    # (2, 2) and (2.6, 2) lie two apart sorted by x or by y, with (2.5, 7) between them
    with pytest.raises(ConfigError, match=r"pad of d0 \(2\.0, 2\.0\) and of d2 \(2\.6, 2\.0\) are 0\.6 m apart"):
        loads(deployment([(2.0, 2.0), (2.5, 7.0), (2.6, 2.0), (12.0, 2.0)]))
    # five in one cell: the nearest of them
    with pytest.raises(ConfigError, match=r"of d0 \(5\.0, 5\.0\) and of d4 \(5\.1, 5\.1\) are 0\.1414 m apart"):
        loads(deployment([(5.0, 5.0), (5.2, 5.0), (5.0, 5.2), (5.2, 5.2), (5.1, 5.1)]))
    grid = [(x + 0.5, y + 0.5) for y in range(82) for x in range(100)][:8192]
    grid[5000] = (grid[4321][0] + 0.3, grid[4321][1] + 0.4)  # 0.5 m from d4321, in the middle of the crowd
    with pytest.raises(ConfigError, match=r"pad of d4321 .* and of d5000 .* are 0\.5 m apart"):
        loads(deployment(grid, side=100.0))
    with pytest.raises(ConfigError, match=r"\(the default drones: list the deployment's own \[\[drones\]\]\) are 1 m apart"):
        loads("[controller]\nd_avd = 0.7\n")


def test_the_relief_distance_follows_the_avoidance_reach_unless_given():
    assert loads("").relief_distance() == pytest.approx(0.8)  # the paper's d_avd 0.5 + 0.1 + 0.2
    site = "[field]\nx_min = -20.0\nx_max = 20.0\ny_min = -20.0\ny_max = 20.0\nres = 0.1\n" + "".join(
        f"[[drones]]\nid = 'd{k}'\npad = [{10.0 * k}, 0.0]\nmavlink = 'udpin://127.0.0.1:{k + 1}'\n" for k in (-1, 1)
    )
    assert loads("[controller]\nd_avd = 3.0\n" + site).relief_distance() == pytest.approx(3.3)  # a real site's
    assert loads("[surveillance]\nrelief_distance = 0.7").relief_distance() == 0.7


def test_the_step_cap_follows_the_control_rate_unless_given():
    assert loads("").companion.step_cap == 30.0 and loads("[companion]\ncontrol_rate = 10.0").companion.step_cap == 15.0
    assert loads("[companion]\nmax_control_rate = 25.0").companion.step_cap == 25.0
    # the touchdown altitude follows flying_altitude unless given (a site flying at 6 m: 0.5 m)
    assert loads("").companion.touchdown == pytest.approx(0.3)
    assert loads("[companion]\nflying_altitude = 0.5\naltitude = 6.0").companion.touchdown == pytest.approx(0.6)
    assert loads("[companion]\ntouchdown_altitude = 0.4").companion.touchdown == 0.4
