"""Geodesic distances through a maze's free space, and the numbers that say whether a representation's
distances bend around the walls: the geodesic score and its gain over raw x, y (issue 25), the leakage and
the wall ratio (issue 13).

**Free space.** A point agent; the free space is the union of the layout's free cells, walls are the
other cells (D4RL frame, 4-unit cells, the start cell's centre at (0, 0)). A point is free where
:meth:`Layout.is_free` says so. A straight segment is *visible* (stays in free space) unless it meets
the open interior of a wall: it may touch walls and run along their faces (a shortest path hugs the
corners), but not slip along the seam between two adjacent wall cells (each wall box is widened by
1e-6 towards its wall neighbours) nor through a point where two walls touch diagonally (a zero-width
gap, blocked by a 1e-6 box; medium has two such points). Only interior walls are tested: the outer ring
bounds a rectangle, and a segment between two points inside it stays inside.

**Shortest paths, exactly.** In a polygonal domain a shortest path is a polyline that bends only at
reflex corners of the free space (corners with one wall cell among the four around them: 2 in the
U-maze, 17 in medium, 26 in large). :class:`Geodesic` builds the visibility graph of those corners once
and runs ``scipy.sparse.csgraph.dijkstra`` on it (all pairs); the distance from ``a`` to ``b`` is then
``|a - b|`` where ``a`` sees ``b``, else ``min |a - u| + D(u, v) + |v - b|`` over corners ``u`` seen
from ``a`` and ``v`` seen from ``b`` — exact (to float rounding) for any points, on or off a grid.
On the U-maze (0,0) -> (0,8) goes round the block's corners (6,2) and (6,6):
``2 sqrt(40) + 4 = 16.649``; (0,0) -> (8,0) is 8; the ratio 2.081.

**Why not the 8-connected grid alone.** :meth:`Geodesic.grid_field` is the textbook alternative,
Dijkstra on the 8-connected grid of bin centres with ``sqrt(2)`` diagonals. Its error does *not* shrink
with the resolution: a grid path can only head in 8 directions, so a straight run at angle ``theta`` to
the axes costs ``cos theta + (sqrt 2 - 1) sin theta`` times its length, up to +8.2% at 22.5 degrees.
Measured on the U-maze from (0,0) to the
bin centre nearest (0,8), grid against exact: 18.72 / 16.81 (+11%) at resolution 0.5, 18.19 / 16.73
(+8.7%) at 0.25, 17.87 / 16.68 (+7.1%) at 0.1 (the octile error, plus the detour of bin centres round
each corner and the step to the nearest bin; tests/test_geodesic.py pins these bounds);
hence the visibility-graph correction above
is the default and the grid only its check.

**Scores.** A representation enters as ``distance(ref_states (K, D), states (M, D)) -> (K, M)``: any
distance between full states (e.g. ``||f(a) - f(b)||`` for an encoder ``f``). The x, y grid points get
their other dimensions from the dataset state nearest in x, y (:class:`NearestStates`), so the
representation sees states the dataset makes plausible there; :func:`representation_metrics` averages
each distance over the ``NEIGHBOURS`` (8) nearest states, since on the point maze one state's velocity
alone moved the wall ratio of a temporal distance from 1.4 (zero velocity, its heatmap) to 1.0.

* geodesic score: the Spearman rank correlation, over the free bin centres of a grid (0.5 units by
  default), between the representation distance and the geodesic distance from each reference position
  ((0,0), (8,0), (8,4), (0,8) by default), and their mean. A constant representation ranks nothing:
  its score is 0 (scipy's would be NaN, which stops a search).
* geodesic gain: how far the score goes from raw x, y's towards the geodesic's own, on the same grid,
  ``sum_k (s_k - x_k) / sum_k (g_k - x_k)`` over the references ``k`` (``s`` the representation's score,
  ``x`` raw x, y's, ``g`` the geodesic's: 1, or 0 for a reference in a wall, which then weighs nothing):
  0 for x, y, 1 for the geodesic, below 0 for worse than x, y. The score has a high floor: raw x, y
  scores 0.854 on the U-maze (0.711 from (0,0) and (0,8), 0.996 from (8,0), 0.999 from (8,4)), random
  tanh networks 0.77-0.83 (gain -0.14 to -0.59 over five seeds; tests/test_geodesic.py), the temporal
  distance of tests/test_represent_wall.py 0.93 (gain 0.52). Pooled,
  not a mean of per-reference gains: it is their mean weighted by x, y's headroom ``g_k - x_k``, so a
  reference x, y ranks almost perfectly weighs almost nothing instead of multiplying its rank noise by
  ``1 / (g_k - x_k)`` (about 1400 at (8,4)); one x, y ranks perfectly adds nothing to the denominator but
  still charges any rank a representation loses there. Where x, y ranks every reference as the geodesic
  does (no wall in the way) the gain is the mean of ``s_k - x_k`` (0 for both; no NaN to stop a search).
  x, y's scores depend on the grid alone (the grid points' x, y are exact), so on one maze the gain is an
  increasing affine function of the score: a rank-based search (TPE, ASHA) picks the same trials; the
  gain gives its objective a 0 that means "no better than x, y" and a 1 that means "the geodesic",
  on every maze.
* leakage: take all pairs ``i < j`` of free bin centres (1.0 units by default) and split them into
  *free-line* pairs (their straight segment is visible, so geodesic = straight-line distance) and
  *wall-crossing* pairs (their segment meets a wall). Bin the pairs by geodesic distance ``g`` in bins of
  ``bin_width`` (1 unit); a wall-crossing pair in bin ``k`` *leaks* when its representation distance is
  below the median representation distance of the free-line pairs in bin ``k - 1``, i.e. the
  representation puts it closer than typical same-side pairs up to ``bin_width`` shorter in true
  distance. Leakage is the fraction of leaking wall-crossing pairs, over those whose bin ``k - 1`` holds
  at least ``min_pairs`` free-line pairs (the count is reported). Comparing with the bin below, not the
  pair's own bin, makes any increasing function of the geodesic distance score exactly 0 (in its own bin
  a wall pair would sit below the median about half the time by chance); a representation has to
  shorten a pair by roughly a bin (0.5 to 1.5 bins) to leak. Invariant to any increasing transform of
  the distance (squared or not); a constant distance leaks nothing (and scores 0 above).
* wall ratio: ``d((0,0) -> (0,8)) / d((0,0) -> (8,0))`` for the distance as given (pass the Euclidean
  distance in z-space, not its square, to compare with the geodesic 2.08; raw x, y gives 1.0);
  :func:`representation_metrics` also gives ``wall_ratio_squared``, that of the squared distance (the
  goal phase's reward ``-||f(s) - f(g)||^2``, and what eq. 2.15 fits to steps; the geodesic's is 4.33).

numpy/scipy only, no I/O; everything is vectorised (segment tests in chunks of ``_CHUNK`` pairs).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from functools import cached_property

import numpy as np
from scipy import sparse
from scipy.sparse import csgraph
from scipy.spatial import cKDTree
from scipy.stats import spearmanr

from gcpi.envs.layouts import CELL, Layout

Distance = Callable[[np.ndarray, np.ndarray], np.ndarray]
"""A representation distance: ``distance(ref_states (K, D), states (M, D)) -> (K, M)``."""

REFERENCES: tuple[tuple[float, float], ...] = ((0.0, 0.0), (8.0, 0.0), (8.0, 4.0), (0.0, 8.0))
"""The thesis' heatmap reference positions (figures 5.7-5.17), D4RL frame."""

