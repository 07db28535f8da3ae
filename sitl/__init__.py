"""Everything needed to run gammawatch with no hardware (``python -m sitl --help``).

* ``paper``: the paper's Section 5 simulation, in-process and deterministic;
* ``bench``: benchmarks that print measured figures side by side.
"""
