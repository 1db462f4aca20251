"""The wiping loop on the board: a rounded rectangle in the board plane (y, z), its points and its cells."""

from __future__ import annotations

import numpy as np


def loop_outline(center, half, corner: float, step: float = 0.001) -> np.ndarray:
    """(k, 2) closed loop (y, z) [m]: a rectangle of half-sizes ``half`` with rounded corners of radius
    ``corner``, counter-clockwise in (y, z) from the middle of the +y side, a point every ``step`` of arc."""
    a, b = half[0] - corner, half[1] - corner
    pts = []
    for k, (cy, cz) in enumerate(((a, b), (-a, b), (-a, -b), (a, -b))):
        phi = np.linspace(k * np.pi / 2, (k + 1) * np.pi / 2, 30)
        pts.append(np.c_[cy + corner * np.cos(phi), cz + corner * np.sin(phi)])
    poly = np.vstack([[[a + corner, 0.0]]] + pts + [[[a + corner, 0.0]]])
    seg = np.linalg.norm(np.diff(poly, axis=0), axis=1)
    arc = np.r_[0.0, np.cumsum(seg)]
    u = np.arange(0.0, arc[-1], step)
    out = np.c_[np.interp(u, arc, poly[:, 0]), np.interp(u, arc, poly[:, 1])]
    return out + np.asarray(center, dtype=float)


def loop_points(center, half, corner: float, start_deg: float, direction: int, loops: float,
                step: float = 0.001) -> np.ndarray:
    """(k, 2) points (y, z) [m] along the loop from the point at angle ``start_deg`` about the centre,
    for ``loops`` turns in ``direction`` (+1: angle increasing)."""
    ring = loop_outline(center, half, corner, step)
    if direction < 0:
        ring = ring[::-1]
    ang = np.degrees(np.arctan2(ring[:, 1] - center[1], ring[:, 0] - center[0]))
    i0 = int(np.argmin(np.abs((ang - start_deg + 180.0) % 360.0 - 180.0)))
    ring = np.roll(ring, -i0, axis=0)
    n = int(round(len(ring) * loops))
    return ring[np.arange(n + 1) % len(ring)]


def loop_cells(center, half, corner: float, origin, cell: float, shape) -> list[list[int]]:
    """Cells [i_y, j_z] whose centre lies within half a cell of the loop: the area the person wants clean."""
    pts = loop_outline(center, half, corner, 0.002)
    out = []
    for i in range(shape[0]):
        for j in range(shape[1]):
            c = np.array([origin[0] + (i + 0.5) * cell, origin[1] + (j + 0.5) * cell])
            if np.min(np.linalg.norm(pts - c, axis=1)) <= 0.5 * cell:
                out.append([i, j])
    return out
