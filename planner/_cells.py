"""Numba kernel: bounded Voronoi cells by half-plane clipping of the rectangle.

Each cell starts as the rectangle and is clipped by the bisector half-plane of every agent
that could still cut it. Candidates come from a uniform bucket grid over the agents'
bounding box (about one agent per bucket), ring by ring, nearest first within each batch
of rings; an agent farther than twice the cell's radius R (farthest vertex) cannot cut
the cell, so it is skipped, and the search stops once the nearest unvisited ring is
farther than 2R. The cost is about O(n) for well-spread agents. Cells are computed in
coordinates relative to their agent, which keeps bisectors of close agents accurate.

Coincident agents (exactly equal positions, e.g. the whole team at the staging point): a
group of m agents at point c gets the Voronoi cell of c split into m angular sectors
around c. The agent of rank r in the group (ranks by ascending index) owns the directions
closer to u_r = (cos(2 pi r/m), sin(2 pi r/m)) than to any other u_s: the pair (r, s) is
separated by the line through c with normal u_s - u_r. This is the limit of spreading the
group on a vanishing circle around c, so every point of Q is still in exactly one cell and
each agent whose sector meets Q gets its own centroid and leaves c in its own direction.
A sector that misses Q is an empty cell (no vertices); its agent keeps still until the
others have moved off the common point.
"""

from __future__ import annotations

import math

import numpy as np

from planner.jit import njit


@njit(cache=True)
def _clip(xs, ys, m, nx, ny, c, out_x, out_y):
    """Keep the part of convex polygon (xs, ys)[:m] with nx*x + ny*y <= c; returns count."""
    k = 0
    for a in range(m):
        b = a + 1 if a + 1 < m else 0
        da = nx * xs[a] + ny * ys[a] - c
        db = nx * xs[b] + ny * ys[b] - c
        if da <= 0.0:
            out_x[k] = xs[a]
            out_y[k] = ys[a]
            k += 1
            if db > 0.0 and da < 0.0:
                t = da / (da - db)
                out_x[k] = xs[a] + t * (xs[b] - xs[a])
                out_y[k] = ys[a] + t * (ys[b] - ys[a])
                k += 1
        elif db < 0.0:
            t = da / (da - db)
            out_x[k] = xs[a] + t * (xs[b] - xs[a])
            out_y[k] = ys[a] + t * (ys[b] - ys[a])
            k += 1
    return k


@njit(cache=True)
def _bucket_grid(positions):
    """Counting-sort the agents into a uniform grid over their bounding box (~1 per bucket)."""
    n = positions.shape[0]
    xmin = xmax = positions[0, 0]
    ymin = ymax = positions[0, 1]
    for i in range(1, n):
        xmin = min(xmin, positions[i, 0])
        xmax = max(xmax, positions[i, 0])
        ymin = min(ymin, positions[i, 1])
        ymax = max(ymax, positions[i, 1])
    w = max(xmax - xmin, 1e-300)
    hgt = max(ymax - ymin, 1e-300)
    side = max(w, hgt)
    w = max(w, 1e-6 * side)  # collinear agents: a thin box, not a degenerate one
    hgt = max(hgt, 1e-6 * side)
    h = max(math.sqrt(w * hgt / n), side / n)  # about one agent per bucket
    gnx = max(1, min(int(math.ceil(w / h)), 4096))
    gny = max(1, min(int(math.ceil(hgt / h)), 4096))
    hx = w / gnx
    hy = hgt / gny
    bx = np.empty(n, dtype=np.int64)
    by = np.empty(n, dtype=np.int64)
    counts = np.zeros(gnx * gny + 1, dtype=np.int64)
    for i in range(n):
        ix = min(max(int((positions[i, 0] - xmin) / hx), 0), gnx - 1)
        iy = min(max(int((positions[i, 1] - ymin) / hy), 0), gny - 1)
        bx[i] = ix
        by[i] = iy
        counts[iy * gnx + ix + 1] += 1
    starts = counts  # prefix sums in place: bucket b holds items[starts[b]:starts[b+1]]
    for b in range(1, starts.shape[0]):
        starts[b] += starts[b - 1]
    fill = np.empty(gnx * gny, dtype=np.int64)
    for b in range(gnx * gny):
        fill[b] = starts[b]
    items = np.empty(n, dtype=np.int64)
    for i in range(n):
        b = by[i] * gnx + bx[i]
        items[fill[b]] = i
        fill[b] += 1
    return gnx, gny, min(hx, hy), bx, by, starts, items


