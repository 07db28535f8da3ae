"""The per-drone companion process (``python -m gammawatch.companion --config FILE --drone ID``).

* ``companion``: ``Companion``, the fixed-rate loop that ties everything together;
* ``mission``: Algorithm 1 and the failsafes, a pure transition function;
* ``control``: one control step: cell integrals, the rows of eq. 17, the QP, the certificate;
* ``link``: the autopilot over MAVSDK 4, positions in the field frame (pymap3d);
* ``autopilots``: each autopilot's quirks (ArduPilot, PX4), one module each;
* ``local_phi``: φ around the drone from the tiles it subscribes to;
* ``neighbours``: the drones it hears, used within 2R only;
* ``energy``: E from the battery gauge, and K_chg estimated online;
* ``surveillance``: the ``Watcher`` that decides Δ and p_o: ``camera`` (the frame source),
  ``detector`` (ArUco markers to field positions), ``custody`` (one holder per object,
  claims and hand-overs over Zenoh).
"""
