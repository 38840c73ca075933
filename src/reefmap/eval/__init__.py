"""Scoring maps against truth."""

from reefmap.eval.map_scores import MapScores, score_map

__all__ = ["MapScores", "score_map"]
