"""Loop analysis.

:mod:`.core`: vectorized frequency responses, margins, bandwidth and step figures of loops
(the design layer's batched checks); :mod:`.loops`: the loop analysis of one designed grid
point that the report plots; :mod:`.plant_figures`: the plant's curves and parameter table.
The names of :mod:`.core` are re-exported here.
"""
from .core import *  # noqa: F401,F403
from .core import MARGINAL, N_FREQ  # noqa: F401
