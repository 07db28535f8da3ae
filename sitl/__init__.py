"""Everything needed to run gammawatch with no hardware (``python -m gammawatch.sitl --help``).

* ``paper``: the paper's Section 5 simulation, in-process and deterministic;
* ``vehicles`` (``gammawatch.sitl.vehicles``): the built-in multi-vehicle ArduCopter-like MAVLink simulator;
  ``swarm``: N copters on ArduPilot SITL or the built-in simulator, same ports and parameters;
  ``camera``: a simulated downward camera over a textured ground with markers and cars;
* ``demo``: the whole system as separate processes (``python -m gammawatch.sitl demo``), with
  ``mission_figures`` reading its figures back from the mission record and ``processes``
  keeping children from outliving it;
* ``inprocess``: the same mission in one event loop, for tests and benchmarks;
* ``bench``: benchmarks that print measured figures side by side.
"""
