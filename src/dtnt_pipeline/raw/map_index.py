"""Spatial index over map polylines: which polylines cross a square window around a point."""

from __future__ import annotations

import numpy as np
import shapely

from dtnt_pipeline.raw.scenario import MapPolylines, PolylineKind

BOUNDARY_KINDS = (PolylineKind.LANE_BOUNDARY_LEFT, PolylineKind.LANE_BOUNDARY_RIGHT)


class MapIndex:
    """An STR-tree over the polylines of one map (built once; whole-city maps are cached per worker)."""

    def __init__(self, polylines: MapPolylines) -> None:
        self.polylines = polylines
        lengths = np.diff(polylines.offsets)
        self._indexed = np.flatnonzero(lengths >= 2)
        point_owner = np.repeat(np.arange(polylines.num_polylines), lengths)
        keep_points = np.isin(point_owner, self._indexed)
        _, inverse = np.unique(point_owner[keep_points], return_inverse=True)
        geoms = shapely.linestrings(polylines.points_m[keep_points], indices=inverse)
        self._tree = shapely.STRtree(geoms)
        kinds = polylines.kinds
        self._is_boundary = np.isin(kinds, np.array(BOUNDARY_KINDS, dtype=kinds.dtype))

    def window(self, center_xy_m: np.ndarray, half_width_m: float) -> np.ndarray:
        """Sorted indices of polylines crossing the axis-aligned square of half-width `half_width_m`.

        This is argoverse-api's "Manhattan" lane query (|dx| <= r and |dy| <= r), exact on the polyline
        segments. Lane boundaries follow their centerline: kept exactly when their parent lane is kept.
        """
        cx, cy = float(center_xy_m[0]), float(center_xy_m[1])
        box = shapely.box(cx - half_width_m, cy - half_width_m, cx + half_width_m, cy + half_width_m)
        hits = self._indexed[self._tree.query(box, predicate="intersects")]
        hits = hits[~self._is_boundary[hits]]
        parents = self.polylines.parent
        children = np.flatnonzero(self._is_boundary & np.isin(parents, hits))
        return np.unique(np.concatenate([hits, children]))
