"""The campaign's pictures, from its table (PNG, matplotlib's Agg backend).

- `constraints_vs_wind.png`: the share of scenarios that kept every bound, and the worst
  metric/bound ratio (1 = on a bound), against the wind (the steady wind, or the turbulence
  when only that varies), one line per controller;
- `controllers.png`: controller against controller (TRMPC against plain MPC) on the same
  scenarios (every input the same but the controller): the worst ratio of one against the
  other's;
- `mismatch.png`: the worst ratio against SIM_MASS_SCALE and SIM_AERO_SCALE, per controller.

A picture whose axis does not vary in the campaign is not drawn (`draw` says which were).
"""

from __future__ import annotations

import itertools
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from companion.campaign.spec import SCENARIO_KEYS
from mission_io.atomic import write_bytes_atomic

#: ratios drawn above this are drawn at it (a bound of 0 missed is an infinite ratio)
CLIP_USAGE = 3.0


def _figure() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.figure import Figure

    return Figure


def _save(fig: Any, path: Path) -> None:
    import io

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    write_bytes_atomic(path, buf.getvalue())


def _usage(rows: Sequence[dict[str, Any]]) -> np.ndarray:
    values = [r["worst_usage"] for r in rows]
    return np.array([np.nan if v is None else min(float(v), CLIP_USAGE) for v in values])


def _varies(rows: Sequence[dict[str, Any]], key: str) -> bool:
    return len({r[key] for r in rows}) > 1


def constraints_vs_wind(rows: Sequence[dict[str, Any]], path: Path) -> bool:
    axis = ("wind_m_s" if _varies(rows, "wind_m_s") else
            "turbulence_m_s" if _varies(rows, "turbulence_m_s") else None)
    if axis is None:
        return False
    figure = _figure()
    fig = figure(figsize=(9, 4))
    share, worst = fig.subplots(1, 2)
    for controller in sorted({r["controller"] for r in rows}):
        mine = [r for r in rows if r["controller"] == controller]
        xs = sorted({r[axis] for r in mine})
        passed = [np.mean([bool(r["passed"]) for r in mine if r[axis] == x]) for x in xs]
        share.plot(xs, passed, marker="o", label=controller)
        u = _usage(mine)
        x = np.array([r[axis] for r in mine], dtype=float)
        worst.scatter(x, u, s=14, alpha=0.6, label=controller)
        med = [np.nanmedian(u[x == v]) if np.any(np.isfinite(u[x == v])) else np.nan
               for v in xs]
        worst.plot(xs, med, alpha=0.8)
    what = "steady wind, m/s" if axis == "wind_m_s" else "turbulence sigma, m/s"
    share.set(xlabel=what, ylabel="scenarios within every bound", ylim=(-0.05, 1.05),
              title="constraint satisfaction")
    worst.axhline(1.0, color="red", lw=1, ls="--")
    worst.set_ylim(bottom=0.0)
    worst.set(xlabel=what, ylabel=f"worst metric / bound (clipped at {CLIP_USAGE:g})",
              title="worst bound use (1 = on the bound)")
    share.legend(title="controller")
    fig.tight_layout()
    _save(fig, path)
    return True


def paired(rows: Sequence[dict[str, Any]]
           ) -> dict[tuple[str, str], list[tuple[dict[str, Any], dict[str, Any]]]]:
    """For each two controllers (in name order), the rows of the scenarios they both flew
    with every other input the same, as (first's row, second's row)."""
    names = sorted({r["controller"] for r in rows})
    others = [k for k in SCENARIO_KEYS if k != "controller"]
    by_inputs: dict[tuple[Any, ...], dict[str, dict[str, Any]]] = {}
    for r in rows:
        by_inputs.setdefault(tuple(r[k] for k in others), {})[r["controller"]] = r
    return {(a, b): [(g[a], g[b]) for g in by_inputs.values() if a in g and b in g]
            for a, b in itertools.combinations(names, 2)}


def controllers(rows: Sequence[dict[str, Any]], path: Path) -> bool:
    pairs = {k: v for k, v in paired(rows).items() if v}
    if not pairs:
        return False
    figure = _figure()
    fig = figure(figsize=(4.5 * len(pairs), 4.5))
    axes = np.atleast_1d(fig.subplots(1, len(pairs)))
    for ax, ((a, b), both) in zip(axes, pairs.items(), strict=True):
        ua = _usage([p[0] for p in both])
        ub = _usage([p[1] for p in both])
        ax.scatter(ua, ub, s=16, alpha=0.7)
        ax.plot([0, CLIP_USAGE], [0, CLIP_USAGE], color="grey", lw=1)
        ax.axvline(1.0, color="red", lw=1, ls="--")
        ax.axhline(1.0, color="red", lw=1, ls="--")
        ax.set(xlabel=f"{a}: worst metric / bound", ylabel=f"{b}: worst metric / bound",
               title=f"{a} vs {b} ({len(both)} paired scenarios)")
    fig.tight_layout()
    _save(fig, path)
    return True


def mismatch(rows: Sequence[dict[str, Any]], path: Path) -> bool:
    keys = [k for k in ("mass_scale", "aero_scale") if _varies(rows, k)]
    if not keys:
        return False
    figure = _figure()
    fig = figure(figsize=(4.5 * len(keys), 4))
    axes = np.atleast_1d(fig.subplots(1, len(keys)))
    for ax, key in zip(axes, keys, strict=True):
        for controller in sorted({r["controller"] for r in rows}):
            mine = [r for r in rows if r["controller"] == controller]
            x = np.array([r[key] for r in mine], dtype=float)
            u = _usage(mine)
            ax.scatter(x, u, s=14, alpha=0.6, label=controller)
            xs = sorted(set(x.tolist()))
            med = [np.nanmedian(u[x == v]) if np.any(np.isfinite(u[x == v])) else np.nan
                   for v in xs]
            ax.plot(xs, med, alpha=0.8)
        ax.axhline(1.0, color="red", lw=1, ls="--")
        what = "SIM_MASS_SCALE" if key == "mass_scale" else "SIM_AERO_SCALE"
        ax.set(xlabel=f"{what} (plant / model)", ylabel="worst metric / bound",
               title=f"model mismatch: {what}")
        ax.legend(title="controller")
    fig.tight_layout()
    _save(fig, path)
    return True


def draw(rows: Sequence[dict[str, Any]], folder: str | os.PathLike[str]) -> list[str]:
    """Every picture that applies to these rows, into `folder`; the names drawn."""
    out = Path(folder)
    out.mkdir(parents=True, exist_ok=True)
    drawn = []
    for name, fn in (("constraints_vs_wind.png", constraints_vs_wind),
                     ("controllers.png", controllers), ("mismatch.png", mismatch)):
        if fn(rows, out / name):
            drawn.append(name)
    return drawn


__all__ = ["CLIP_USAGE", "draw", "paired"]
