"""Canopy points: the points whose height above the DEM lies in the canopy band.

A vertically shoot-positioned vine canopy is ~0.5-2 m above the ground (docs/paper.md, §3); the
band's defaults (0.3-2.8 m) keep the whole wall and its posts, and leave out the grass below
and most of a tree's crown above. Height above the ground is the DEM's bilinear height at
each point, the normalisation of Comba et al. (2018), step (1) "precise local terrain surface
and height evaluation of each point".
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from companion.mapping.dem import Dem
from companion.mapping.progress import Progress

Chunks = Callable[[], Iterator[NDArray[np.floating]]]


@dataclass(frozen=True)
class CanopySettings:
    """The canopy band, metres above the DEM."""

    min_height_m: float = 0.3
    max_height_m: float = 2.8

    def __post_init__(self) -> None:
        if not (math.isfinite(self.min_height_m) and math.isfinite(self.max_height_m)
                and 0.0 <= self.min_height_m < self.max_height_m):
            raise ValueError("CanopySettings: need 0 <= min_height_m < max_height_m, got "
                             f"{self.min_height_m!r}, {self.max_height_m!r}")


@dataclass(frozen=True, eq=False)
class CanopyPoints:
    """Origin-relative xyz (float32) of the canopy points and their heights above the DEM;
    `counts`: how many of all points were below, in and above the band."""

    xyz: NDArray[np.float32]
    height_m: NDArray[np.float32]
    counts: dict[str, int]

    @property
    def n_points(self) -> int:
        return int(self.xyz.shape[0])


def extract_canopy(chunks: Chunks, dem: Dem, settings: CanopySettings | None = None,
                   n_points: int | None = None, progress: bool = False) -> CanopyPoints:
    """Select the canopy band from every chunk of the cloud (one pass)."""
    s = settings if settings is not None else CanopySettings()
    parts: list[NDArray[np.float32]] = []
    heights: list[NDArray[np.float32]] = []
    below = above = 0
    with Progress(n_points or 1, "canopy", enabled=progress) as bar:
        for chunk in chunks():
            h = (chunk[:, 2] - dem.height_at(chunk[:, 0], chunk[:, 1])).astype(np.float32)
            keep = (h >= s.min_height_m) & (h <= s.max_height_m)
            below += int((h < s.min_height_m).sum())
            above += int((h > s.max_height_m).sum())
            parts.append(np.ascontiguousarray(chunk[keep], np.float32))
            heights.append(h[keep])
            bar.advance(len(chunk))
    xyz = np.concatenate(parts) if parts else np.empty((0, 3), np.float32)
    height = np.concatenate(heights) if heights else np.empty(0, np.float32)
    counts = {"below_band": below, "canopy_band": len(height), "above_band": above}
    return CanopyPoints(xyz, height, counts)
