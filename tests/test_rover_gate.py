"""The rover's headland gate in the closed loop: `companion run --vehicle rover4ws --work FILE
--headlands HOST:PORT` against the `sitl` rover in lockstep, judged on the SITL's own .tlog.

A scripted holder (a second gate client, in this test) takes the end headland before the
rover starts and keeps it until the rover has asked for it and then polled the gate for 500
control steps (it is held, so it asks every step: ~10 s of simulated time at 50 Hz); then it
releases it. On the recorded track: the rover never inside the end headland (grown by the
gate's 1.0 m margin) before the companion saw the grant; a smooth stop short of it (at rest
for seconds within a metre of the grown polygon, deceleration bounded); then in after the
release, the turn, the second lane, parked in it short of the start headland; both lanes
within the loop's usual 0.10 m RMS, the footprint clear of the rows, back in HOLD.
"""

from __future__ import annotations

import asyncio
import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import shapely
from field_support import into_lane_deg, mouth, small_block
from rover_loop_support import (
    Run,
    footprint_clearance,
    lane_errors,
    map_track,
    read_record,
    run_rover,
)
from shapely.affinity import translate

from companion.coop.client import headland_gate
from companion.coop.server import HeadlandServer, serve_headlands
from companion.coop.work import WorkOrder, write_work_order
from companion.planning.cooperative import HeadlandKey, read_headlands
from companion.planning.mapdata import load_map
from mission_io.modes import Flavour, VehicleKind, mode_table

END: HeadlandKey = (0, "end")
START: HeadlandKey = (0, "start")
MARGIN_M = 1.0  # GateSettings.margin_m
HELD_POLLS = 500


async def until(server: HeadlandServer, ready: Any) -> None:
    """Wait for `ready()` to hold, woken by every line the server receives."""
    while not ready():
        server.activity.clear()
        await server.activity.wait()


