"""`companion demo`: the paper's cooperative mission (survey, map, field work) against the SITL,
one process per SITL and per companion (`companion.demo.cli`; docs/demo.md)."""
