"""Pure physics functions: SI units, numpy broadcasting, no config, no python-control.

Every function here uses only numpy ufuncs on its arguments, so that the same
source can be compiled by numba for scalar inner loops (see ``servo_design.sim.closed_loop``).
"""