WALL_RATIO_POINTS = ((0.0, 0.0), (0.0, 8.0), (8.0, 0.0))
"""(start, far, near) of the U-maze wall ratio: d(start -> far) / d(start -> near)."""

NEIGHBOURS = 8
"""Dataset states per point that :func:`representation_metrics` averages a distance over."""

_SEAM = 1e-6  # widening of a wall box towards a wall neighbour / half-size of a pinch blocker
_EPS_T = 1e-9  # segment parameter tolerance: touching a wall within this is grazing, not crossing
_CHUNK = 1 << 17  # segments per vectorised block in the visibility test
_MIN_HEADROOM = 1e-12  # x, y's headroom per reference below which it ranks as the geodesic does


# -- the grid ---------------------------------------------------------------------------------------


@dataclass(frozen=True)
class MazeGrid:
    """Bin centres of a square grid over the area inside the outer walls; bins tile the cells exactly."""

    maze: str
    resolution: float = 0.5

    def __post_init__(self) -> None:
        per_cell = CELL / self.resolution if self.resolution > 0 else 0.5
        if abs(per_cell - round(per_cell)) > 1e-9 or round(per_cell) < 1:
            raise ValueError(f"resolution {self.resolution} must divide the {CELL:g}-unit cell into whole bins")

    @cached_property
    def layout(self) -> Layout:
        return Layout.get(self.maze)

    @cached_property
    def x(self) -> np.ndarray:
        """(nx,) bin centres along x."""
        return self._centres(self.layout.grid.shape[1])

    @cached_property
    def y(self) -> np.ndarray:
        """(ny,) bin centres along y."""
        return self._centres(self.layout.grid.shape[0])

    def _centres(self, cells: int) -> np.ndarray:
        lo, n = -CELL / 2, round((cells - 2) * CELL / self.resolution)  # inner cells start at (0,0) - 2
        return lo + self.resolution * (np.arange(n) + 0.5)

    @cached_property
    def xy(self) -> np.ndarray:
        """(ny, nx, 2) bin centres, rows = y, cols = x (``imshow(origin="lower")`` order)."""
        gx, gy = np.meshgrid(self.x, self.y)
        return np.stack([gx, gy], axis=-1)

    @cached_property
    def free(self) -> np.ndarray:
        """(ny, nx) True where the bin lies in a free cell."""
        return self.layout.is_free(self.xy)

    @property
    def points(self) -> np.ndarray:
        """(n_free, 2) the free bin centres, row-major."""
        return self.xy[self.free]

    @property
    def extent(self) -> tuple[float, float, float, float]:
        """(x0, x1, y0, y1) of the grid, for ``imshow(..., origin="lower", extent=...)``."""
        h = self.resolution / 2
        return (self.x[0] - h, self.x[-1] + h, self.y[0] - h, self.y[-1] + h)


