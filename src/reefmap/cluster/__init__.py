"""Work past one machine: independent tasks (dataset chunks, dives, experiment seeds) run on a Ray cluster
(`--ray ADDRESS`, docs/scale.md). An adapter like `reefmap.io`: the core never imports Ray, and the local
processes stay every command's default."""

from reefmap.cluster.ray_tasks import RAY_EXTRA_HINT, ray_session, run_tasks

__all__ = ["RAY_EXTRA_HINT", "ray_session", "run_tasks"]
