"""Coarse range estimation: range bins and moments (the network arrives in a later step)."""

from reefmap.ranging.bins import CLASS_NAMES, RangeBins, labels_from_range, range_moments

__all__ = ["CLASS_NAMES", "RangeBins", "labels_from_range", "range_moments"]
