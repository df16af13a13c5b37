"""The quadrotor's headland gating (issue 11 §1.3): hold short of a headland until the
`HeadlandGate` grants it, without a jump in the reference and without touching the MPC.

**Where.** The headlands are `cooperative.read_headlands`'s polygons, grown by
`GateSettings.margin_m` and placed in the vehicle's local frame; co-occupancy is judged on the
ground track (2-D), so only north and east count. Along the nominal reference (the flight
`copter_plan` planned), every sample where it comes into a grown headland is an *entry*; its
*stop point* is the last sample before it at least `stop_short_m` from the grown polygon; the
*decision point* is where a smooth stop at the stop point has to begin; the *request point*
`request_ahead_s` of reference time before that.

**How (a reference book).** For every entry a *detour* is built once, before take-off: the
nominal reference re-timed, p(t) = p_nom(τ(t)), with the reference's rate dτ/dt = σ falling
from 1 to 0 as 1 − S(u), S the septic smoothstep 35u⁴ − 84u⁵ + 70u⁶ − 20u⁷ (zero first to third
derivatives at both ends, so the snap the MPC's torque reference is computed from stays
continuous; peak |σ̇| = 2.1875 / T), so the reference stops exactly at the stop point (∫σ = T/2);
then a hover there, then σ rising back to 1 and the nominal again. The MPC tracks one
trajectory, all detours followed by the nominal (`ReferenceBook`); the job moves the sample it
asks for from one piece to another only where both pieces are identical for the whole horizon
(or, at the decision point, identical now and diverging only ahead): joining a detour at the
decision point, looping within the hover while refused, leaving the hover for its
re-acceleration when granted, and back on the nominal once at speed again. The MPC is never
re-set (its disturbance estimate skips the one step of each jump: `CopterController`'s gap
rule), and the vehicle never sees a jump of its reference.

**The protocol** (`companion.coop.gate`): at the request point, holding no headland, the job
calls `request(h)`; at the decision point it asks `granted(h)` and, refused, takes the detour;
while braking and hovering it asks `granted(h)` every control step (a grant in the hover
starts the re-acceleration at the next step); it calls `release(h)` once the reference is
past the headland and the vehicle's own position is outside the grown polygon. A headland
the flight never leaves (home inside it) is released once landed and disarmed
(`copter.fly_copter_map`). Home in a headland: the take-off is an entry at sample 0 (the
vehicle waits on the ground, armed, under the MPC's ground hold) and the landing an ordinary
entry (it hovers short of the headland, on the return leg or in the last lane, until
granted).
"""

from __future__ import annotations

import enum
import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import shapely
from numpy.typing import NDArray
from pyproj import Transformer
from scipy.interpolate import CubicSpline
from shapely.geometry.base import BaseGeometry

from companion.control.trajectory import FlatTrajectory
from companion.coop.gate import HeadlandGate
from companion.errors import CompanionError
from companion.planning.cooperative import Headland, HeadlandKey
from companion.planning.mapdata import VineyardMap
from mission_io.geo import LocalFrame

FloatArray = NDArray[np.float64]
#: samples either side of a jump over which the derivatives (4 nested central differences)
#: must see identical positions for the two pieces to agree exactly
EDGE = 5


class CopterGateError(CompanionError, ValueError):
    """A route the headland gating cannot hold short on (headlands too close on the route)."""


@dataclass(frozen=True)
class GateSettings:
    """- `margin_m`: each headland grown by this (the rotor span's half and tracking error);
    - `stop_short_m`: the stop point's distance from the grown headland;
    - `request_ahead_s`: reference time between the request and the decision point;
    - `brake_acceleration_m_s2`: the re-timing's peak deceleration (and re-acceleration);
    - `hover_samples`: the length of the hover piece beyond the horizon and its edges."""

    margin_m: float = 1.0
    stop_short_m: float = 1.0
    request_ahead_s: float = 5.0
    brake_acceleration_m_s2: float = 1.2
    hover_samples: int = 40

    def __post_init__(self) -> None:
        for name in ("margin_m", "stop_short_m", "request_ahead_s", "brake_acceleration_m_s2"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0) or (
                    name == "brake_acceleration_m_s2" and value <= 0.0):
                raise CopterGateError(f"GateSettings.{name} must be a number >= 0 (> 0 for "
                                      f"the acceleration), got {value!r}")
        if self.hover_samples < 2 * EDGE:
            raise CopterGateError(f"GateSettings.hover_samples must be >= {2 * EDGE}")


