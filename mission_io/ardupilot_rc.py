"""ArduPlane's RC input chain for a flying wing in MANUAL, written down once for both sides:
the SITL reads RC_CHANNELS_OVERRIDE through it, the companion inverts it to command the MH900
(`mission_io.flying_wing`'s surfaces and throttle) with RC overrides.

What ArduPlane does with an RC pulse in MANUAL (read in ArduPilot's source):

1. `RCMAP_ROLL`, `RCMAP_PITCH`, `RCMAP_THROTTLE` say which channel is which (default 1, 2, 3).
2. Each channel is calibrated by `RCn_MIN`, `RCn_TRIM`, `RCn_MAX`, `RCn_REVERSED`. MANUAL reads
   the sticks without their dead zone (ModeManual::update -> Plane::roll_in_expo(false) ->
   RC_Channel::get_control_in_zero_dz, ArduPlane/radio.cpp): roll and pitch are "angle"
   channels, RC_Channel::pwm_to_angle_dz_trim with dead zone 0: the pulse clamped to
   [MIN, MAX], then (pwm - TRIM) * 4500 / (MAX - TRIM) above the trim and
   (pwm - TRIM) * 4500 / (TRIM - MIN) below, negated when reversed, in C's integer arithmetic
   (truncated towards zero); the throttle is a "range" channel, RC_Channel::pwm_to_range_dz
   with dead zone 0: (pwm - MIN) * 100 / (MAX - MIN) percent (reversed: MAX - (pwm - MIN)
   first). libraries/RC_Channel/RC_Channel.cpp.
3. `MAN_EXPO_ROLL`, `MAN_EXPO_PITCH` (percent, default 0) bend the sticks:
   out = 4500 * ((1 - a) x + a x^3), x = in / 4500, a = expo / 100 (AP_Math expo_curve).
4. The elevon mixer (Plane::channel_function_mixer, ArduPlane/servos.cpp), on the aileron and
   elevator outputs (+-4500): MIXING_OFFSET scales one input (offset < 0: the elevator by
   (100 - offset) / 100; > 0: the aileron by (100 + offset) / 100), then
   left = (elevator - aileron) * MIXING_GAIN and right = (elevator + aileron) * MIXING_GAIN,
   each clamped to +-4500. "Non-reversed servos go up": a positive output raises the trailing
   edge, and a positive pitch stick (pulse above the trim) pitches the nose up.
5. The servo's +-4500 is its full throw; here that is the contract's ELEVON_FULL_SCALE_RAD, so
   a surface in B&M's sign (trailing edge down > 0) is -output / 4500 * ELEVON_FULL_SCALE_RAD.

Not modelled: a throttle channel with reverse thrust (THR_MIN < 0 makes it an angle channel),
trim servos other than at their middle, FLIGHT_OPTIONS' CENTER_THROTTLE_TRIM.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

from mission_io.errors import MissionIoError
from mission_io.flying_wing import ELEVON_FULL_SCALE_RAD, FlyingWingCommand

ANGLE_FULL_SCALE = 4500  # centidegrees: ArduPilot's SERVO_MAX, an angle channel's high_in
THROTTLE_FULL_SCALE = 100  # percent: ArduPlane's throttle channel's high_in
PWM_IGNORE = 65535  # RC_CHANNELS_OVERRIDE: UINT16_MAX leaves a channel as it was


class RcMappingError(MissionIoError, ValueError):
    """An RC calibration or mixer that ArduPilot would not accept (or we cannot invert)."""


def _c_div(a: int, b: int) -> int:
    """C's integer division: truncated towards zero."""
    q = abs(a) // abs(b)
    return q if (a >= 0) == (b > 0) else -q


