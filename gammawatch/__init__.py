"""gammawatch's shared model, imported by the ground station, the companions and sitl.

* ``field``: the field Q, its grid, local windows;
* ``params``: the validated search parameters (R, b, γ, k, the two density rates);
* ``density``: the exact density update and coverage on the full grid;
* ``cells``: a drone's r-limited Voronoi cell and its integrals, in a local window;
* ``certificate``: J, ∂J/∂p_i, ξ_i, h_sur, h_avd, h_chg, the geofence, the sweep bound J_ub;
* ``controller``: the CBF-QP of eq. 17 (PIQP) and the baseline controllers;
* ``protocol``: the Zenoh wire protocol: keys, schemas, the tile codec, validation, sessions;
* ``config``: the typed deployment file (one TOML per deployment; defaults run the demo);
* ``camera``: the pinhole geometry a nadir camera needs, pixel ↔ ground;
* ``rate``: ``AsyncRateLimiter``, fixed-rate loops on absolute deadlines.
"""

from .errors import ConfigError
from .field import Field, Window
from .params import Rates, SearchParams

__all__ = ["ConfigError", "Field", "Rates", "SearchParams", "Window"]
