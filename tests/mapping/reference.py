"""Slow, obvious reference implementations that the fast kernels are held to."""

from __future__ import annotations

import math

import numpy as np
from scipy.special import ndtr

from reefmap.mapping.fusion import weighted_quantile


def reference_add(layers: dict, cell_scan, rows, cols, heights, variances, scan_id, stamp_s, cfg) -> None:
    """The measurement update rules of DESIGN §6, one point at a time, in plain Python."""
    min_hvar = cfg.resolved_min_horizontal_variance_m2
    for r, c, z, var_in in zip(rows, cols, heights, variances, strict=True):
        var_z = max(var_in, cfg.min_variance_m2)
        if var_z > cfg.max_variance_m2:
            continue
        h, var_h = layers["elevation"][r, c], layers["variance"][r, c]
        writes = True
        support = layers["support"][r, c]
        if math.isnan(h) or math.isnan(var_h):
            new_h, new_var, new_support = z, var_z, 1.0
        elif abs(z - h) / math.sqrt(var_h) > cfg.mahalanobis_threshold:
            if cell_scan[r, c] == scan_id:
                if z < h:
                    continue
                new_h, new_var, new_support = z, var_z, 1.0
            elif support < cfg.min_support_scans:
                new_h, new_var, new_support = z, var_z, 1.0
            else:
                writes = False
                new_var = var_h + cfg.multi_height_noise_m2
                if new_var > cfg.max_variance_m2:
                    for name in (
                        "elevation",
                        "variance",
                        "horizontal_variance_x",
                        "horizontal_variance_y",
                        "horizontal_variance_xy",
                        "support",
                    ):
                        layers[name][r, c] = np.nan
                else:
                    layers["variance"][r, c] = new_var
        else:
            new_h = (var_h * z + var_z * h) / (var_h + var_z)
            new_var = max(var_h * var_z / (var_h + var_z), cfg.min_variance_m2)
            new_support = support + (cell_scan[r, c] != scan_id)
        if writes:
            layers["support"][r, c] = new_support
            layers["elevation"][r, c] = new_h
            layers["variance"][r, c] = new_var
            layers["horizontal_variance_x"][r, c] = min_hvar
            layers["horizontal_variance_y"][r, c] = min_hvar
            layers["horizontal_variance_xy"][r, c] = 0.0
            layers["time"][r, c] = stamp_s
            cell_scan[r, c] = scan_id


def reference_fuse(elevation, variance, hvar_x, hvar_y, hvar_xy, resolution_m, cfg):
    """Fusion of DESIGN §6 cell by cell: eigen-decomposition, ellipse membership, Gaussian cell mass, sorted
    weighted quantiles."""
    rows, cols = elevation.shape
    out = [np.full((rows, cols), np.nan) for _ in range(3)]
    half = resolution_m / 2
    for i in range(rows):
        for j in range(cols):
            if not (np.isfinite(elevation[i, j]) and np.isfinite(variance[i, j])):
                continue
            cov = np.array([[hvar_x[i, j], hvar_xy[i, j]], [hvar_xy[i, j], hvar_y[i, j]]])
            eigval, eigvec = np.linalg.eigh(cov)
            l_minor, l_major = np.maximum(eigval, 1e-24)
            major = eigvec[:, 1]
            minor = np.array([-major[1], major[0]])
            s1, s2 = math.sqrt(l_major), math.sqrt(l_minor)
            a1 = cfg.fusion_ellipse_factor * s1 + half
            a2 = cfg.fusion_ellipse_factor * s2 + half
            reach = math.ceil(max(a1, a2) / resolution_m) + 1
            heights, lows, highs, weights = [], [], [], []
            for ii in range(max(0, i - reach), min(rows, i + reach + 1)):
                for jj in range(max(0, j - reach), min(cols, j + reach + 1)):
                    if not (np.isfinite(elevation[ii, jj]) and np.isfinite(variance[ii, jj])):
                        continue
                    # rows grow toward -x, columns toward -y
                    offset = np.array([-(ii - i) * resolution_m, -(jj - j) * resolution_m])
                    u, v = abs(offset @ major), abs(offset @ minor)
                    if (u / a1) ** 2 + (v / a2) ** 2 > 1.0:
                        continue
                    mass_u = ndtr((u + half) / s1) - ndtr((u - half) / s1)
                    mass_v = ndtr((v + half) / s2) - ndtr((v - half) / s2)
                    sigma = math.sqrt(variance[ii, jj])
                    heights.append(elevation[ii, jj])
                    lows.append(elevation[ii, jj] - cfg.fusion_bound_sigmas * sigma)
                    highs.append(elevation[ii, jj] + cfg.fusion_bound_sigmas * sigma)
                    weights.append(max(mass_u * mass_v, cfg.fusion_min_weight))
            weights = np.array(weights)
            mean = float(np.sum(weights * np.array(heights)) / np.sum(weights))
            out[0][i, j] = mean
            out[1][i, j] = min(weighted_quantile(lows, weights, cfg.fusion_lower_quantile), mean)
            out[2][i, j] = max(weighted_quantile(highs, weights, cfg.fusion_upper_quantile), mean)
    return out
