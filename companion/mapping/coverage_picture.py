"""coverage.png: photos per ground cell, the min-views line, the photo positions and the kept
points' outline (matplotlib, Agg)."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from companion.mapping.geo import WGS84, transformer

if TYPE_CHECKING:
    from companion.mapping.survey_map import SurveyFilter


def draw_coverage(result: SurveyFilter, path: str | Path) -> Path:
    grid = result.grid
    r = result.report
    ny, nx = grid.views.shape
    extent = (grid.x0, grid.x0 + nx * grid.cell_m, grid.y0, grid.y0 + ny * grid.cell_m)
    fig, ax = plt.subplots(figsize=(8, 5.5), dpi=110)
    try:
        top = max(int(grid.views.max()), r.min_views)
        image = ax.imshow(grid.views, origin="lower", extent=extent, cmap="viridis",
                          vmin=0, vmax=top, interpolation="nearest")
        fig.colorbar(image, ax=ax, label="photos that saw the cell")
        if grid.views.max() >= r.min_views > 0:
            ax.contour(grid.views, levels=[r.min_views - 0.5], origin="lower", extent=extent,
                       colors="red", linewidths=1.2)
        if result.footprints.photos:
            lon = np.array([p.lon_deg for p in result.footprints.photos])
            lat = np.array([p.lat_deg for p in result.footprints.photos])
            x, y = transformer(WGS84, grid.crs).transform(lon, lat)
            ax.plot(x, y, "w.", markersize=4, label="photo (camera position)")
            ax.legend(loc="upper right", fontsize=8)
        ax.set_xlim(extent[0], extent[1])
        ax.set_ylim(extent[2], extent[3])
        ax.set_aspect("equal")
        ax.set_xlabel("easting, m")
        ax.set_ylabel("northing, m")
        ax.ticklabel_format(useOffset=False, style="plain")
        ax.set_title(f"{r.photos_used} photos; red line: {r.min_views} views; "
                     f"{100 * r.seen_fraction:.1f} % of the cloud's cells kept", fontsize=10)
        fig.tight_layout()
        out = Path(path)
        fig.savefig(str(out), format="png")
    finally:
        plt.close(fig)
    return out
