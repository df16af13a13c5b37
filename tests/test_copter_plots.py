"""The pictures of a quadrotor flight (`companion.jobs.copter_plots`, like the paper's Figs
20-21), from a closed loop on the companion's own model over a map folder's plan: each is a
PNG of the size drawn."""

from __future__ import annotations

import io

import numpy as np
from copter_flight_support import plan_from_first_lane
from matplotlib import image
from planning_maps import map_dir

from companion.control import CopterController, QuadrotorParams, QuadrotorPlant, design_copter
from companion.control.copter_loop import fly_copter
from companion.jobs import copter_plots


def test_the_four_pictures_of_a_flight() -> None:
    plan = plan_from_first_lane(map_dir("angle_37"), 2, 3.4)
    design = design_copter()
    tr = plan.reference.trajectory
    x0 = np.zeros(12)
    x0[:3] = tr.position_ned_m[0]
    track = fly_copter(CopterController(design, tr), QuadrotorPlant(QuadrotorParams()), x0,
                       tr.samples)
    k = track.reference_index
    pictures = {
        "track": copter_plots.track_png(plan, track.states, k),
        "track_3d": copter_plots.track_3d_png(plan, track.states),
        "states": copter_plots.states_png(plan, track.times_s, track.states, k),
        "inputs": copter_plots.inputs_png(plan, design, track.times_s, track.inputs, k),
    }
    sizes = {"track": (660, 1430), "track_3d": (770, 1210), "states": (1430, 1210),
             "inputs": (1100, 1210)}
    for name, data in pictures.items():
        assert data[:8] == b"\x89PNG\r\n\x1a\n"
        pixels = image.imread(io.BytesIO(data))
        assert pixels.shape[:2] == sizes[name], name
        assert np.std(pixels[..., :3]) > 0.05, name  # something is drawn