def headlands_in_frame(m: VineyardMap, headlands: Sequence[Headland], frame: LocalFrame,
                       margin_m: float) -> dict[HeadlandKey, BaseGeometry]:
    """Each headland grown by `margin_m`, in the local frame's (north, east) coordinates."""
    if m.crs is None:
        raise CopterGateError(f"{m.source}: a local map (no CRS) cannot be placed under a "
                              "vehicle's home")
    to_frame = Transformer.from_crs(m.crs, frame.crs, always_xy=True)

    def local(xy: FloatArray) -> FloatArray:
        east, north = to_frame.transform(*m.to_crs(xy[:, 0], xy[:, 1]))
        return np.column_stack([north, east])

    out = {}
    for h in headlands:
        grown = shapely.transform(h.area.buffer(margin_m) if margin_m > 0 else h.area, local)
        shapely.prepare(grown)
        out[h.key] = grown
    return out


def smoothstep7(u: FloatArray) -> FloatArray:
    """S(u) = 35u⁴ − 84u⁵ + 70u⁶ − 20u⁷ on [0, 1] (0 to 1, zero first to third derivatives
    at both ends)."""
    return np.asarray(u**4 * (35.0 - 84.0 * u + 70.0 * u**2 - 20.0 * u**3), float)


def smoothstep7_integral(u: FloatArray) -> FloatArray:
    """∫₀ᵘ S = 7u⁵ − 14u⁶ + 10u⁷ − 2.5u⁸ (1/2 at u = 1)."""
    return np.asarray(u**5 * (7.0 - 14.0 * u + 10.0 * u**2 - 2.5 * u**3), float)


@dataclass(frozen=True)
class Entry:
    """One entry of the nominal reference into a headland (nominal sample indices)."""

    headland: HeadlandKey
    inside: int  # the first sample inside the grown headland
    leaves: int  # the first sample after it outside again (samples: never)
    stop: int  # the stop point
    decide: int  # where braking to the stop point begins (= stop for an entry at rest)
    request: int
    brakes: bool  # False: the reference is at rest at the stop point (take-off at home)


@dataclass(frozen=True, eq=False)
class Detour:
    """An entry's detour: book samples [base, base + size); `tau` the nominal time (samples)
    of each; the hover [hover_lo, hover_hi) (local indices) and the first continuation
    sample (local) at which the detour is the nominal again, at speed."""

    entry: Entry
    base: int
    tau: FloatArray
    hover_lo: int
    hover_hi: int
    rejoin: int

    @property
    def size(self) -> int:
        return int(self.tau.size)


@dataclass(frozen=True, eq=False)
class ReferenceBook:
    """The trajectory the MPC tracks: every detour, then the nominal (`nominal_base`)."""

    trajectory: FlatTrajectory
    nominal: FlatTrajectory
    nominal_base: int
    detours: tuple[Detour, ...]
    headlands: dict[HeadlandKey, BaseGeometry]
    horizon: int


def _entries(nominal: FlatTrajectory, headlands: dict[HeadlandKey, BaseGeometry],
             s: GateSettings, brake_samples: int) -> list[Entry]:
    pos = nominal.position_ned_m
    n, e = pos[:, 0], pos[:, 1]
    samples = nominal.samples
    speed = np.linalg.norm(nominal.velocity_ned_m_s, axis=1)
    ahead = round(s.request_ahead_s / nominal.dt_s)
    half = brake_samples // 2
    found: list[Entry] = []
    for key, area in headlands.items():
        inside = shapely.contains_xy(area, n, e)
        k = 0
        while k < samples:
            if not inside[k]:
                k += 1
                continue
            out = k + int(np.argmax(~inside[k:])) if not np.all(inside[k:]) else samples
            if k == 0:
                if speed[0] > 1e-6:
                    raise CopterGateError("the reference starts inside a headland moving")
                found.append(Entry(key, 0, out, 0, 0, 0, False))
            else:
                dist = shapely.distance(area, shapely.points(n[:k], e[:k]))
                far = np.flatnonzero(dist >= s.stop_short_m)
                if far.size == 0:
                    raise CopterGateError(f"headland {key[1]} of parcel {key[0]}: the route "
                                          "comes into it with no stop point before it")
                stop = int(far[-1])
                decide = stop - half
                found.append(Entry(key, k, out, stop, decide, max(0, decide - ahead), True))
            k = out
    found.sort(key=lambda en: en.inside)
    for a, b in itertools.pairwise(found):
        stop_ne = pos[b.stop, :2]
        if b.decide <= a.stop + half + 3 * EDGE or any(
                shapely.contains_xy(area, *stop_ne) for area in headlands.values()):
            raise CopterGateError(
                f"headland {b.headland[1]} of parcel {b.headland[0]} follows headland "
                f"{a.headland[1]} of parcel {a.headland[0]} too closely on the route for a "
                "stop between them (a vehicle waiting must hold no headland)")
    if found and found[0].brakes and found[0].decide < 0:
        raise CopterGateError("the first headland is too close to home to brake before it")
    return found


