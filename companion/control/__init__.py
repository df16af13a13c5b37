"""The companion's controllers: the flying wing's tube-based robust MPC (TRMPC) and its plain
MPC baseline, on the companion's own CasADi model (`docs/control.md`); the 4WS rover's
steering law and wheel-speed QP (`docs/rover_control.md`).

Design once (offline, cached on disk), then one call per control step::

    controller = FlyingWingController.build(settings=ControllerSettings(tube=True))
    inputs, status = controller.control(state, FlightReference(12.0, altitude_m, yaw_rad))

`state` is the 12-vector documented in `companion.control.flying_wing` (velocities relative
to the air); `inputs` are (throttle, elevator_rad, aileron_rad). The rover::

    rover = RoverController(RoverReference.from_arrays(t, x, y, theta, v, curvature))
    command, status = rover.step(RoverState(time_s, x, y, theta, v, yaw_rate, d_f, d_r))
    message = actuator_control_target(command, time_usec)

The quadrotor's linear MPC on its own CasADi model (`docs/control_copter.md`)::

    controller = CopterController.build(trajectory=reference.trajectory)
    command, status = controller.control(state, time_s)   # state: `quadrotor` 12-vector
"""

from companion.control.controller import (
    ControlStatus,
    FlightReference,
    FlyingWingController,
    ReferenceShaping,
    wrap_angle,
)
from companion.control.copter_mpc import (
    CopterCommand,
    CopterConstraintSettings,
    CopterController,
    CopterDesign,
    CopterMpcSettings,
    CopterPlanSource,
    CopterStatus,
    design_copter,
)
from companion.control.design import (
    ConstraintSettings,
    ControllerDesign,
    ControllerSettings,
    ModelDesign,
    ModelDesignSettings,
    WindModel,
    design_controller,
    design_model,
)
from companion.control.errors import (
    ControlError,
    ControlSettingsError,
    EmptySetError,
    LmiInfeasibleError,
    TrimError,
)
from companion.control.flying_wing import FlyingWingParams, FlyingWingPlant, air_relative
from companion.control.mpc import PlanSource, SubsystemStatus
from companion.control.qp import QpStatus
from companion.control.quadrotor import QuadrotorParams, QuadrotorPlant
from companion.control.rover import (
    RoverController,
    RoverControllerSettings,
    RoverState,
    RoverStatus,
)
from companion.control.rover_command import RoverCommand, actuator_control_target
from companion.control.rover_geometry import RoverGeometry
from companion.control.rover_reference import RoverReference
from companion.control.rover_steering import SteeringGains
from companion.control.rover_wheels import WheelMode, WheelQpSettings, WheelSpeedQp
from companion.control.trajectory import FlatTrajectory

__all__ = [
    "ConstraintSettings",
    "ControlError",
    "ControlSettingsError",
    "ControlStatus",
    "ControllerDesign",
    "ControllerSettings",
    "CopterCommand",
    "CopterConstraintSettings",
    "CopterController",
    "CopterDesign",
    "CopterMpcSettings",
    "CopterPlanSource",
    "CopterStatus",
    "EmptySetError",
    "FlatTrajectory",
    "FlightReference",
    "FlyingWingController",
    "FlyingWingParams",
    "FlyingWingPlant",
    "LmiInfeasibleError",
    "ModelDesign",
    "ModelDesignSettings",
    "PlanSource",
    "QpStatus",
    "QuadrotorParams",
    "QuadrotorPlant",
    "ReferenceShaping",
    "RoverCommand",
    "RoverController",
    "RoverControllerSettings",
    "RoverGeometry",
    "RoverReference",
    "RoverState",
    "RoverStatus",
    "SteeringGains",
    "SubsystemStatus",
    "TrimError",
    "WheelMode",
    "WheelQpSettings",
    "WheelSpeedQp",
    "WindModel",
    "actuator_control_target",
    "air_relative",
    "design_controller",
    "design_copter",
    "design_model",
    "wrap_angle",
]
