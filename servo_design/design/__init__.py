"""Controller design: specs, PID, state feedback (pole placement, LQR/LQI), gain scheduling.

One design, whichever door: :func:`design_grid` designs every grid point, and
:func:`design_point` designs one point alone exactly as the grid does (same specs, defaults
and neighbours). The classic single-model functions :func:`design_pid` and :func:`design_lqi`
are deprecated here: they tune one model without its grid (no "auto" decisions from the grid,
no neighbours, their own defaults), so they may design differently from the run.
"""
import functools
import warnings

from .specs import Design, DesignSpecs, check_specs
from .pid import design_p_hydraulic_rule
from .pid import design_pid as _design_pid
from .statefeedback import design_lqi as _design_lqi
from .statefeedback import design_lqr, design_state_feedback
from .schedule import GridDesign, check_between_points, design_grid, design_point, schedule


def _classic(fn, method: str):
    """``fn`` with a DeprecationWarning pointing at the run's own design of a point (design_point)."""
    use = (f"design_point(grid, i, j, specs, {method!r}, neighbours=gd[{method!r}].neighbour_gains(i, j)), "
           "which is the run's design at a grid point")

    @functools.wraps(fn)
    def classic(*args, **kwargs):
        warnings.warn(f"{fn.__name__} is deprecated: it tunes one model alone, without its grid and neighbours, "
                      f"and may design differently from the run; use {use}", DeprecationWarning, stacklevel=2)
        return fn(*args, **kwargs)
    classic.__doc__ = (f"Deprecated: use {use}.\n\n    The classic single-model design, kept for old scripts; "
                       f"the same function without the warning is ``{fn.__module__}.{fn.__name__}``.\n\n    "
                       + (fn.__doc__ or ""))
    return classic


design_pid = _classic(_design_pid, "pid")
design_lqi = _classic(_design_lqi, "lqi")

__all__ = ["Design", "DesignSpecs", "check_specs", "design_pid", "design_p_hydraulic_rule", "design_lqi",
           "design_lqr", "design_state_feedback", "GridDesign", "design_grid", "design_point", "schedule",
           "check_between_points"]
