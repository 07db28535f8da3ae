"""Drone states as a deployment's companion would publish them, on a clock a test moves."""

from __future__ import annotations

import time

from gammawatch.config import Deployment
from gammawatch.protocol import Certificate, DroneState, Fsm, Keys, Tiling, search_spec


class Clock:
    """Wall time, stopped: ``clock.t`` moves only when the test moves it."""

    def __init__(self) -> None:
        self.t = time.time()

    def __call__(self) -> float:
        return self.t


def drone_state(cfg: Deployment, clock: Clock, **change) -> DroneState:
    """d1 airborne at the origin, seq 1, at ``clock``'s time; ``change`` replaces any field."""
    fields = dict(
        field=cfg.field.grid().fingerprint(), t=clock(), id="d1", seq=1, pos=(0.0, 0.0), alt=1.2,
        vel=(0.0, 0.0), E=3000.0, fsm=Fsm.AIRBORNE, delta=0, cert=Certificate(h_J_share=0.0),
        loop_period=0.05, search=search_spec(cfg.search.params()),
    )
    return DroneState(**(fields | change))


def state_key(cfg: Deployment, drone: str, pos: tuple[float, float] = (0.0, 0.0)) -> str:
    """The key ``drone`` at ``pos`` puts its state on: its region's (``Tiling.state_key``)."""
    return Tiling(cfg.field.grid(), cfg.ground.tile_cells).state_key(Keys(cfg.mission), drone, pos)
