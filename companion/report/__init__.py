"""A run's results: `metrics.json` (phases, metrics, bounds, pass/fail) and a self-contained
offline `report.html` of them."""