@dataclass(frozen=True, slots=True)
class RcChannel:
    """One RC input channel's calibration (ArduPilot's RCn_MIN/TRIM/MAX/REVERSED)."""

    min_pwm: int = 1100
    trim_pwm: int = 1500
    max_pwm: int = 1900
    reversed: bool = False

    def __post_init__(self) -> None:
        for name in ("min_pwm", "trim_pwm", "max_pwm"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or not 800 <= value <= 2200:
                raise RcMappingError(f"RC channel {name} must be an integer in 800..2200 us, "
                                     f"got {value!r}")
        if not self.min_pwm < self.trim_pwm < self.max_pwm:
            raise RcMappingError(f"RC channel: MIN {self.min_pwm} < TRIM {self.trim_pwm} < "
                                 f"MAX {self.max_pwm} does not hold")

    def angle_in(self, pwm: int) -> int:
        """RC_Channel::pwm_to_angle_dz_trim(0, TRIM): -4500..4500."""
        r = min(max(int(pwm), self.min_pwm), self.max_pwm)
        sign = -1 if self.reversed else 1
        if r > self.trim_pwm:
            return sign * _c_div(ANGLE_FULL_SCALE * (r - self.trim_pwm),
                                 self.max_pwm - self.trim_pwm)
        if r < self.trim_pwm:
            return sign * _c_div(ANGLE_FULL_SCALE * (r - self.trim_pwm),
                                 self.trim_pwm - self.min_pwm)
        return 0

    def range_in(self, pwm: int) -> int:
        """RC_Channel::pwm_to_range_dz(0): 0..100."""
        r = min(max(int(pwm), self.min_pwm), self.max_pwm)
        if self.reversed:
            r = self.max_pwm - (r - self.min_pwm)
        if r > self.min_pwm:
            return _c_div(THROTTLE_FULL_SCALE * (r - self.min_pwm), self.max_pwm - self.min_pwm)
        return 0

    def pwm_for_angle(self, value: float) -> int:
        """The pulse whose `angle_in` is nearest `value` (clamped to +-4500)."""
        target = min(max(value, -ANGLE_FULL_SCALE), ANGLE_FULL_SCALE)
        s = -target if self.reversed else target
        if s >= 0:
            ideal = self.trim_pwm + s * (self.max_pwm - self.trim_pwm) / ANGLE_FULL_SCALE
        else:
            ideal = self.trim_pwm + s * (self.trim_pwm - self.min_pwm) / ANGLE_FULL_SCALE
        return self._nearest(ideal, target, self.angle_in)

    def pwm_for_range(self, value: float) -> int:
        """The pulse whose `range_in` is nearest `value` (clamped to 0..100)."""
        target = min(max(value, 0.0), THROTTLE_FULL_SCALE)
        span = self.max_pwm - self.min_pwm
        ideal = self.min_pwm + target * span / THROTTLE_FULL_SCALE
        if self.reversed:
            ideal = self.max_pwm - (ideal - self.min_pwm)
        return self._nearest(ideal, target, self.range_in)

    def _nearest(self, ideal: float, target: float, forward: Callable[[int], int]) -> int:
        # the forward map truncates: try the pulses around the real-valued inverse
        base = math.floor(ideal)
        best = None
        for pwm in range(base - 2, base + 4):
            if not self.min_pwm <= pwm <= self.max_pwm:
                continue
            err = abs(forward(pwm) - target)
            if best is None or err < best[0] - 1e-12:
                best = (err, pwm)
        if best is None:  # ideal beyond the range: the nearest end
            return self.min_pwm if ideal < self.min_pwm else self.max_pwm
        return best[1]


def expo_curve(alpha: float, x: float) -> float:
    """AP_Math's expo_curve: (1 - alpha) x + alpha x^3, x in [-1, 1]."""
    return (1.0 - alpha) * x + alpha * x * x * x


def inverse_expo_curve(alpha: float, y: float) -> float:
    """The x in [-1, 1] with expo_curve(alpha, x) = y (monotonic for alpha in [0, 1))."""
    y = min(max(y, -1.0), 1.0)
    if alpha <= 0.0:
        return y
    lo, hi = -1.0, 1.0
    for _ in range(60):  # bisection: exact to ~1e-18, cheap enough for a few calls per step
        mid = 0.5 * (lo + hi)
        if expo_curve(alpha, mid) < y:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


@dataclass(frozen=True, slots=True)
class ArduPlaneRcMapping:
    """ArduPlane's whole MANUAL chain for an elevon wing (module docstring), both ways."""

    roll: RcChannel = RcChannel()
    pitch: RcChannel = RcChannel()
    throttle: RcChannel = RcChannel()
    roll_channel: int = 1  # RCMAP_ROLL
    pitch_channel: int = 2  # RCMAP_PITCH
    throttle_channel: int = 3  # RCMAP_THROTTLE
    mixing_gain: float = 0.5  # MIXING_GAIN (ArduPlane's default)
    mixing_offset: int = 0  # MIXING_OFFSET, percent
    roll_expo_pct: float = 0.0  # MAN_EXPO_ROLL
    pitch_expo_pct: float = 0.0  # MAN_EXPO_PITCH

    def __post_init__(self) -> None:
        channels = (self.roll_channel, self.pitch_channel, self.throttle_channel)
        if any(isinstance(c, bool) or not isinstance(c, int) or not 1 <= c <= 8
               for c in channels) or len(set(channels)) != 3:
            raise RcMappingError(f"RCMAP roll/pitch/throttle {channels}: three different "
                                 "channels in 1..8")
        if not (math.isfinite(self.mixing_gain) and 0.5 <= self.mixing_gain <= 1.2):
            raise RcMappingError(f"MIXING_GAIN {self.mixing_gain!r}: ArduPlane's range is "
                                 "0.5..1.2")
        if not -1000 <= self.mixing_offset <= 1000:
            raise RcMappingError(f"MIXING_OFFSET {self.mixing_offset!r}: -1000..1000")
        for name in ("roll_expo_pct", "pitch_expo_pct"):
            value = getattr(self, name)
            if not (math.isfinite(value) and 0.0 <= value < 100.0):
                raise RcMappingError(f"{name} {value!r}: 0..99 percent")

    # ---------------------------------------------------------------- vehicle side

    def sticks(self, pwm_by_channel: dict[int, int]) -> tuple[int, int, int]:
        """(aileron_in, elevator_in, throttle_pct) ArduPlane reads from the pulses: +-4500,
        +-4500 and 0..100 (before the expo). A channel missing from the dict reads its trim
        (the throttle: its idle end)."""
        return (self.roll.angle_in(pwm_by_channel.get(self.roll_channel, self.roll.trim_pwm)),
                self.pitch.angle_in(pwm_by_channel.get(self.pitch_channel,
                                                       self.pitch.trim_pwm)),
                self.throttle.range_in(pwm_by_channel.get(
                    self.throttle_channel, self.throttle.max_pwm if self.throttle.reversed
                    else self.throttle.min_pwm)))

    def elevon_outputs(self, aileron_in: float, elevator_in: float) -> tuple[float, float]:
        """Plane::channel_function_mixer: (left, right), +-4500, + = trailing edge up."""
        in1, in2 = aileron_in, elevator_in
        if self.mixing_offset < 0:
            in2 *= (100 - self.mixing_offset) * 0.01
        elif self.mixing_offset > 0:
            in1 *= (100 + self.mixing_offset) * 0.01
        g = self.mixing_gain
        full = ANGLE_FULL_SCALE
        return (min(max((in2 - in1) * g, -full), full), min(max((in2 + in1) * g, -full), full))

    def surfaces(self, aileron_in: float, elevator_in: float,
                 throttle_pct: float) -> FlyingWingCommand:
        """The surfaces and throttle MANUAL sets for these stick inputs (expo, mixer)."""
        full = ANGLE_FULL_SCALE
        roll = full * expo_curve(self.roll_expo_pct / 100, aileron_in / full)
        pitch = full * expo_curve(self.pitch_expo_pct / 100, elevator_in / full)
        left_out, right_out = self.elevon_outputs(roll, pitch)
        scale = ELEVON_FULL_SCALE_RAD / full
        return FlyingWingCommand.from_elevons(-left_out * scale, -right_out * scale,
                                              min(max(throttle_pct, 0.0), 100.0)
                                              / THROTTLE_FULL_SCALE)

    def command(self, pwm_by_channel: dict[int, int]) -> FlyingWingCommand:
        """The surfaces and throttle ArduPlane's MANUAL sets for these pulses."""
        return self.surfaces(*self.sticks(pwm_by_channel))

    # ---------------------------------------------------------------- companion side

    def pwm(self, command: FlyingWingCommand) -> tuple[dict[int, int], bool]:
        """The pulses for `command` ({channel: pwm}), and whether it had to be limited (an
        elevon beyond its throw, or a stick beyond full to mix it)."""
        left, right = command.elevons_rad()
        limit = ELEVON_FULL_SCALE_RAD
        limited = abs(left) > limit or abs(right) > limit
        left, right = min(max(left, -limit), limit), min(max(right, -limit), limit)
        scale = ANGLE_FULL_SCALE / ELEVON_FULL_SCALE_RAD
        out1, out2 = -left * scale, -right * scale  # + = trailing edge up
        g = self.mixing_gain
        in2 = (out1 + out2) / (2.0 * g)  # elevator
        in1 = (out2 - out1) / (2.0 * g)  # aileron
        if self.mixing_offset < 0:
            in2 /= (100 - self.mixing_offset) * 0.01
        elif self.mixing_offset > 0:
            in1 /= (100 + self.mixing_offset) * 0.01
        if abs(in1) > ANGLE_FULL_SCALE or abs(in2) > ANGLE_FULL_SCALE:
            limited = True
        roll = ANGLE_FULL_SCALE * inverse_expo_curve(self.roll_expo_pct / 100,
                                                     in1 / ANGLE_FULL_SCALE)
        pitch = ANGLE_FULL_SCALE * inverse_expo_curve(self.pitch_expo_pct / 100,
                                                      in2 / ANGLE_FULL_SCALE)
        throttle = command.throttle * THROTTLE_FULL_SCALE
        if not 0.0 <= throttle <= THROTTLE_FULL_SCALE:
            limited = True
        return ({self.roll_channel: self.roll.pwm_for_angle(roll),
                 self.pitch_channel: self.pitch.pwm_for_angle(pitch),
                 self.throttle_channel: self.throttle.pwm_for_range(throttle)}, limited)

    # ---------------------------------------------------------------- parameters

    @staticmethod
    def parameter_names() -> tuple[str, ...]:
        """Every parameter `from_parameters` reads (the RCMAP_* ones first)."""
        names = ["RCMAP_ROLL", "RCMAP_PITCH", "RCMAP_THROTTLE"]
        return (*names, "MIXING_GAIN", "MIXING_OFFSET", "MAN_EXPO_ROLL", "MAN_EXPO_PITCH")

    @staticmethod
    def channel_parameter_names(channel: int) -> tuple[str, ...]:
        return tuple(f"RC{channel}_{s}" for s in ("MIN", "TRIM", "MAX", "REVERSED"))

    @classmethod
    def from_parameters(cls, get: Callable[[str], float]) -> ArduPlaneRcMapping:
        """Built from parameter values, `get(name)` (RcMappingError for values ArduPilot
        would not use; whatever `get` raises for a missing one)."""
        def integer(name: str) -> int:
            value = get(name)
            if not (math.isfinite(value) and value == round(value)):
                raise RcMappingError(f"{name} = {value!r} is not an integer")
            return round(value)

        def channel(number: int) -> RcChannel:
            mn, trim, mx, rev = cls.channel_parameter_names(number)
            try:
                return RcChannel(integer(mn), integer(trim), integer(mx), integer(rev) != 0)
            except RcMappingError as exc:
                raise RcMappingError(f"RC{number}: {exc}") from None

        roll_ch, pitch_ch, thr_ch = (integer(n) for n in ("RCMAP_ROLL", "RCMAP_PITCH",
                                                          "RCMAP_THROTTLE"))
        return cls(channel(roll_ch), channel(pitch_ch), channel(thr_ch), roll_ch, pitch_ch,
                   thr_ch, float(get("MIXING_GAIN")), integer("MIXING_OFFSET"),
                   float(get("MAN_EXPO_ROLL")), float(get("MAN_EXPO_PITCH")))
