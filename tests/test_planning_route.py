"""The rover's route on maps `companion map build` makes: the synthetic Parcel F and other
layouts (rows at 37 deg, 1.8 m spacing, curved rows). Every lane is driven exactly once, the
footprint along the whole reference stays off the rows and inside the parcel (checked against
the grid's cells directly, not through the planner's distance transform), the curvature and
steering stay within the vehicle's limits, and the same seed gives the same route."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from planning_maps import map_dir

from companion.planning.mapdata import VineyardMap, load_map
from companion.planning.route import RoutePlan, plan_route
from companion.planning.vehicle import RoverGeometry

G = RoverGeometry()


@pytest.fixture(scope="module", params=["parcel_f", "angle_37", "spacing_1_8", "curved"])
def planned(request: pytest.FixtureRequest) -> tuple[VineyardMap, RoutePlan]:
    m = load_map(map_dir(request.param))
    return m, plan_route(m, np.random.default_rng(1))


def _cells_under_footprints(m: VineyardMap, x: np.ndarray, y: np.ndarray, th: np.ndarray
                            ) -> np.ndarray:
    """Grid values of every cell whose centre lies under the footprint at each pose."""
    res = m.resolution_m
    half = 0.5 * math.hypot(G.length_m, G.width_m)
    k = math.ceil(half / res) + 1
    off = np.arange(-k, k + 1)
    values = []
    for i in range(len(x)):
        c0, r0 = int(x[i] / res), int(-y[i] / res)
        cols = np.clip(c0 + off, 0, m.grid.shape[1] - 1)
        rows = np.clip(r0 + off, 0, m.grid.shape[0] - 1)
        cc, rr = np.meshgrid(cols, rows)
        cx, cy = (cc + 0.5) * res - x[i], -(rr + 0.5) * res - y[i]
        bx = math.cos(th[i]) * cx + math.sin(th[i]) * cy
        by = -math.sin(th[i]) * cx + math.cos(th[i]) * cy
        inside = (np.abs(bx) <= 0.5 * G.length_m) & (np.abs(by) <= 0.5 * G.width_m)
        values.append(m.grid[rr[inside], cc[inside]])
    return np.concatenate(values)


def test_every_lane_driven_exactly_once(planned: tuple[VineyardMap, RoutePlan]) -> None:
    m, plan = planned
    keys = [p.key for p in plan.passes]
    assert sorted(keys) == sorted((ln.parcel, ln.lane) for ln in m.lanes)
    assert len(set(keys)) == len(keys)
    # ... in the reference too: one lane segment each, as long as the lane between its mouths
    lane_segs = [s for s in plan.segments if s["kind"] == "lane"]
    assert sorted((s["parcel"], s["lane"]) for s in lane_segs) == sorted(keys)
    ref = plan.reference
    for s, p in zip(lane_segs, plan.passes, strict=True):
        i0, i1 = s["i0"], s["i1"]
        driven = float(np.hypot(np.diff(ref.x[i0:i1 + 1]), np.diff(ref.y[i0:i1 + 1])).sum())
        assert driven == pytest.approx(p.length_m, abs=3.5)  # less the blend at the entry
    # directions alternate: every lane is left on the side opposite its entry, and the next
    # lane is entered on that side (a headland turn), every turn an RRT* connection
    for a, b in zip(plan.entry_sides[:-1], plan.entry_sides[1:], strict=True):
        assert a != b
    assert len(plan.connections) == len(plan.passes) - 1
    assert all(c.kind == "turn" and c.result.found for c in plan.connections)


def test_footprint_stays_off_the_rows_and_inside_the_parcel(
        planned: tuple[VineyardMap, RoutePlan]) -> None:
    m, plan = planned
    ref = plan.reference
    assert plan.min_clearance_m > 0.0
    step = max(1, len(ref.t) // 4000)
    values = _cells_under_footprints(m, ref.x[::step], ref.y[::step], ref.theta[::step])
    assert not np.any(values == m.values["row"])
    assert not np.any(values == m.values["outside"])
    print(f"minimum clearance {plan.min_clearance_m:.3f} m")


def test_within_the_vehicle_limits(planned: tuple[VineyardMap, RoutePlan]) -> None:
    _, plan = planned
    ref = plan.reference
    assert np.abs(ref.curvature).max() <= G.max_curvature_1_m + 1e-6
    assert np.abs(ref.delta_front).max() <= G.max_steer_rad + 1e-9
    assert np.abs(ref.delta_rear).max() <= G.max_steer_rad + 1e-9
    assert np.abs(ref.speed).max() <= G.max_speed_m_s
    dt = np.diff(ref.t)
    assert dt.min() > 0.0 and dt.max() <= 0.1 + 1e-9
    # continuous: no sample further from the last than the top speed allows
    assert np.hypot(np.diff(ref.x), np.diff(ref.y)).max() <= G.max_speed_m_s * 0.1 + 1e-6
    rate = np.abs(np.diff(ref.delta_front)) / dt
    assert np.percentile(rate, 99.9) <= G.max_steer_rate_rad_s + 1e-6
    assert plan.max_junction_gap_m < 1e-6


def test_turns_are_chosen_by_time(planned: tuple[VineyardMap, RoutePlan]) -> None:
    _, plan = planned
    (order,) = plan.orders
    cands = order["candidates_turns_s"]
    assert order["turns_s"] == pytest.approx(min(cands.values()))
    assert set(cands) == {"boustrophedon", "snake", "optimised"}
    # lanes 2.5 (1.8) m apart: a one-arc U-turn needs 2 x 2.6 m; boustrophedon costs more
    assert cands["boustrophedon"] > order["turns_s"]


def test_parcel_f_route_skips_lanes_and_is_complete() -> None:
    m = load_map(map_dir("parcel_f"))
    plan = plan_route(m, np.random.default_rng(1))
    assert len(plan.passes) == 15
    gaps = [abs(c.lanes[1][1] - c.lanes[0][1]) for c in plan.connections if c.lanes
            and c.lanes[0] is not None]
    assert sum(g >= 2 for g in gaps) >= 12
    assert 1900.0 < plan.reference.length_m < 2100.0


def test_same_seed_same_route() -> None:
    m = load_map(map_dir("angle_37"))
    a = plan_route(m, np.random.default_rng(5))
    b = plan_route(m, np.random.default_rng(5))
    assert np.array_equal(a.reference.x, b.reference.x)
    assert np.array_equal(a.reference.t, b.reference.t)
    assert [p.key for p in a.passes] == [p.key for p in b.passes]


def test_a_start_in_the_headland_is_joined_by_a_transit() -> None:
    m = load_map(map_dir("angle_37"))
    headland = m.cell_centres(m.headland_mask)
    clear = m.field.at(headland[:, 0], headland[:, 1])
    p = headland[int(np.argmax(clear))]
    plan = plan_route(m, np.random.default_rng(1), np.array([p[0], p[1], 0.3]))
    first = plan.connections[0]
    assert first.kind == "transit" and first.lanes is not None and first.lanes[0] is None
    assert plan.segments[0]["kind"] == "transit"
    assert math.hypot(plan.reference.x[0] - p[0], plan.reference.y[0] - p[1]) < 1e-9
    assert plan.min_clearance_m > 0.0


def test_the_lane_lines_are_smoothed_not_moved(planned: tuple[VineyardMap, RoutePlan]) -> None:
    """The map's centre lines (a vertex every 0.5 m, ~1 cm of noise across) smoothed by a local
    quadratic over 6 m: the lane reference's curvature stays within 0.04 1/m (+-1.6 deg of
    counter-phase steering) past the first 4 m of each lane (where it blends from the turn),
    straight or curved rows, where the raw lines gave up to 0.25 1/m; a line moves < 4 cm
    (< 6 cm in the last metre at either end, where the fit is one-sided)."""
    from companion.jobs.rover_metrics import distance_to_polyline
    from companion.planning.lanes import smooth_line

    m, plan = planned
    for lane in m.lanes:
        raw = lane.centre
        smooth = smooth_line(raw)
        d = distance_to_polyline(raw[:, 0], raw[:, 1], smooth[:, 0], smooth[:, 1])
        arc = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(raw, axis=0).T))])
        inner = (arc > 1.0) & (arc < arc[-1] - 1.0)
        assert d[inner].max() < 0.04
        assert d.max() < 0.06
    ref = plan.reference
    for seg in plan.segments:
        if seg["kind"] != "lane":
            continue
        sl = slice(seg["i0"], seg["i1"] + 1)
        s_m = np.concatenate([[0.0], np.cumsum(np.hypot(np.diff(ref.x[sl]),
                                                        np.diff(ref.y[sl])))])
        assert np.abs(ref.curvature[sl][s_m > 4.0]).max() < 0.04


def test_a_start_at_a_lanes_mouth_plans() -> None:
    """Standing at the first lane's mouth, almost along it (the curved map's lane 0 heads 84
    deg, the rover 90): the transit onto the lane is one sample long; the route starts where
    the rover stands and its segments chain sample to sample (a one-sample piece once made the
    builder index an empty column)."""
    from companion.planning.lanes import lane_passes

    m = load_map(map_dir("curved"))
    mouth = next(p for p in lane_passes(m, G) if p.lane == 0).mouth("start")
    plan = plan_route(m, np.random.default_rng(1), np.array([mouth[0], mouth[1], math.pi / 2]))
    assert math.hypot(plan.reference.x[0] - mouth[0], plan.reference.y[0] - mouth[1]) < 1e-9
    segs = plan.segments
    assert segs[0]["i0"] == 0 and segs[-1]["i1"] == len(plan.reference.t) - 1
    for a, b in itertools.pairwise(segs):
        assert b["i0"] == a["i1"] and b["i1"] > b["i0"]
    assert sum(s["kind"] == "lane" for s in segs) == len(m.lanes)


@pytest.mark.parametrize("off_deg", [75.0, -75.0, 120.0, -120.0])
def test_a_rover_put_down_at_a_narrow_lanes_mouth_facing_across_it_plans(off_deg: float) -> None:
    """Put down at the mouth of a 1.8 m-spacing lane facing 75 or 120 deg off the lane (either
    way): the transit onto the lane turns in the headland (with reverse where it must) and the
    whole route follows, starting where the rover stands, every lane driven once, the
    footprint off the rows and inside the parcel and the reference within the vehicle's
    limits. (At -75 deg the local planner used to stand still at the start, the clearance
    reward outweighing the progress at rest, and the route failed.)"""
    from companion.planning.lanes import lane_passes

    m = load_map(map_dir("spacing_1_8"))
    entry = next(p for p in lane_passes(m, G) if p.lane == 0).entry_pose("start")
    start = np.array([entry[0], entry[1], entry[2] + math.radians(off_deg)])
    plan = plan_route(m, np.random.default_rng(1), start)
    ref = plan.reference
    assert plan.start_source == "given"
    assert math.hypot(ref.x[0] - start[0], ref.y[0] - start[1]) < 1e-9
    assert abs(float(np.angle(np.exp(1j * (ref.theta[0] - start[2]))))) < 1e-6
    assert plan.segments[0]["kind"] == "transit" and plan.connections[0].kind == "transit"
    keys = [p.key for p in plan.passes]
    assert sorted(keys) == sorted((ln.parcel, ln.lane) for ln in m.lanes)
    assert len(set(keys)) == len(keys)
    assert plan.min_clearance_m > 0.0
    values = _cells_under_footprints(m, ref.x[::2], ref.y[::2], ref.theta[::2])
    assert not np.any(values == m.values["row"])
    assert not np.any(values == m.values["outside"])
    assert np.abs(ref.curvature).max() <= G.max_curvature_1_m + 1e-6
    assert np.abs(ref.delta_front).max() <= G.max_steer_rad + 1e-9
    assert np.abs(ref.delta_rear).max() <= G.max_steer_rad + 1e-9
    assert np.hypot(np.diff(ref.x), np.diff(ref.y)).max() <= G.max_speed_m_s * 0.1 + 1e-6
    assert plan.max_junction_gap_m < 1e-6
