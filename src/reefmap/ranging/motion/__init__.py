"""Range from the camera's own motion: a plane sweep of one frame against earlier frames of the stream
(`plane_sweep`), a range posterior per block from the sweep's score curves and the network's classes
(`posterior`), and the evidence carried from frame to frame (`carry`); the pipeline's sensors turn them into
measurements."""

from reefmap.ranging.motion.carry import carry_evidence
from reefmap.ranging.motion.plane_sweep import MotionStereoConfig, SweepResult, plane_sweep, sweep_blocks, sweep_scores
from reefmap.ranging.motion.posterior import RangePosterior, RangePosteriorConfig, range_posterior

__all__ = [
    "MotionStereoConfig",
    "RangePosterior",
    "RangePosteriorConfig",
    "SweepResult",
    "carry_evidence",
    "plane_sweep",
    "range_posterior",
    "sweep_blocks",
    "sweep_scores",
]