def _retimed(nominal: FlatTrajectory, tau: FloatArray) -> FlatTrajectory:
    """The nominal at the fractional sample times `tau` (exact at whole ones; a cubic spline
    between), its derivatives by the same differences as the nominal's."""
    lo = max(0, math.floor(float(tau.min())) - 4)
    hi = min(nominal.samples, math.ceil(float(tau.max())) + 5)
    grid = np.arange(lo, hi, dtype=float)
    whole = np.abs(tau - np.round(tau)) < 1e-9
    idx = np.clip(np.round(tau).astype(int), 0, nominal.samples - 1)

    def at(series: FloatArray) -> FloatArray:
        out = np.array(series[idx], float)
        if not np.all(whole) and hi - lo >= 2:
            spline = CubicSpline(grid, series[lo:hi], axis=0)
            out[~whole] = spline(tau[~whole])
        return out

    return FlatTrajectory.from_samples(nominal.dt_s, at(nominal.position_ned_m),
                                       at(nominal.yaw_rad), at(nominal.height_agl_m))


def _detour_tau(entry: Entry, brake: int, hover: int, tail: int) -> tuple[FloatArray, int,
                                                                           int, int]:
    prefix = EDGE + 1
    parts = []
    if entry.brakes:
        parts.append(entry.decide - prefix + np.arange(prefix, dtype=float))
        u = np.arange(brake + 1) / brake
        parts.append(entry.decide + np.arange(brake + 1) - brake * smoothstep7_integral(u))
        parts[-1][-1] = entry.stop  # exactly (∫σ = brake / 2)
    hover_lo = sum(p.size for p in parts)
    parts.append(np.full(hover, float(entry.stop)))
    hover_hi = hover_lo + hover
    if entry.brakes:
        u = np.arange(1, brake + 1) / brake
        parts.append(entry.stop + brake * smoothstep7_integral(u))
        parts[-1][-1] = entry.stop + brake // 2
        start = entry.stop + brake // 2
    else:
        start = entry.stop - 1
    rejoin = sum(p.size for p in parts) + EDGE
    parts.append(start + 1 + np.arange(tail, dtype=float))
    return np.concatenate(parts), hover_lo, hover_hi, rejoin


def build_book(nominal: FlatTrajectory, headlands: dict[HeadlandKey, BaseGeometry],
               horizon: int, settings: GateSettings | None = None) -> ReferenceBook:
    """The detours of every headland entry of `nominal`, and the book of them all."""
    s = settings or GateSettings()
    dt = nominal.dt_s
    vmax = float(np.max(np.linalg.norm(nominal.velocity_ned_m_s, axis=1)))
    # peak deceleration of σ = 1 − S(t/T): v · 2.1875 / T
    brake = max(2 * EDGE, 2 * math.ceil(2.1875 * vmax / s.brake_acceleration_m_s2 / dt / 2))
    hover = s.hover_samples + horizon + 2 * EDGE
    tail = 3 * EDGE + horizon + 2
    entries = _entries(nominal, headlands, s, brake)
    detours: list[Detour] = []
    pieces: list[FlatTrajectory] = []
    base = 0
    for entry in entries:
        tau, lo, hi, rejoin = _detour_tau(entry, brake, hover, tail)
        if float(tau.max()) > nominal.samples - 1:
            tau = np.minimum(tau, nominal.samples - 1)
        pieces.append(_retimed(nominal, tau))
        detours.append(Detour(entry, base, tau, lo, hi, rejoin))
        base += tau.size
    pieces.append(nominal)
    book = _concatenate(pieces)
    return ReferenceBook(book, nominal, base, tuple(detours), headlands, horizon)


def _concatenate(pieces: Sequence[FlatTrajectory]) -> FlatTrajectory:
    if len(pieces) == 1:
        return pieces[0]
    names = ("position_ned_m", "velocity_ned_m_s", "acceleration_ned_m_s2", "jerk_ned_m_s3",
             "snap_ned_m_s4", "yaw_rad", "yaw_rate_rad_s", "yaw_acceleration_rad_s2",
             "height_agl_m")
    arrays = [np.concatenate([getattr(p, name) for p in pieces]) for name in names]
    return FlatTrajectory(pieces[0].dt_s, *arrays)


