"""The campaign's pictures from its table: constraint satisfaction against the wind, controller
against controller (TRMPC against plain MPC) on the scenarios both flew, and the model
mismatch — each drawn when its axis varies in the campaign, whatever pairs it holds."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from companion.campaign.plots import draw, paired
from companion.campaign.results import build_table
from companion.campaign.spec import Bounds, Scenario, iter_keys

PNG = b"\x89PNG\r\n\x1a\n"
PARCEL_F = Path(__file__).resolve().parent / "fixtures" / "parcels" / "parcel_f.geojson"


def table_rows(scenarios: list[Scenario], xtrack_m: list[float]) -> list[dict[str, Any]]:
    """The table's rows of these scenarios, each done with the given cross-track RMS."""
    results = [{"key": key, "inputs": s.inputs(), "outcome": "done", "reason": "done",
                "metrics": {"cross_track_rms_m": x, "crashed": False}}
               for (key, s), x in zip(iter_keys(scenarios), xtrack_m, strict=True)]
    return list(build_table(scenarios, results, Bounds()).to_pylist())


def survey(controller: str, wind_m_s: float, scale: float = 1.0) -> Scenario:
    return Scenario("plane", controller, parcel=str(PARCEL_F), height_m=150.0,
                    wind_m_s=wind_m_s, mass_scale=scale, aero_scale=scale)


def test_trmpc_against_mpc_pairs_the_scenarios_both_flew(tmp_path: Path) -> None:
    scenarios = [survey(c, w, m) for c in ("trmpc", "mpc") for w in (0.0, 3.0)
                 for m in (0.9, 1.1)]
    scenarios.append(survey("trmpc", 5.0))  # flown by one controller only: not paired
    rows = table_rows(scenarios, [1.0, 2.0, 3.0, 4.0, 1.5, 2.5, 6.0, 8.0, 1.0])
    pairs = paired(rows)
    assert list(pairs) == [("mpc", "trmpc")]
    both = pairs[("mpc", "trmpc")]
    assert len(both) == 4
    for mpc, trmpc in both:
        assert (mpc["controller"], trmpc["controller"]) == ("mpc", "trmpc")
        assert (mpc["wind_m_s"], mpc["mass_scale"]) == (trmpc["wind_m_s"],
                                                         trmpc["mass_scale"])
    # worst = metric / bound (cross_track_rms_m 5 m): the 3 m/s, 1.1 pair
    assert (both[3][0]["worst_usage"], both[3][1]["worst_usage"]) == (8.0 / 5.0, 4.0 / 5.0)
    assert draw(rows, tmp_path) == ["constraints_vs_wind.png", "controllers.png",
                                    "mismatch.png"]
    for name in ("constraints_vs_wind.png", "controllers.png", "mismatch.png"):
        assert (tmp_path / name).read_bytes()[:8] == PNG


def test_a_picture_whose_axis_does_not_vary_is_not_drawn(tmp_path: Path) -> None:
    # one controller, one plant, the wind varying: constraint satisfaction only
    rows = table_rows([survey("trmpc", 0.0), survey("trmpc", 2.0)], [1.0, 2.0])
    assert draw(rows, tmp_path / "a") == ["constraints_vs_wind.png"]
    assert sorted(p.name for p in (tmp_path / "a").iterdir()) == ["constraints_vs_wind.png"]
    # two controllers but no scenario flown by both: nothing to compare
    rows = table_rows([survey("trmpc", 0.0), survey("mpc", 2.0)], [1.0, 2.0])
    assert paired(rows) == {("mpc", "trmpc"): []}
    assert draw(rows, tmp_path / "b") == ["constraints_vs_wind.png"]
    # nothing varies: no picture
    assert draw(table_rows([survey("trmpc", 0.0)], [1.0]), tmp_path / "c") == []