@njit(cache=True)
def _coincident_groups(positions, starts, items):
    """Rank of each agent among agents at exactly its position (by index), and group size.

    Equal positions fall into the same bucket, so only bucket mates are compared.
    """
    n = positions.shape[0]
    rank = np.zeros(n, dtype=np.int64)
    size = np.ones(n, dtype=np.int64)
    for b in range(starts.shape[0] - 1):
        lo = starts[b]
        hi = starts[b + 1]
        if hi - lo < 2:
            continue
        for s in range(lo, hi):
            i = items[s]
            for t in range(lo, hi):
                j = items[t]
                if j != i and positions[j, 0] == positions[i, 0] \
                        and positions[j, 1] == positions[i, 1]:
                    size[i] += 1
                    if j < i:
                        rank[i] += 1
    return rank, size


@njit(cache=True)
def _clip_by(i, j, positions, rank, size, xs, ys, m, tx, ty):
    """Clip agent i's cell (relative coords, in xs/ys) by agent j; result in tx/ty."""
    dx = positions[j, 0] - positions[i, 0]
    dy = positions[j, 1] - positions[i, 1]
    if dx == 0.0 and dy == 0.0:
        ai = 2.0 * math.pi * rank[i] / size[i]
        aj = 2.0 * math.pi * rank[j] / size[j]
        return _clip(xs, ys, m, math.cos(aj) - math.cos(ai), math.sin(aj) - math.sin(ai),
                     0.0, tx, ty)
    return _clip(xs, ys, m, dx, dy, 0.5 * (dx * dx + dy * dy), tx, ty)


@njit(cache=True)
def _gather_rings(i, r_lo, r_hi, positions, bx, by, gnx, gny, starts, items, cand, cand_d2):
    """Agents in the bucket rings r_lo..r_hi around agent i (Chebyshev rings).

    Writes up to len(cand) of them with their squared distances; returns how many exist.
    """
    count = 0
    px = positions[i, 0]
    py = positions[i, 1]
    for r in range(r_lo, r_hi + 1):
        for gy in range(max(by[i] - r, 0), min(by[i] + r, gny - 1) + 1):
            edge_row = gy == by[i] - r or gy == by[i] + r
            gx = bx[i] - r
            while gx <= bx[i] + r:
                if 0 <= gx < gnx:
                    b = gy * gnx + gx
                    for s in range(starts[b], starts[b + 1]):
                        j = items[s]
                        if j == i:
                            continue
                        if count < cand.shape[0]:
                            dx = positions[j, 0] - px
                            dy = positions[j, 1] - py
                            cand[count] = j
                            cand_d2[count] = dx * dx + dy * dy
                        count += 1
                # inner rows of a ring: only its two end columns
                gx += 1 if (edge_row or r == 0) else 2 * r
    return count


