"""Controller design: specs, PID, state feedback (pole placement, LQR/LQI), gain scheduling."""
from .specs import Design, DesignSpecs, check_specs
from .pid import design_p_hydraulic_rule, design_pid
from .statefeedback import design_lqi, design_lqr, design_state_feedback
from .schedule import GridDesign, check_between_points, design_grid, design_point, schedule

__all__ = ["Design", "DesignSpecs", "check_specs", "design_pid", "design_p_hydraulic_rule", "design_lqi",
           "design_lqr", "design_state_feedback", "GridDesign", "design_grid", "design_point", "schedule",
           "check_between_points"]
