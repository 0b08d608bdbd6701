"""Closed-loop experiments: references, the runner, metrics, the reproduce pipeline and benchmarks."""
