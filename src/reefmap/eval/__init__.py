"""Scoring maps against truth: the truth on the map's grid, the scores of a map (docs/architecture.md §8), and
the paper's simulation experiments (every mapping variant of a scenario, scored)."""

from reefmap.eval.map_scores import MapScores, experiment_scores, score_map
from reefmap.eval.truth import TruthGrid, anchor_world_from_map, truth_on_grid

__all__ = ["MapScores", "TruthGrid", "anchor_world_from_map", "experiment_scores", "score_map", "truth_on_grid"]
