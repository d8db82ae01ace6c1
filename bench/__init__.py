"""Benchmarks (not tests): each module prints figures and exposes run(quick) -> dict.

The dict maps a benchmark name to {"median", "p99" (where it applies), "unit", "baseline_median"}.
`hexa-offboard bench` runs them all side by side.
"""
