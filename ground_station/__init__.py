"""The ground-station service (``python -m gammawatch.ground_station --config FILE``).

* ``integrator``: φ at a cost independent of the field (``DensityIntegrator``, ``footprints``);
* ``service``: ``GroundStation`` — subscriptions, the integration tick, publishing, shutdown;
* ``publisher``: tiles, the snapshot reply and the globals on the wire;
* ``record``: the append-only SQLite mission record (``MissionRecord``);
* ``snapshot``: atomic φ snapshots on disk, read back on restart;
* ``replay``: φ rebuilt from the record with the full-grid reference, for audits and tests.
"""