class Where(enum.Enum):
    NOMINAL = "nominal"
    DETOUR = "detour"


@dataclass
class GateEvent:
    """What the job did with the gate, at a vehicle time (s)."""

    time_s: float
    what: str  # request, granted, hold, go, release
    headland: HeadlandKey

    def to_dict(self) -> dict[str, object]:
        return {"time_s": round(self.time_s, 3), "what": self.what,
                "parcel": self.headland[0], "side": self.headland[1]}


@dataclass
class GateCursor:
    """Each control step: which book sample the MPC tracks, and the gate's calls."""

    book: ReferenceBook
    gate: HeadlandGate
    events: list[GateEvent] = field(default_factory=list)
    offset: int = 0  # book index = step count − offset
    where: Where = Where.NOMINAL
    detour: int = -1
    next_entry: int = 0
    requested: bool = False
    granted: bool = False
    held: HeadlandKey | None = None
    held_leaves: int = 0

    def __post_init__(self) -> None:
        self.offset = -self.book.nominal_base

    @property
    def entries(self) -> tuple[Entry, ...]:
        return tuple(d.entry for d in self.book.detours)

    def step(self, step_count: int, time_s: float, north_m: float, east_m: float
             ) -> tuple[int, int, bool]:
        """(book index for the MPC, nominal index it stands for, whether holding: off the
        nominal's timing)."""
        b = self.book
        j = step_count - self.offset
        k_nom = self._nominal_index(j)
        if self.held is not None and k_nom >= self.held_leaves and not shapely.contains_xy(
                b.headlands[self.held], north_m, east_m):
            self.gate.release(self.held)
            self.events.append(GateEvent(time_s, "release", self.held))
            self.held = None
        entry = (b.detours[self.next_entry].entry if self.next_entry < len(b.detours)
                 else None)
        if entry is not None and not self.requested and self.held is None \
                and k_nom >= entry.request:
            self.gate.request(entry.headland)
            self.requested = True
            self.events.append(GateEvent(time_s, "request", entry.headland))
        if entry is not None and self.where is Where.NOMINAL and j - b.nominal_base \
                >= entry.decide:
            if self._ask(entry, time_s):
                self._passed(entry)
            else:
                d = b.detours[self.next_entry]
                # the nominal at `decide` is the detour at its first braking sample
                local = (EDGE + 1 if entry.brakes else d.hover_lo) + (
                    j - b.nominal_base - entry.decide)
                j = self._jump(j, d.base + local)
                self.where, self.detour = Where.DETOUR, self.next_entry
                self.events.append(GateEvent(time_s, "hold", entry.headland))
        elif self.where is Where.DETOUR:
            d = b.detours[self.detour]
            local = j - d.base
            if not self.granted:  # asked every step (a grant is seen at the next)
                self.granted = self._ask(d.entry, time_s)
                if self.granted:
                    self.events.append(GateEvent(time_s, "go", d.entry.headland))
            # granted: to the hover's last sample, the re-acceleration's first at the next
            # step (the derivatives there differ from the rest's by S's ~1e-9: it is flat)
            go = d.hover_hi - 1
            if self.granted and d.hover_lo <= local < go:
                j = self._jump(j, d.base + go)
            elif not self.granted and local >= d.hover_hi - EDGE - b.horizon - 1:
                j = self._jump(j, d.base + d.hover_lo + EDGE)  # the same rest, again
            elif self.granted and local >= d.rejoin:
                k = round(float(d.tau[local]))
                j = self._jump(j, b.nominal_base + k)
                self._passed(d.entry)
                self.where = Where.NOMINAL
        k_nom = self._nominal_index(j)
        holding = self.where is Where.DETOUR
        return j, k_nom, holding

    def _ask(self, entry: Entry, time_s: float) -> bool:
        if not self.requested:
            return False
        ok = bool(self.gate.granted(entry.headland))
        if ok and self.where is Where.NOMINAL:
            self.events.append(GateEvent(time_s, "granted", entry.headland))
        return ok

    def _passed(self, entry: Entry) -> None:
        self.held, self.held_leaves = entry.headland, entry.leaves
        self.next_entry += 1
        self.requested = self.granted = False

    def _jump(self, j: int, target: int) -> int:
        self.offset += j - target
        return target

    def _nominal_index(self, j: int) -> int:
        b = self.book
        if j >= b.nominal_base:
            return j - b.nominal_base  # past the end once the reference has ended
        for d in b.detours:
            if d.base <= j < d.base + d.size:
                return round(float(d.tau[j - d.base]))
        return 0
