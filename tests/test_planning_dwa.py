"""The DWA: on open ground it follows its path; with an obstacle the path does not know about,
it drives round it and still reaches the goal, within the vehicle's limits throughout."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.planning.clearance import ClearanceField
from companion.planning.dwa import Dwa, DwaSettings, DwaState, GuidePath, Trajectory
from companion.planning.vehicle import RoverGeometry, steer_kinematics, wheel_speed_ratio

RES = 0.1
G = RoverGeometry()


def _field(obstacle: bool) -> ClearanceField:
    b = np.zeros((200, 300), bool)  # 30 x 20 m
    b[:3, :] = b[-3:, :] = True
    b[:, :3] = b[:, -3:] = True
    if obstacle:  # a 1.0 x 1.2 m box across the path at x = 15 m
        b[round(9.4 / RES):round(10.6 / RES), round(14.5 / RES):round(15.5 / RES)] = True
    return ClearanceField(b, RES)


def _straight() -> GuidePath:
    x = np.arange(5.0, 25.0 + 1e-9, 0.05)
    return GuidePath.from_poses(np.column_stack([x, np.full(len(x), -10.0),
                                                 np.zeros(len(x))]), 1)


def _limits_hold(tr: Trajectory, settings: DwaSettings) -> None:
    assert np.abs(tr.delta_front).max() <= G.max_steer_rad + 1e-9
    assert np.abs(tr.delta_rear).max() <= G.max_steer_rad + 1e-9
    rate = G.max_steer_rate_rad_s * settings.period_s + 1e-9
    assert np.abs(np.diff(tr.delta_front)).max() <= rate
    assert np.abs(np.diff(tr.delta_rear)).max() <= rate
    assert np.abs(np.diff(tr.u)).max() <= settings.accel_m_s2 * settings.period_s + 1e-9
    ratio = wheel_speed_ratio(np.tan(tr.delta_front), np.tan(tr.delta_rear), G)
    assert np.max(np.abs(tr.u) * ratio / G.wheel_radius_m) <= G.max_wheel_speed_rad_s + 1e-6
    # the recorded curvature is the kinematics' of the recorded steering
    _, kap, _ = steer_kinematics(np.tan(tr.delta_front), np.tan(tr.delta_rear), G)
    assert np.allclose(kap, tr.curvature)


def test_follows_a_clear_path_and_stops_at_its_end() -> None:
    field = _field(False)
    settings = DwaSettings()
    tr, end = Dwa(field, G, settings).follow(_straight(), DwaState(5.0, -10.0, 0.0), True)
    assert tr.reached
    assert math.hypot(end.x - 25.0, end.y + 10.0) < 0.1 and abs(end.u) < 0.05
    assert np.abs(tr.y + 10.0).max() < 0.05
    assert tr.u.max() == pytest.approx(settings.speed_m_s, abs=0.05)
    _limits_hold(tr, settings)


def test_drives_round_an_obstacle_on_the_path_and_reaches_the_goal() -> None:
    field = _field(True)
    settings = DwaSettings()
    tr, end = Dwa(field, G, settings).follow(_straight(), DwaState(5.0, -10.0, 0.0), True)
    assert tr.reached
    assert math.hypot(end.x - 25.0, end.y + 10.0) < 0.1
    clear = field.footprint_clearance(tr.x, tr.y, tr.theta, G)
    assert clear.min() > 0.0
    beside = np.abs(tr.x - 15.0) < 0.5
    assert np.abs(tr.y[beside] + 10.0).min() > 0.6 + 0.5  # the box's half width + the body's
    _limits_hold(tr, settings)


def test_one_step_is_the_dynamic_window() -> None:
    dwa = Dwa(_field(False), G)
    st = DwaState(5.0, -10.0, 0.0, 0.5, 0.1, -0.1)
    cmd = dwa.step(st, _straight(), 0.0, False)
    assert cmd is not None
    u, df, dr = cmd
    assert abs(u - 0.5) <= 0.05 + 1e-9
    assert abs(df - 0.1) <= 0.2 + 1e-9 and abs(dr + 0.1) <= 0.2 + 1e-9


def test_nothing_admissible_is_reported() -> None:
    b = np.zeros((200, 300), bool)
    b[:, round(5.9 / RES):] = True  # a wall just ahead of the nose
    dwa = Dwa(ClearanceField(b, RES), G)
    assert dwa.step(DwaState(5.0, -10.0, 0.0, 0.8), _straight(), 0.0, True) is None


# ------------------------------------------------------------------ the faster step, same choice


def _situations(field: ClearanceField, paths: list[GuidePath], n: int, seed: int
                ) -> list[tuple[DwaState, GuidePath, float, bool, float | None]]:
    """Seeded states near the paths (off them by up to ~1 m, heading and steering anywhere in
    their limits, moving or not), both end modes, some with an unchecked tail."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        path = paths[int(rng.integers(len(paths)))]
        i = int(rng.integers(len(path.s)))
        p = path.poses[i]
        u_max = 0.8 if path.direction > 0 else 0.5
        st = DwaState(float(p[0] + rng.normal(0.0, 0.4)), float(p[1] + rng.normal(0.0, 0.4)),
                      float(p[2] + rng.normal(0.0, 0.4)),
                      float(path.direction * rng.uniform(-0.1, u_max)),
                      float(rng.uniform(-G.max_steer_rad, G.max_steer_rad)),
                      float(rng.uniform(-G.max_steer_rad, G.max_steer_rad)))
        unchecked = float(path.s[-1] - rng.uniform(0.0, 2.0)) if rng.random() < 0.2 else None
        out.append((st, path, float(path.s[i]), bool(rng.random() < 0.5), unchecked))
    return out


