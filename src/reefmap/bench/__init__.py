"""Benchmarks (DESIGN §9): medians over repeated runs with peers timed in the same process."""
