"""Benchmarks (docs/architecture.md §9): medians over repeated runs with peers timed in the same process."""
