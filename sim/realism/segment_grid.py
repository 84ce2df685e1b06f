"""Uniform grids over the realism metric's segments and the nearest-segment search on them.

The grid is `sim.geometry.build_grid`'s CSR table (segments in every cell their bounding
box touches); the search reads it ring by ring around the query with the official distance
measures of the road-edge and the lane features.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import njit

from sim.geometry import build_grid


class SegmentGrid(NamedTuple):
    """A uniform grid over segments: CSR `cell_start` [nx*ny + 1], `cell_items` of segment
    indices; origin (m), cell size (m) and cell counts."""

    cell_start: np.ndarray
    cell_items: np.ndarray
    origin_x: float
    origin_y: float
    cell_m: float
    nx: int
    ny: int


def segment_grid(seg_xy: np.ndarray, target_cells: int = 4096) -> SegmentGrid:
    """The grid over segments [K, 4] (x0, y0, x1, y1) with about `target_cells` cells."""
    lo = np.minimum(seg_xy[:, :2], seg_xy[:, 2:]).min(axis=0) - 1.0
    hi = np.maximum(seg_xy[:, :2], seg_xy[:, 2:]).max(axis=0) + 1.0
    width, height = hi - lo
    cell = max(4.0, float(np.sqrt(width * height / target_cells)))
    nx, ny = int(np.ceil(width / cell)), int(np.ceil(height / cell))
    start, items = build_grid(seg_xy, float(lo[0]), float(lo[1]), cell, nx, ny, False)
    return SegmentGrid(start, items, float(lo[0]), float(lo[1]), cell, nx, ny)


@njit(cache=True, error_model="numpy")
def edge_terms(px, py, pz, start, end, k, z_stretch):
    """(3D stretched distance, 2D distance, relative position t, side sign) of point to seg k."""
    sx, sy, sz = px - start[k, 0], py - start[k, 1], pz - start[k, 2]
    dx, dy, dz = end[k, 0] - start[k, 0], end[k, 1] - start[k, 1], end[k, 2] - start[k, 2]
    denom = dx * dx + dy * dy
    t = (sx * dx + sy * dy) / denom if denom != 0.0 else 0.0
    tc = min(max(t, 0.0), 1.0)
    ox, oy, oz = sx - dx * tc, sy - dy * tc, (sz - dz * tc) * z_stretch
    cross = sx * dy - sy * dx
    side = 1.0 if cross > 0 else (-1.0 if cross < 0 else 0.0)
    return math.sqrt(ox * ox + oy * oy + oz * oz), math.sqrt(ox * ox + oy * oy), t, side


@njit(cache=True, error_model="numpy")
def lane_distance(px, py, start, end, k):
    """The official nearest-lane measure: |p - s + t (e - s)| with t the clipped projection.

    (The official code adds the projection instead of subtracting it; kept for equal results.)
    """
    sx, sy = px - start[k, 0], py - start[k, 1]
    dx, dy = end[k, 0] - start[k, 0], end[k, 1] - start[k, 1]
    denom = dx * dx + dy * dy
    t = (sx * dx + sy * dy) / denom if denom != 0.0 else 0.0
    tc = min(max(t, 0.0), 1.0)
    ox, oy = sx + dx * tc, sy + dy * tc
    return math.sqrt(ox * ox + oy * oy)


@njit(cache=True)
def in_grid(qx, qy, origin_x, origin_y, cell_m, nx, ny):
    return (qx >= origin_x and qx < origin_x + nx * cell_m
            and qy >= origin_y and qy < origin_y + ny * cell_m)


@njit(cache=True)
def ring_candidates(qx, qy, origin_x, origin_y, cell_m, nx, ny, r, cells):
    """Fill `cells` with the grid cells at Chebyshev ring r around the query; return count."""
    cx = int(math.floor((qx - origin_x) / cell_m))
    cy = int(math.floor((qy - origin_y) / cell_m))
    n = 0
    for iy in range(max(cy - r, 0), min(cy + r, ny - 1) + 1):
        on_edge_row = iy == cy - r or iy == cy + r
        step = 1 if on_edge_row else 2 * r
        ix = cx - r
        while ix <= cx + r:
            if 0 <= ix < nx:
                cells[n] = iy * nx + ix
                n += 1
            if step == 0:
                break
            ix += step
    return n


EDGE_MEASURE, LANE_MEASURE = 0, 1


@njit(cache=True, error_model="numpy")
def _measure(qx, qy, qz, start, end, k, z_stretch, measure):
    if measure == EDGE_MEASURE:
        return edge_terms(qx, qy, qz, start, end, k, z_stretch)[0]
    return lane_distance(qx, qy, start, end, k)


@njit(cache=True, error_model="numpy")
def nearest_segment(qx, qy, qz, start, end, grid, z_stretch, measure, cells):
    """Index of the segment nearest to the query by `measure` (EDGE_MEASURE: stretched 3D
    distance of `edge_terms`; LANE_MEASURE: `lane_distance`), lowest index on ties.

    Searches the grid ring by ring (`cells` is scratch of 8 (max(nx, ny) + 1) cells) and stops
    once no farther ring can hold a nearer segment; a query outside the grid checks every one.
    """
    cell_start, cell_items, origin_x, origin_y, cell_m, nx, ny = grid
    inside = in_grid(qx, qy, origin_x, origin_y, cell_m, nx, ny)
    best, best_k = np.inf, -1
    if not inside:
        for k in range(start.shape[0]):
            d = _measure(qx, qy, qz, start, end, k, z_stretch, measure)
            if d < best:
                best, best_k = d, k
        return best_k
    for r in range(max(nx, ny) + 1):
        # Every segment in ring r is at least (r - 1) cells away in the plane.
        if r >= 1 and (r - 1) * cell_m > best:
            break
        n = ring_candidates(qx, qy, origin_x, origin_y, cell_m, nx, ny, r, cells)
        for c in range(n):
            for m in range(cell_start[cells[c]], cell_start[cells[c] + 1]):
                k = cell_items[m]
                d = _measure(qx, qy, qz, start, end, k, z_stretch, measure)
                if d < best or (d == best and k < best_k):
                    best, best_k = d, k
    return best_k
