"""Range from the camera's own motion: a plane sweep of one frame against earlier frames of the stream
(`plane_sweep`), which the pipeline's motion sensor turns into measurements."""

from reefmap.ranging.motion.plane_sweep import MotionStereoConfig, SweepResult, plane_sweep, sweep_blocks

__all__ = ["MotionStereoConfig", "SweepResult", "plane_sweep", "sweep_blocks"]