# -- geodesic distances -----------------------------------------------------------------------------


class Geodesic:
    """Exact shortest-path distances for a point through one maze's free space (see the module doc)."""

    def __init__(self, maze: str):
        self.maze = maze
        self.layout = Layout.get(maze)
        self.boxes = _wall_boxes(self.layout)  # (C, 4): x0, x1, y0, y1 of open blocking boxes
        self.corners = _reflex_corners(self.layout)  # (W, 2)
        self.corner_distance = self._corner_distances()  # (W, W), inf between disconnected corners

    def _corner_distances(self) -> np.ndarray:
        w = len(self.corners)
        see = self.visible(self.corners, self.corners) & ~np.eye(w, dtype=bool)
        i, j = np.nonzero(see)
        length = np.linalg.norm(self.corners[i] - self.corners[j], axis=-1)
        graph = sparse.csr_matrix((length, (i, j)), shape=(w, w))
        return csgraph.dijkstra(graph, directed=False) if w else np.zeros((0, 0))

    def visible(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """(N, M) True where the segment from ``a[n]`` to ``b[m]`` stays in free space."""
        a, b = _points(a), _points(b)
        p, q = np.broadcast_arrays(a[:, None, :], b[None, :, :])
        return ~self.blocked(p.reshape(-1, 2), q.reshape(-1, 2)).reshape(len(a), len(b))

    def blocked(self, p: np.ndarray, q: np.ndarray) -> np.ndarray:
        """(N,) True where segment ``p[n] -> q[n]`` meets the open interior of a wall (elementwise)."""
        p, q = _points(p), _points(q)
        out = np.zeros(len(p), dtype=bool)
        step = max(1, _CHUNK // max(1, len(self.boxes)))
        for s in range(0, len(p), step):
            out[s:s + step] = _segments_hit(p[s:s + step], q[s:s + step], self.boxes)
        return out

    def distances(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """(N, M) geodesic distances from ``a`` (N, 2) to ``b`` (M, 2); NaN where either point is not free,
        inf where no path joins them."""
        a, b = _points(a), _points(b)
        diff = np.linalg.norm(a[:, None, :] - b[None, :, :], axis=-1)  # (N, M)
        out = np.where(self.visible(a, b), diff, np.inf)  # (N, M) direct segments
        if len(self.corners):
            via_a = self._via_corners(a)  # (N, W) shortest a -> corner u
            leg_b = self._legs(b)  # (M, W) straight corner v -> b, inf where unseen
            rows = max(1, _CHUNK // max(1, len(b) * len(self.corners)))
            for s in range(0, len(a), rows):  # (n, M, W) -> (n, M)
                through = np.min(via_a[s:s + rows, None, :] + leg_b[None, :, :], axis=-1)
                out[s:s + rows] = np.minimum(out[s:s + rows], through)
        free = self.layout.is_free(a)[:, None] & self.layout.is_free(b)[None, :]
        return np.where(free, out, np.nan)

    def _legs(self, x: np.ndarray) -> np.ndarray:
        """(N, W) straight-line length from each point to each corner it sees, inf elsewhere."""
        length = np.linalg.norm(x[:, None, :] - self.corners[None, :, :], axis=-1)
        return np.where(self.visible(x, self.corners), length, np.inf)

    def _via_corners(self, x: np.ndarray) -> np.ndarray:
        """(N, W) shortest path from each point to each corner: a straight leg to a seen corner, then D."""
        legs = self._legs(x)  # (N, W)
        return np.min(legs[:, :, None] + self.corner_distance[None, :, :], axis=1)  # (N, W, W) -> (N, W)

    def field(self, sources: np.ndarray | Sequence = REFERENCES, resolution: float = 0.25) -> np.ndarray:
        """(K, ny, nx) exact geodesic distance from each source over a :class:`MazeGrid`; NaN in walls."""
        grid = MazeGrid(self.maze, resolution)
        out = np.full((len(_points(sources)), *grid.free.shape), np.nan)
        out[:, grid.free] = self.distances(sources, grid.points)
        return out

    def grid_field(self, sources: np.ndarray | Sequence = REFERENCES, resolution: float = 0.25) -> np.ndarray:
        """(K, ny, nx) distance on the 8-connected grid of bin centres (``sqrt 2`` diagonals, Dijkstra)
        from each source's nearest free bin plus the straight step to it; NaN in walls. For checks only:
        up to +8.2% off the true distance at any resolution (module doc)."""
        grid = MazeGrid(self.maze, resolution)
        pts = grid.points
        node = np.full(grid.free.shape, -1)
        node[grid.free] = np.arange(len(pts))
        padded = np.pad(node, 1, constant_values=-1)
        ny, nx = node.shape
        rows, cols = [], []
        for dr, dc in ((0, 1), (1, 0), (1, 1), (1, -1)):  # each undirected neighbour once
            dst = padded[1 + dr: 1 + dr + ny, 1 + dc: 1 + dc + nx]  # node (r + dr, c + dc)
            ok = (node >= 0) & (dst >= 0)
            rows.append(node[ok])
            cols.append(dst[ok])
        i, j = np.concatenate(rows), np.concatenate(cols)
        keep = ~self.blocked(pts[i], pts[j])  # a diagonal may graze a corner, not cross a pinch
        i, j = i[keep], j[keep]
        graph = sparse.csr_matrix((np.linalg.norm(pts[i] - pts[j], axis=-1), (i, j)), shape=(len(pts),) * 2)
        sources = _points(sources)
        start = np.argmin(np.linalg.norm(sources[:, None, :] - pts[None, :, :], axis=-1), axis=1)  # (K,)
        dist = csgraph.dijkstra(graph, directed=False, indices=start)  # (K, n_free)
        dist += np.linalg.norm(sources - pts[start], axis=-1)[:, None]
        out = np.full((len(sources), *grid.free.shape), np.nan)
        out[:, grid.free] = dist
        return out


def _points(x: np.ndarray | Sequence) -> np.ndarray:
    return np.asarray(x, dtype=np.float64).reshape(-1, 2)


def _wall_boxes(layout: Layout) -> np.ndarray:
    """(C, 4) open boxes (x0, x1, y0, y1) that block segments: interior wall cells widened by ``_SEAM``
    towards wall neighbours (no seam to slip along), and a ``_SEAM`` box at each diagonal pinch."""
    g = layout.grid
    boxes = []
    for r, c in np.argwhere(g[1:-1, 1:-1] == 1) + 1:
        cx, cy = layout.cell_centre(r, c).astype(np.float64)
        h = CELL / 2
        boxes.append((cx - h - _SEAM * g[r, c - 1], cx + h + _SEAM * g[r, c + 1],
                      cy - h - _SEAM * g[r - 1, c], cy + h + _SEAM * g[r + 1, c]))
    a, b, c_, d = g[:-1, :-1], g[:-1, 1:], g[1:, :-1], g[1:, 1:]  # the 4 cells around each inner corner
    pinch = ((a & d & (1 - b) & (1 - c_)) | (b & c_ & (1 - a) & (1 - d))).astype(bool)
    for r, c in np.argwhere(pinch):
        px, py = layout.cell_centre(r, c).astype(np.float64) + CELL / 2
        boxes.append((px - _SEAM, px + _SEAM, py - _SEAM, py + _SEAM))
    return np.asarray(boxes, dtype=np.float64).reshape(-1, 4)


def _reflex_corners(layout: Layout) -> np.ndarray:
    """(W, 2) cell corners with exactly one wall among the four cells around them."""
    g = layout.grid
    walls = g[:-1, :-1] + g[:-1, 1:] + g[1:, :-1] + g[1:, 1:]  # corner (r, c) = top-right of cell (r, c)
    rc = np.argwhere(walls == 1)
    return np.array([layout.cell_centre(r, c) + CELL / 2 for r, c in rc], dtype=np.float64).reshape(-1, 2)


def _segments_hit(p: np.ndarray, q: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    """(N,) whether segment ``p -> q`` (N, 2) meets the open interior of any box (C, 4) (slab test)."""
    if not len(boxes):
        return np.zeros(len(p), dtype=bool)
    lo_t, hi_t = np.full((len(p), len(boxes)), -np.inf), np.full((len(p), len(boxes)), np.inf)
    for axis in (0, 1):
        o, d = p[:, axis, None], (q - p)[:, axis, None]  # (N, 1)
        lo, hi = boxes[None, :, 2 * axis], boxes[None, :, 2 * axis + 1]  # (1, C)
        flat = d == 0
        safe = np.where(flat, 1.0, d)
        t1, t2 = (lo - o) / safe, (hi - o) / safe  # (N, C)
        inside = (lo < o) & (o < hi)  # a segment parallel to the slab: all t or none
        lo_t = np.maximum(lo_t, np.where(flat, np.where(inside, -np.inf, np.inf), np.minimum(t1, t2)))
        hi_t = np.minimum(hi_t, np.where(flat, np.where(inside, np.inf, -np.inf), np.maximum(t1, t2)))
    hit = (hi_t - lo_t > _EPS_T) & (lo_t < 1 - _EPS_T) & (hi_t > _EPS_T)  # open (lo, hi) meets [0, 1]
    return hit.any(axis=1)


# -- states at grid points --------------------------------------------------------------------------


class NearestStates:
    """Dataset states to evaluate a representation at x, y points: the ``k`` states nearest in x, y, moved there.

    With ``k > 1`` a representation distance between two points is the mean over ``j`` of the distance
    between their ``j``-th nearest states (:meth:`distances`): a point mass' velocity, say, differs
    from one state to the next, and one state per point makes a score that noise.
    """

    def __init__(self, states: np.ndarray, xy_dims: tuple[int, int] = (0, 1), k: int = 1):
        self.states = np.asarray(states)
        if self.states.ndim != 2 or len(self.states) == 0:
            raise ValueError(f"states must be a non-empty (N, D) array, got shape {self.states.shape}")
        if k < 1:
            raise ValueError(f"k must be >= 1, got {k}")
        self.xy_dims, self.k = list(xy_dims), min(k, len(self.states))
        self.tree = cKDTree(self.states[:, self.xy_dims])

    def at(self, xy: np.ndarray, j: int = 0) -> np.ndarray:
        """(M, D) for points ``xy`` (M, 2): each the ``j``-th dataset state nearest in x, y (0 = the
        nearest), its x, y replaced by the point's."""
        xy = _points(xy)
        _, index = self.tree.query(xy, k=[j + 1])
        out = self.states[index[:, 0]].copy()
        out[:, self.xy_dims] = xy
        return out

    def distances(self, distance: Distance, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """(A, B) representation distances between points ``a`` and ``b``, the mean over the ``k`` samples."""
        a, b = _points(a), _points(b)
        total = np.zeros((len(a), len(b)))
        for j in range(self.k):
            d = np.asarray(distance(self.at(a, j), self.at(b, j)), dtype=np.float64)
            if d.shape != total.shape:
                raise ValueError(f"distance returned shape {d.shape}, expected {total.shape} (K refs, M states)")
            total += d
        return total / self.k


def xy_distance(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The raw x, y representation: (K, M) Euclidean distance between the first two dims of the states."""
    return np.linalg.norm(np.asarray(a)[:, None, :2] - np.asarray(b)[None, :, :2], axis=-1)


def geodesic_distance(maze: str, geodesic: Geodesic | None = None) -> Distance:
    """The geodesic distance between the states' x, y as a representation distance (the ideal one)."""
    geo = geodesic or Geodesic(maze)
    return lambda a, b: geo.distances(np.asarray(a)[:, :2], np.asarray(b)[:, :2])


def _names(references: np.ndarray) -> list[str]:
    return [f"{x:g}_{y:g}" for x, y in references]


# -- the scores -------------------------------------------------------------------------------------


def geodesic_score(
    distance: Distance,
    states: np.ndarray | NearestStates,
    maze: str = "umaze",
    references: Sequence[Sequence[float]] = REFERENCES,
    resolution: float = 0.5,
    geodesic: Geodesic | None = None,
) -> dict[str, float]:
    """Spearman correlation of representation and geodesic distance from each reference over the free
    bin centres: ``geodesic_score/<x>_<y>`` per reference and their mean ``geodesic_score``."""
    near, refs, pts, geo = _grid(states, maze, references, resolution, geodesic)
    return _score_dict(refs, _reference_scores(distance, near, refs, pts, geo))


def geodesic_gain(
    distance: Distance,
    states: np.ndarray | NearestStates,
    maze: str = "umaze",
    references: Sequence[Sequence[float]] = REFERENCES,
    resolution: float = 0.5,
    geodesic: Geodesic | None = None,
) -> dict[str, float]:
    """``geodesic_gain``: the geodesic score's gain over raw x, y on the same states and grid, 0 for x, y and 1
    for the geodesic (module doc), so that an optimiser's objective does not start at x, y's 0.85."""
    near, refs, pts, geo = _grid(states, maze, references, resolution, geodesic)
    return {"geodesic_gain": _gain_over_xy(_reference_scores(distance, near, refs, pts, geo), near, refs, pts, geo)}


def _grid(states: np.ndarray | NearestStates, maze: str, references: Sequence[Sequence[float]], resolution: float,
          geodesic: Geodesic | None) -> tuple[NearestStates, np.ndarray, np.ndarray, np.ndarray]:
    """What the scores are taken over: the states' neighbour index, the references (K, 2), the free bin
    centres (M, 2) and the geodesic distances between them (K, M)."""
    near = states if isinstance(states, NearestStates) else NearestStates(states)
    refs, pts = _points(references), MazeGrid(maze, resolution).points
    return near, refs, pts, (geodesic or Geodesic(maze)).distances(refs, pts)


def _score_dict(refs: np.ndarray, rho: np.ndarray) -> dict[str, float]:
    """``geodesic_score`` (the mean) and ``geodesic_score/<x>_<y>`` of per-reference scores ``rho``."""
    out = {f"geodesic_score/{name}": float(v) for name, v in zip(_names(refs), rho, strict=True)}
    return {"geodesic_score": float(rho.mean()), **out}


def _gain_over_xy(score: np.ndarray, near: NearestStates, refs: np.ndarray, pts: np.ndarray, geo: np.ndarray) -> float:
    """The gain of per-reference scores ``score`` over raw x, y's on the same grid (``normalised_gain``)."""
    baseline = _reference_scores(xy_distance, near, refs, pts, geo)
    ideal = np.array([_spearman(g, g) for g in geo])  # the geodesic's own score: 1 (0 for a reference in a wall)
    return normalised_gain(score, baseline, ideal)


def normalised_gain(score: np.ndarray, baseline: np.ndarray, ideal: np.ndarray) -> float:
    """``sum(score - baseline) / sum(ideal - baseline)`` over per-reference scores: pooled, i.e. the per-reference
    gains weighted by the baseline's headroom; the mean of ``score - baseline`` where there is no headroom."""
    score, baseline, ideal = (np.asarray(v, dtype=np.float64) for v in (score, baseline, ideal))
    headroom = float(np.maximum(ideal - baseline, 0.0).sum())
    if headroom <= _MIN_HEADROOM * max(1, len(score)):
        return float(np.mean(score - baseline))
    return float(np.sum(score - baseline) / headroom)


def _reference_scores(distance: Distance, near: NearestStates, refs: np.ndarray, pts: np.ndarray,
                      geo: np.ndarray) -> np.ndarray:
    """(K,) Spearman score of the representation distance against the geodesic ``geo`` (K, M) per reference."""
    rep = near.distances(distance, refs, pts)  # (K, M)
    return np.array([_spearman(r, g) for r, g in zip(rep, geo, strict=True)])


def _spearman(rep: np.ndarray, geo: np.ndarray) -> float:
    ok = np.isfinite(rep) & np.isfinite(geo)
    rep, geo = rep[ok], geo[ok]
    if len(rep) < 3 or np.ptp(rep) == 0 or np.ptp(geo) == 0:
        return 0.0  # nothing ranked: no information, scored 0 rather than NaN
    return float(spearmanr(rep, geo).statistic)


def leakage(
    distance: Distance,
    states: np.ndarray | NearestStates,
    maze: str = "umaze",
    resolution: float = 1.0,
    bin_width: float = 1.0,
    min_pairs: int = 10,
    geodesic: Geodesic | None = None,
) -> dict[str, float]:
    """Share of wall-crossing point pairs the representation puts closer than the median free-line pair
    of the geodesic bin below theirs (module doc): ``leakage`` and ``leakage_pairs`` (pairs judged)."""
    near = states if isinstance(states, NearestStates) else NearestStates(states)
    geo_model = geodesic or Geodesic(maze)
    pts = MazeGrid(maze, resolution).points  # (P, 2)
    rep = near.distances(distance, pts, pts)  # (P, P)
    i, j = np.triu_indices(len(pts), 1)
    g = geo_model.distances(pts, pts)[i, j]  # (n_pairs,)
    r = rep[i, j]
    crossing = ~geo_model.visible(pts, pts)[i, j]
    ok = np.isfinite(g) & np.isfinite(r)
    g, r, crossing = g[ok], r[ok], crossing[ok]
    k = np.floor(g / bin_width).astype(np.int64)  # geodesic bin of each pair
    median, count = _binned_median(k[~crossing], r[~crossing], int(k.max(initial=0)) + 1)
    below = k[crossing] - 1  # the bin each wall-crossing pair is compared with
    judged = below >= 0
    judged[judged] = count[below[judged]] >= min_pairs
    leaks = r[crossing][judged] < median[below[judged]]
    n = int(judged.sum())
    return {"leakage": float(leaks.mean()) if n else float("nan"), "leakage_pairs": float(n)}


def _binned_median(k: np.ndarray, v: np.ndarray, n_bins: int) -> tuple[np.ndarray, np.ndarray]:
    """Median of ``v`` per integer bin ``k`` in [0, n_bins) (NaN where empty) and the counts, vectorised."""
    order = np.lexsort((v, k))
    v_sorted = v[order]
    count = np.bincount(k, minlength=n_bins)
    start = np.concatenate([[0], np.cumsum(count)[:-1]])
    lo, hi = start + (count - 1) // 2, start + count // 2  # the middle one or two of each bin
    filled = count > 0
    median = np.full(n_bins, np.nan)
    median[filled] = (v_sorted[lo[filled]] + v_sorted[hi[filled]]) / 2
    return median, count


def wall_ratio(
    distance: Distance,
    states: np.ndarray | NearestStates,
    points: Sequence[Sequence[float]] = WALL_RATIO_POINTS,
) -> float:
    """``d(start -> far) / d(start -> near)`` for ``points = (start, far, near)``; U-maze: (0,0), (0,8), (8,0)."""
    near = states if isinstance(states, NearestStates) else NearestStates(states)
    xy = _points(points)
    d = near.distances(distance, xy[:1], xy[1:]).reshape(-1)  # (2,)
    with np.errstate(divide="ignore", invalid="ignore"):
        return float(d[0] / d[1])  # NaN for a collapsed (all-zero) distance


def representation_metrics(
    distance: Distance,
    states: np.ndarray,
    maze: str = "umaze",
    references: Sequence[Sequence[float]] = REFERENCES,
    neighbours: int = NEIGHBOURS,
) -> dict[str, float]:
    """Geodesic score (per reference and mean), its gain over raw x, y, leakage and, on the U-maze, the wall
    ratio, in one dict; each distance the mean over the ``neighbours`` nearest dataset states of its two points."""
    near, geo = NearestStates(states, k=neighbours), Geodesic(maze)
    _, refs, pts, distances = _grid(near, maze, references, 0.5, geo)
    rho = _reference_scores(distance, near, refs, pts, distances)  # once, for the score and its gain
    out = {**_score_dict(refs, rho), "geodesic_gain": _gain_over_xy(rho, near, refs, pts, distances)}
    out.update(leakage(distance, near, maze, geodesic=geo))
    if maze == "umaze":
        out["wall_ratio"] = wall_ratio(distance, near)
        # the squared distance: the goal phase's reward, and what the temporal distance fits to steps
        out["wall_ratio_squared"] = wall_ratio(lambda a, b: np.square(distance(a, b)), near)
    return out