async def test_the_rover_holds_short_of_a_taken_headland_and_goes_on_after_it(
        tmp_path: Path) -> None:
    folder = small_block()
    vmap = load_map(folder)
    assert vmap.crs is not None
    work_file = tmp_path / "rover.json"
    write_work_order(WorkOrder("rover", ((0, 0), (0, 1)), ("start", "end")), work_file)
    out = tmp_path / "out"
    polls: dict[str, int] = {}
    async with asyncio.timeout(1200), serve_headlands() as server, \
            headland_gate(f"{server.address[0]}:{server.address[1]}", "holder", 5.0) as holder:
        address = f"{server.address[0]}:{server.address[1]}"
        holder.request(END)
        await holder.sync()
        assert holder.granted(END)

        async def hold_then_release() -> None:
            await until(server, lambda: "rover" in server.core.queue(END))
            polls["at_request"] = server.lines["rover"]
            await until(server, lambda: server.lines["rover"] >= polls["at_request"]
                        + HELD_POLLS)
            assert server.core.holder(END) == "holder"  # the rover is still waiting
            holder.release(END)
            await holder.sync()

        async with asyncio.TaskGroup() as tg:
            drive = tg.create_task(asyncio.to_thread(
                run_rover, folder, out, mouth(vmap, 0, "start"),
                heading_deg=into_lane_deg(vmap, 0, "start"),
                args=("--work", str(work_file), "--headlands", address)))
            script = tg.create_task(hold_then_release())
            await asyncio.wait((drive, script), return_when=asyncio.FIRST_COMPLETED)
            if drive.done() and not script.done():
                script.cancel()
        run: Run = drive.result()
        assert not script.cancelled(), f"the rover ended before the release: {run.stderr}"
        grants = [(v, h) for _, v, h in server.core.grants]
    assert run.status == 0, run.stderr
    assert "done: 2 lane(s) driven" in run.stdout
    assert grants == [("holder", END), ("rover", START), ("rover", END)]

    metrics: dict[str, Any] = json.loads((out / "metrics.json").read_text())
    gate = metrics["rover"]["gate"]
    start_visit, end_visit = gate["visits"]
    assert start_visit["headland"] == {"parcel": 0, "side": "start"}
    assert start_visit["waited_s"] is None  # granted before it had to slow down
    assert end_visit["headland"] == {"parcel": 0, "side": "end"}
    granted_s = end_visit["granted_s"]
    assert end_visit["waited_s"] > 5.0 and end_visit["stopped_s"] > 3.0
    assert [w["headland"]["side"] for w in gate["waits"]] == ["end"]

    record = read_record(run.tlog)
    track = map_track(record, vmap.crs)
    areas = {h.key: translate(h.area, vmap.origin_xy[0], vmap.origin_xy[1]).buffer(MARGIN_M)
             for h in read_headlands(vmap)}
    inside_end = shapely.contains_xy(areas[END], track.x_m, track.y_m)
    t = track.t_s
    # never inside while not granted; inside after the grant
    assert not inside_end[t < granted_s].any()
    assert inside_end[t >= granted_s].any()
    first_in = t[np.argmax(inside_end)]
    assert first_in > granted_s
    # the stop: at rest for seconds before the grant, short of the grown headland
    speed = np.hypot(np.diff(track.x_m), np.diff(track.y_m)) / np.diff(t)
    ts = t[1:]
    rest = (speed < 0.02) & (ts > end_visit["held_from_s"]) & (ts < granted_s)
    assert rest.sum() * float(np.median(np.diff(t))) > 3.0
    gap = shapely.distance(areas[END], shapely.points(track.x_m[1:][rest],
                                                       track.y_m[1:][rest]))
    assert gap.min() > 0.0 and gap.max() < 1.0, (gap.min(), gap.max())
    # smooth: the speed over 0.2 s windows changes by less than 1 m/s^2 from braking to rest
    window = (ts >= end_visit["held_from_s"] - 1.0) & (ts <= granted_s)
    k = max(1, round(0.2 / float(np.median(np.diff(t)))))
    v = np.convolve(speed[window], np.ones(k) / k, mode="valid")
    accel = np.abs(np.diff(v[::k])) / (k * float(np.median(np.diff(t))))
    assert accel.max() < 1.0, accel.max()
    assert speed[window].max() > 0.8  # it was driving the lane when it began to brake

    # both lanes: the first to its end, the second to where it parked, each within 0.10 m
    route = json.loads((out / "route" / "route.json").read_text())
    (lane0,) = lane_errors(route, track, 1)
    assert lane0.reached_end and lane0.rms_m < 0.10, lane0
    last = next(s for s in reversed(route["segments"]) if s["kind"] == "lane")
    lx = np.asarray(route["reference"]["x_m"][last["i0"]:last["i1"] + 1])
    ly = np.asarray(route["reference"]["y_m"][last["i0"]:last["i1"] + 1])
    after = t > lane0.t1_s + 5.0
    on_lane = shapely.LineString(np.column_stack([lx, ly]))
    pts = shapely.points(track.x_m[after], track.y_m[after])
    along = shapely.line_locate_point(on_lane, pts)
    lane1 = (along > 1.0) & ~shapely.contains_xy(areas[START], track.x_m[after],
                                                 track.y_m[after])
    d = shapely.distance(on_lane, pts[lane1])
    assert len(d) > 200 and math.sqrt(float(np.mean(d ** 2))) < 0.10
    end_pt = shapely.points(track.x_m[-1], track.y_m[-1])
    assert not areas[START].contains(end_pt)  # parked out of the headland
    assert areas[START].distance(end_pt) < 1.0  # ... at the end of its lane
    assert not any(areas[h].contains(end_pt) for h in areas)
    assert footprint_clearance(vmap, track, "row").min() > 0.0
    hold = mode_table(Flavour.ARDUPILOT, VehicleKind.ROVER4WS).number("HOLD")
    assert record.modes[-1][1] == hold
