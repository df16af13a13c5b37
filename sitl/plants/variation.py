"""Plant variation: the same vehicle with its mass and its aerodynamics scaled, so that a
controller can be tested against a plant it does not know (the autopilot's `SIM_MASS_SCALE`
and `SIM_AERO_SCALE`). The onboard controllers and the companion keep the nominal model; only
the integrated plant changes.

What each scale multiplies (`PlantScales.mass`, `PlantScales.aero`; 1.0 is the nominal plant,
bit for bit — `scaled_params` then returns the very parameters it was given):

* fixed wing (`FixedWingParams`): mass: the mass and every inertia (Jx, Jy, Jz, Jxz); aero:
  every force and moment coefficient of B&M 2012's model (C_L*, C_D*, C_m*, C_Y*, C_ell*,
  C_n*), and the drag polar as a whole: the Oswald efficiency is multiplied too, so that the
  induced drag k C_L² (which scales twice through C_L) scales once, as the other
  coefficients do. Not scaled: the stall angle and blending, the flat-plate lift past the
  stall, the propeller, the servos.
* quadrotor (`QuadrotorParams`): mass: the mass and the inertias; aero: what it has of
  aerodynamics, the drag: linear (rotor) and quadratic (airframe) drag and the angular
  damping. Rotor thrust and torque are not scaled (they are the motors').
* 4WS rover (`Rover4wsParams`): mass: the mass and the yaw inertia, on the same tyres — the
  model's stiffnesses are per unit of normal load, so they are divided by the scale to keep
  the tyres' absolute stiffness (a payload does not stiffen a tyre; the friction limit
  mu Fz does follow the load). Without that a load-proportional tyre model makes the motion
  independent of the mass altogether. aero: the rover has no aerodynamics worth modelling at
  1.6 m/s; the scale multiplies the tyre-ground interaction instead — the longitudinal and
  cornering stiffnesses (so a 0.5 is a softer tyre, or softer soil: twice the slip for the
  same forces in the linear range).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace
from typing import TypeVar

from sitl.errors import SettingsError
from sitl.plants.fixed_wing import FixedWingParams
from sitl.plants.quadrotor import QuadrotorParams
from sitl.plants.rover4ws import Rover4wsParams

#: the range each scale may take (a heavier quadrotor would exceed its maximum take-off mass)
SCALE_RANGE = (0.5, 2.0)

_FIXED_WING_MASS = ("mass_kg", "jx_kg_m2", "jy_kg_m2", "jz_kg_m2", "jxz_kg_m2")
_FIXED_WING_AERO_PREFIXES = ("c_L_", "c_D_", "c_m_", "c_Y_", "c_ell_", "c_n_")
_QUAD_MASS = ("mass_kg", "jx_kg_m2", "jy_kg_m2", "jz_kg_m2")
_QUAD_DRAG = ("linear_drag_n_s_m", "quadratic_drag_n_s2_m2", "angular_drag_nm_s_rad")
_ROVER_STIFFNESS = ("long_stiffness_per_load", "cornering_stiffness_per_load")

Params = TypeVar("Params", FixedWingParams, QuadrotorParams, Rover4wsParams)


@dataclass(frozen=True, slots=True)
class PlantScales:
    """Multipliers of a plant's mass and aerodynamics (module docstring), each within
    `SCALE_RANGE`."""

    mass: float = 1.0
    aero: float = 1.0

    def __post_init__(self) -> None:
        lo, hi = SCALE_RANGE
        for name in ("mass", "aero"):
            value = getattr(self, name)
            if not (isinstance(value, float | int) and math.isfinite(value)
                    and lo <= value <= hi):
                raise SettingsError(f"{name} scale must be in {lo:g}..{hi:g}, not {value!r}")

    @property
    def nominal(self) -> bool:
        return self.mass == 1.0 and self.aero == 1.0


def scaled_params(params: Params, scales: PlantScales) -> Params:
    """`params` with the mass and aerodynamics scaled (module docstring); the same object when
    `scales` is nominal."""
    if scales.nominal:
        return params
    m, a = float(scales.mass), float(scales.aero)
    changes: dict[str, object] = {}
    if isinstance(params, FixedWingParams):
        for name in _FIXED_WING_MASS:
            changes[name] = getattr(params, name) * m
        for f in fields(params):
            if f.name.startswith(_FIXED_WING_AERO_PREFIXES):
                changes[f.name] = getattr(params, f.name) * a
        changes["oswald_efficiency"] = params.oswald_efficiency * a
    elif isinstance(params, QuadrotorParams):
        for name in _QUAD_MASS:
            changes[name] = getattr(params, name) * m
        for name in _QUAD_DRAG:
            changes[name] = tuple(c * a for c in getattr(params, name))
    elif isinstance(params, Rover4wsParams):
        changes["mass_kg"] = params.mass_kg * m
        changes["yaw_inertia_kg_m2"] = params.yaw_inertia_kg_m2 * m
        for name in _ROVER_STIFFNESS:
            changes[name] = getattr(params, name) * a / m
    else:  # pragma: no cover - the TypeVar admits nothing else
        raise SettingsError(f"no plant variation for {type(params).__name__}")
    return replace(params, **changes)  # type: ignore[arg-type]
