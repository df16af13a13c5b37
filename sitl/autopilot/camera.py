"""The survey camera: photos by distance travelled (MAV_CMD_DO_SET_CAM_TRIGG_DIST), as
ArduPilot's AP_Camera does it (AP_Camera_Backend::update, take_picture,
prep_mavlink_msg_camera_feedback).

* DO_SET_CAM_TRIGG_DIST param1 > 0 starts triggering every param1 metres of ground distance;
  0 stops it. param3 = 1 takes a photo at once (common.xml "trigger once immediately").
* A photo is taken when the vehicle is at least the trigger distance (horizontal, from the
  local NED position) away from where the last photo was taken — ArduPilot measures from the
  last photo's location, not along the path; the first distance counts from where triggering
  started. Checked at every plant step (100 Hz: 12 cm at survey speed), so the spacing is the
  trigger distance to within a step's travel.
* Each photo sends CAMERA_TRIGGER (time_usec: simulated time since boot, the stamp of
  ODOMETRY; seq from 0: PX4's camera_trigger message) and CAMERA_FEEDBACK as ArduPilot does
  (time_usec: UNIX time as SYSTEM_TIME tells it, where ArduPilot gives its GPS's; img_idx from
  1; lat/lng degE7; alt_msl and alt_rel (above home) in m; roll, pitch, yaw in degrees; flags
  CAMERA_FEEDBACK_PHOTO; completed_captures the count so far). Both flavours send both.
"""

from __future__ import annotations

import math

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from mission_io.protocol.common import Message
from sitl.autopilot.vehicle import VehicleState


class DistanceCamera:
    """Distance triggering and the photo messages (module docstring)."""

    def __init__(self) -> None:
        self.trigger_distance_m = 0.0
        self.photos = 0
        self._last_ne: tuple[float, float] | None = None

    @property
    def active(self) -> bool:
        return self.trigger_distance_m > 0.0

    def set_trigger_distance(self, distance_m: float, trigger_now: bool, s: VehicleState,
                             home_alt_amsl_m: float, unix_usec: int, time_usec: int
                             ) -> list[Message]:
        """DO_SET_CAM_TRIGG_DIST: a distance <= 0 (or not a number) stops triggering."""
        self.trigger_distance_m = distance_m if math.isfinite(distance_m) and distance_m > 0 \
            else 0.0
        here = (s.position_ned_m[0], s.position_ned_m[1])
        # AP_Camera_Backend::update: the distance counts from where triggering started
        self._last_ne = here if self.active else None
        if trigger_now:
            return self._photo(s, home_alt_amsl_m, unix_usec, time_usec)
        return []

    def update(self, s: VehicleState, home_alt_amsl_m: float, unix_usec: int, time_usec: int
               ) -> list[Message]:
        """A photo if the vehicle has travelled the trigger distance since the last one."""
        if not self.active:
            return []
        last = self._last_ne
        n, e = s.position_ned_m[0], s.position_ned_m[1]
        if last is None:
            self._last_ne = (n, e)
            return []
        if math.hypot(n - last[0], e - last[1]) < self.trigger_distance_m:
            return []
        return self._photo(s, home_alt_amsl_m, unix_usec, time_usec)

    def _photo(self, s: VehicleState, home_alt_amsl_m: float, unix_usec: int, time_usec: int
               ) -> list[Message]:
        seq = self.photos
        self.photos += 1
        self._last_ne = (s.position_ned_m[0], s.position_ned_m[1])
        roll, pitch, yaw = (math.degrees(a) for a in s.euler_rad)
        return [
            mavlink.MAVLink_camera_trigger_message(time_usec, seq),
            mavlink.MAVLink_camera_feedback_message(
                unix_usec, 0, 0, seq + 1, round(s.lat_deg * 1e7), round(s.lon_deg * 1e7),
                s.alt_amsl_m, s.alt_amsl_m - home_alt_amsl_m, roll, pitch, yaw % 360.0, 0.0,
                mavlink.CAMERA_FEEDBACK_PHOTO, seq + 1),
        ]
