"""The resolved run configuration, :class:`RunConfig`."""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .declarations import BULK_KEYS, FLUID_KEYS, LINE_SIDES, SIMULATION_INITIAL
from .derived import derived_figures
from .resolve import _plain


@dataclass
class RunConfig:
    """A validated run configuration with SI values.

    Built by :func:`load_config` or :func:`parse_config`; do not construct it directly.
    """

    name: str
    description: str
    components: dict[str, Any]
    grid_positions: np.ndarray
    grid_load_pressures: np.ndarray | None
    grid_load_forces: np.ndarray | None
    design: dict[str, Any]
    controllers: list[str]
    scenarios: list[dict[str, Any]]
    sensor: dict[str, Any]
    report_formats: list[str]
    detail_pairs: list[tuple[int, int]]
    detail_points_mode: str
    config_sha256: str
    source: str = ""
    warnings: list[str] = field(default_factory=list)
    detail_cap: int = 8                # report.detail_cap (servo_design.points.DETAIL_CAP)
    _extra: dict[str, Any] = field(default_factory=dict, repr=False)

    @property
    def detail_points(self) -> str | list[int]:
        """Detail points as :func:`servo_design.points.select_detail_points` reads them.

        ``"all"``, ``"corners"`` (the four corners) or ``"centre"``; or a list of
        flat grid indices ``i * n_loads + j`` (``"none"`` gives ``[]``). The
        (position, load) index pairs are :attr:`detail_pairs`.
        """
        if self.detail_points_mode in ("all", "corners", "centre"):
            return self.detail_points_mode
        k = self.grid_shape[1]
        return [i * k + j for i, j in self.detail_pairs]

    def build_plant(self):
        """The :class:`~servo_design.plant.HydraulicServoPlant` of this config.

        The plant is frozen, so it is built once per set of components and shared: parsing, the
        derived figures and a Monte-Carlo sample each asked for their own (1.5 ms of a 10 ms sample).
        """
        c = self.components
        key = tuple(id(v) for v in c.values())
        cached = self._extra.get("_plant")
        if cached is not None and cached[0] == key:
            return cached[1]
        plant = self._new_plant()
        self._extra["_plant"] = (key, plant)
        return plant

    def _new_plant(self):
        from ..plant import HydraulicServoPlant, Lines
        c = self.components
        return HydraulicServoPlant(fluid=c["fluid"], supply=c["supply"], valve=c["valve"], cylinder=c["cylinder"],
                                   lines=Lines(**{k: c[f"line_{k}"] for k in LINE_SIDES}), load=c["load"],
                                   friction=c["friction"], options=c["options"], environment=c["environment"],
                                   motor=c["motor"], power_unit=c["power_unit"])

    @property
    def simulation(self) -> dict[str, Any]:
        """``simulation`` in SI: ``{"initial": {"x_p": ..., "p_A": ..., "p_B": ...}}``, None where not given."""
        return self._extra.get("simulation") or {"initial": dict.fromkeys(SIMULATION_INITIAL)}

    @property
    def identification(self) -> dict[str, Any]:
        """``identification`` in SI (docs/identification.md): parameters, noise, weights, intervals, segments."""
        return self._extra["identification"]

    @property
    def given_controllers(self) -> dict[str, Any]:
        """Name -> :class:`~servo_design.design.given.GivenPID` or ``GivenStateSpace`` of the given
        entries of ``design.controllers`` (the others are designed)."""
        return self._extra.get("given_controllers") or {}

    @property
    def has_sweep(self) -> bool:
        """True if the file also holds a ``sweep:`` section (for ``servo-design sweep``)."""
        return self._extra.get("sweep") is not None

    @property
    def grid_shape(self) -> tuple[int, int]:
        """(number of positions, number of load points; 1 if no load axis)."""
        loads = self.grid_load_pressures if self.grid_load_pressures is not None else self.grid_load_forces
        return len(self.grid_positions), (1 if loads is None else len(loads))

    def design_specs(self):
        """The :class:`servo_design.design.specs.DesignSpecs` of ``design.specs``."""
        from ..design.specs import DesignSpecs
        d = self.design
        return DesignSpecs(loop=d["loop"], measured=tuple(d["measured"]), sample_time=d["sample_time"],
                           computation_delay=d["computation_delay"], **d["specs"])

    @property
    def robustness(self) -> dict[str, float]:
        """``design.robustness`` in SI fractions: ``{bulk_modulus, mass, valve_frequency}`` [-]."""
        return dict(self.design["robustness"])

    def resolved_parameters(self) -> dict[str, Any]:
        """Every parameter in SI, nested like the config (JSON-ready)."""
        c = self.components
        fl = c["fluid"]
        fluid = {"oil": self._extra.get("oil")}
        fluid.update({k: getattr(fl, n) for k, n in FLUID_KEYS.items()})
        fluid["bulk_modulus"] = {k: getattr(fl, n) for k, n in BULK_KEYS.items()}
        out: dict[str, Any] = {"name": self.name, "description": self.description, "fluid": fluid}
        for sec in ("supply", "valve", "cylinder"):
            out[sec] = _plain(c[sec].to_dict())
        out["valve"]["preset"] = self._extra.get("preset")
        out["lines"] = {k: _plain(c[f"line_{k}"].to_dict()) for k in LINE_SIDES}
        for sec in ("environment", "power_unit", "motor"):
            out[sec] = None if c[sec] is None else _plain(c[sec].to_dict())
        for sec in ("load", "friction", "options"):
            out[sec] = _plain(c[sec].to_dict())
        grid: dict[str, Any] = {"positions": self.grid_positions.tolist()}
        if self.grid_load_pressures is not None:
            grid["load_pressures"] = self.grid_load_pressures.tolist()
        if self.grid_load_forces is not None:
            grid["load_forces"] = self.grid_load_forces.tolist()
        out["operating_grid"] = grid
        out["design"] = {"loop": self.design["loop"], "measured": list(self.design["measured"]),
                         "sample_time": self.design["sample_time"], "controllers": list(self.controllers),
                         "computation_delay": self.design["computation_delay"],
                         "robustness": dict(self.design["robustness"]), "specs": dict(self.design["specs"])}
        out["verification"] = {"scenarios": [dict(s) for s in self.scenarios], "sensor": dict(self.sensor)}
        out["report"] = {"formats": list(self.report_formats), "detail_points": self.detail_points_mode,
                         "detail_pairs": [list(p) for p in self.detail_pairs], "detail_cap": self.detail_cap}
        return out

    def unstated(self) -> list[dict[str, Any]]:
        """The values the file did not state and the models read: defaults, oil and preset values
        (see :func:`servo_design.config.stated.unstated_values`)."""
        from .stated import unstated_values
        return unstated_values(self)

    def derived(self) -> dict[str, Any]:
        """Derived figures for ``servo-design check`` (see :func:`derived_figures`)."""
        return derived_figures(self)
