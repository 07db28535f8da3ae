"""φ rebuilt from the mission record with the full-grid reference (``gammawatch.density``).

The record holds, for every tick, the positions that covered ground from that tick on;
a restart resumed from the snapshot of ``snapshot_t``, so what the previous run did after
that time never reached φ. Replaying that timeline with ``step_phi`` audits the service's
integrator (and its crash recovery) independently of it.
"""

from __future__ import annotations

import json
from itertools import pairwise

import numpy as np

from gammawatch.density import covered_mask, step_phi
from gammawatch.field import Field
from gammawatch.params import SearchParams

from .record import MissionRecord

_NOBODY = np.zeros((0, 2))


def coverage_timeline(record: MissionRecord) -> list[tuple[float, np.ndarray]]:
    """``(t, positions)`` pieces: from each ``t`` until the next, these drones covered ground."""
    ticks: dict[int, list[tuple[float, np.ndarray]]] = {}
    for row in record.rows("tick"):
        ticks.setdefault(row["epoch"], []).append(
            (row["t"], np.frombuffer(row["positions"], dtype=np.float64).reshape(-1, 2))
        )
    timeline: list[tuple[float, np.ndarray]] = []
    for event in record.rows("event", "WHERE kind IN ('started', 'resumed')"):
        if event["kind"] == "started":
            timeline = [(event["t"], _NOBODY)]
        else:
            cut = json.loads(event["text"])["snapshot_t"]
            timeline = [piece for piece in timeline if piece[0] < cut] + [(cut, _NOBODY)]
        timeline += ticks.get(event["epoch"], [])
    return timeline


def replay(record: MissionRecord, field: Field, search: SearchParams, phi0: float, until: float) -> np.ndarray:
    """φ at time ``until`` as the full-grid reference integrates the recorded coverage."""
    timeline = coverage_timeline(record)
    phi = np.full(field.shape, float(phi0))
    for (t, positions), (t_next, _) in pairwise([*timeline, (until, _NOBODY)]):
        if t >= until:
            break
        covered = covered_mask(field, positions, search.R)
        phi = step_phi(phi, covered, min(t_next, until) - t, search.rates)
    return phi