@njit(cache=True)
def _sort_by_key(items, keys, count):
    """Heapsort items[:count] by keys (in place, ascending)."""
    for start in range(count // 2 - 1, -1, -1):
        _sift_down(items, keys, start, count)
    for end in range(count - 1, 0, -1):
        keys[0], keys[end] = keys[end], keys[0]
        items[0], items[end] = items[end], items[0]
        _sift_down(items, keys, 0, end)


@njit(cache=True)
def _sift_down(items, keys, root, end):
    while True:
        child = 2 * root + 1
        if child >= end:
            return
        if child + 1 < end and keys[child + 1] > keys[child]:
            child += 1
        if keys[root] >= keys[child]:
            return
        keys[root], keys[child] = keys[child], keys[root]
        items[root], items[child] = items[child], items[root]
        root = child


@njit(cache=True)
def _radius2(xs, ys, m):
    r2 = 0.0
    for v in range(m):
        r2 = max(r2, xs[v] * xs[v] + ys[v] * ys[v])
    return r2


@njit(cache=True)
def bounded_cells_flat(positions, bounds):
    """Cells of all agents: (vertices (V, 2) absolute CCW, offsets (n+1,)).

    Cell i is vertices[offsets[i]:offsets[i+1]]; an empty slice is an empty cell.
    """
    n = positions.shape[0]
    if n == 0:
        return np.empty((0, 2)), np.zeros(1, dtype=np.int64)
    gnx, gny, h, bx, by, starts, items = _bucket_grid(positions)
    rank, size = _coincident_groups(positions, starts, items)
    cap = 64
    cand = np.empty(64, dtype=np.int64)
    cand_d2 = np.empty(64)
    xs = np.empty(cap)
    ys = np.empty(cap)
    tx = np.empty(cap)
    ty = np.empty(cap)
    out = np.empty((max(8 * n, 16), 2))
    offsets = np.zeros(n + 1, dtype=np.int64)
    total = 0
    scale = max(bounds[1] - bounds[0], bounds[3] - bounds[2])
    for i in range(n):
        px = positions[i, 0]
        py = positions[i, 1]
        xs[0] = bounds[0] - px
        ys[0] = bounds[2] - py
        xs[1] = bounds[1] - px
        ys[1] = bounds[2] - py
        xs[2] = bounds[1] - px
        ys[2] = bounds[3] - py
        xs[3] = bounds[0] - px
        ys[3] = bounds[3] - py
        m = 4
        # farthest vertex: an agent beyond twice that distance cannot cut the cell
        rad2 = _radius2(xs, ys, m)
        r_lo = 0
        r_hi = 1  # rings 0 and 1 form the first batch
        while m > 0:
            if r_lo >= 2 and (r_lo - 1) * h > 2.0 * math.sqrt(rad2):
                break
            if r_lo > gnx and r_lo > gny:
                break
            count = _gather_rings(i, r_lo, r_hi, positions, bx, by, gnx, gny, starts, items,
                                  cand, cand_d2)
            if count > cand.shape[0]:  # buffer too small: grow and gather again
                cand = np.empty(2 * count, dtype=np.int64)
                cand_d2 = np.empty(2 * count)
                count = _gather_rings(i, r_lo, r_hi, positions, bx, by, gnx, gny, starts,
                                      items, cand, cand_d2)
            _sort_by_key(cand, cand_d2, count)  # nearest first: the cell shrinks fastest
            for c in range(count):
                if m == 0 or cand_d2[c] >= 4.0 * rad2:
                    break
                if m + 2 > cap:
                    cap *= 2
                    nxs = np.empty(cap)
                    nys = np.empty(cap)
                    nxs[:m] = xs[:m]
                    nys[:m] = ys[:m]
                    xs = nxs
                    ys = nys
                    tx = np.empty(cap)
                    ty = np.empty(cap)
                m = _clip_by(i, cand[c], positions, rank, size, xs, ys, m, tx, ty)
                xs, tx = tx, xs
                ys, ty = ty, ys
                rad2 = _radius2(xs, ys, m)
            r_lo = r_hi + 1
            r_hi = r_lo
        # drop repeated vertices (a bisector through a vertex repeats it)
        k = 0
        tol = 1e-12 * scale
        for v in range(m):
            if k > 0 and abs(xs[v] - tx[k - 1]) <= tol and abs(ys[v] - ty[k - 1]) <= tol:
                continue
            tx[k] = xs[v]
            ty[k] = ys[v]
            k += 1
        while k > 1 and abs(tx[k - 1] - tx[0]) <= tol and abs(ty[k - 1] - ty[0]) <= tol:
            k -= 1
        if k < 3:
            k = 0
        if total + k > out.shape[0]:
            grown = np.empty((2 * (total + k), 2))
            grown[:total] = out[:total]
            out = grown
        for v in range(k):
            out[total + v, 0] = tx[v] + px
            out[total + v, 1] = ty[v] + py
        total += k
        offsets[i + 1] = total
    return out[:total].copy(), offsets