def _paths() -> list[GuidePath]:
    """A straight path, a reversing one, an S-bend and one running off the grid's edge."""
    th = np.linspace(0.0, 2.0 * math.pi, 400)
    x = 8.0 + 12.0 * th / (2.0 * math.pi)
    y = -10.0 + 2.0 * np.sin(th)
    head = np.arctan2(np.gradient(y), np.gradient(x))
    edge = np.arange(24.0, 34.0, 0.05)  # the grid ends at x = 30 m
    back = _straight().poses[::-1].copy()
    return [_straight(), GuidePath.from_poses(back, -1),
            GuidePath.from_poses(np.column_stack([x, y, head]), 1),
            GuidePath.from_poses(np.column_stack([edge, np.full(len(edge), -2.0),
                                                  np.zeros(len(edge))]), 1)]


@pytest.mark.parametrize("obstacle", [False, True])
def test_the_step_chooses_what_the_whole_window_step_chose(obstacle: bool) -> None:
    """The step evaluates only the commands still in the running, on padded lookups, with one
    search for both path coordinates: on 1500 seeded situations (by the grid's edge and off it
    too, forwards and in reverse, stopping or not) it chooses exactly the command the
    whole-window step of before chose, or None where that did."""
    from benchmarks.dwa_reference import ReferenceStep

    field = _field(obstacle)
    dwa = Dwa(field, G)
    reference = ReferenceStep(dwa)
    nothing = 0
    for st, path, s_proj, stop, unchecked in _situations(field, _paths(), 1500, 7):
        ours = dwa.step(st, path, s_proj, stop, unchecked)
        theirs = reference(st, path, s_proj, stop, unchecked)
        assert ours == theirs, (st, s_proj, stop, unchecked)
        nothing += ours is None
    assert nothing < 750  # most situations have an admissible command


def test_the_whole_drive_round_an_obstacle_is_unchanged(monkeypatch: pytest.MonkeyPatch) -> None:
    """`follow` round an obstacle the path does not know (the navigation-function mode too):
    the same trajectory, sample for sample, as with the whole-window step."""
    from benchmarks.dwa_reference import ReferenceStep

    field = _field(True)
    ours, _ = Dwa(field, G).follow(_straight(), DwaState(5.0, -10.0, 0.0), True)
    old = Dwa(field, G)
    monkeypatch.setattr(old, "step", ReferenceStep(old))
    theirs, _ = old.follow(_straight(), DwaState(5.0, -10.0, 0.0), True)
    assert ours.steps == theirs.steps and ours.reached and theirs.reached
    for name in ("x", "y", "theta", "u", "delta_front", "delta_rear"):
        assert np.array_equal(getattr(ours, name), getattr(theirs, name)), name


def test_on_a_mapped_lane_layout_the_choice_is_unchanged() -> None:
    """The same on a map `companion map build` made (1.8 m spacing at 0.05 m cells): states
    along the lanes' lines and in the headlands."""
    from planning_maps import map_dir

    from benchmarks.dwa_reference import ReferenceStep
    from companion.planning.lanes import lane_passes
    from companion.planning.mapdata import load_map

    m = load_map(map_dir("spacing_1_8"))
    paths = []
    for lane in lane_passes(m, G)[:3]:
        line = lane.line
        d = np.diff(line, axis=0)
        head = np.append(np.arctan2(d[:, 1], d[:, 0]), math.atan2(d[-1, 1], d[-1, 0]))
        paths.append(GuidePath.from_poses(np.column_stack([line, head]), 1))
    dwa = Dwa(m.field, G)
    reference = ReferenceStep(dwa)
    for st, path, s_proj, stop, unchecked in _situations(m.field, paths, 600, 11):
        assert dwa.step(st, path, s_proj, stop, unchecked) == reference(
            st, path, s_proj, stop, unchecked), (st, s_proj, stop, unchecked)
