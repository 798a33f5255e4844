"""L0 denoising of planar regions (Feng et al., Sec. II-B): normals, then points.

Both steps use half-quadratic splitting: an auxiliary variable takes the L0 term
(a hard threshold), the rest is a quadratic whose minimiser is one linear solve.

Normals, eq. (5)-(8): minimise ||N - N0||^2 + eta ||D N||_0 over directed k-NN
edges, (D N)_ij = n_i - n_j. With theta the split variable and beta growing,

    theta_ij = (D N)_ij if ||(D N)_ij||^2 >= eta / beta else 0
    (I + beta D^T D) N = N0 + beta D^T theta,   then rows of N normalised

D acts on each coordinate alike, so the paper's 3N x 3N system is one N x N
matrix with three right-hand sides.

Points, eq. (9)-(12): each point moves along its smoothed normal, p_i' = p_i + t_i n_i,
one scalar per point. The reference MATLAB gave every coordinate its own step,
which lets points slide within the plane instead of "moving along the normal"
and triples the unknowns for nothing. With d_ij(t) = n_i . (p_i' - p_j')
= d0_ij + t_i - c_ij t_j and c_ij = n_i . n_j, minimise ||t||^2 + delta ||d(t)||_0:

    w_ij = d_ij(t) if d_ij(t)^2 >= delta / lambda else 0
    (I + lambda A^T A) t = lambda A^T (w - d0),   A = rows e_i - c_ij e_j

Defaults: beta 1 -> 1e5 by x1.5, eta 0.3; lambda 1 -> 1e2 by x2, delta 10 mm^2
(1e-5 m^2; delta is a squared distance). The reference implementation grew beta
by x1.2 and lambda by x1.5 to 1e4. Its last threshold, sqrt(delta / lambda), is
0.03 mm there and 0.32 mm here, both below the 1 mm depth resolution of the
clouds it was made for, and the repositioning split variable never empties, so
every step costs a solve. The faster rates halve the solves of a service frame
(82 to 42) and took its L0 from 13.5 to 10.0 ms; on the real clouds the rises
and runs moved by at most 0.06 mm, on the synthetic suite the means by at most
0.05 mm (`make bench` reports the reference schedule beside the default).

Skipping steps exactly. While the split variable is all zero, an iterate depends
on the schedule value alone, not on the previous iterate: N(beta) = normalise(
(I + beta L)^-1 N0) and r(lambda) = d(t(lambda)) = (I + lambda A A^T)^-1 d0. Their
edge energies N^T L N and |r|^2 only decrease as beta or lambda grow (every
eigen-component is damped more), and an edge's term is at most its region's
energy. So once a region's energy is below a later step's threshold, the split
variable is provably zero up to that step and the steps between are skipped:
the result is the full schedule's, to rounding, at a fraction of the solves.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from .banded import BandedSystem


@dataclass(frozen=True)
class L0Params:
    """Continuation schedules and L0 weights (distances in metres)."""

    beta0: float = 1.0
    beta_rate: float = 1.5
    beta_max: float = 1e5
    eta: float = 0.3
    lambda0: float = 1.0
    lambda_rate: float = 2.0
    lambda_max: float = 1e2
    delta_m2: float = 10e-6

    def betas(self) -> np.ndarray:
        return _schedule(self.beta0, self.beta_rate, self.beta_max, "beta")

    def lambdas(self) -> np.ndarray:
        return _schedule(self.lambda0, self.lambda_rate, self.lambda_max, "lambda")


def _schedule(start: float, rate: float, stop: float, name: str) -> np.ndarray:
    if not (start > 0 and rate > 1 and stop >= start):
        raise ValueError(f"bad {name} schedule: start={start}, rate={rate}, max={stop}")
    count = int(np.floor(np.log(stop / start) / np.log(rate) + 1e-9)) + 1
    return start * rate ** np.arange(count)


def edges_from_knn(idx: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Directed edges (i, j) for each point i and its neighbours ``idx[i, 1:]``."""
    n, k = idx.shape
    return np.repeat(np.arange(n), k - 1), idx[:, 1:].ravel()


class BandedBlocks:
    """Block-diagonal structure shared by the L0 systems of a set of regions.

    One block per group (groups stored contiguously), each ordered for a narrow
    band: the better of sorting along the block's long axis and reverse
    Cuthill-McKee. A system (I + s A^T A) is then one banded Cholesky per block
    (:mod:`.banded`): a region of a few hundred points has a band of 15-40, and a
    solve takes tens of microseconds where a general sparse LU spends most of its
    time setting itself up.
    """

    def __init__(self, src: np.ndarray, dst: np.ndarray, groups: np.ndarray, points: np.ndarray):
        self.src, self.dst, self.n = src, dst, len(groups)
        bounds = np.flatnonzero(np.diff(groups)) + 1
        starts = np.r_[0, bounds]
        stops = np.r_[bounds, len(groups)]
        pos = np.empty(self.n, dtype=np.int64)
        self.blocks = []
        edge_block = np.searchsorted(stops, src, side="right")
        if np.any(np.diff(src) < 0):
            raise ValueError("edges must be sorted by source point")
        edge_starts = np.searchsorted(src, starts)
        edge_stops = np.searchsorted(src, stops)
        offset = 0
        for lo, hi, e0, e1 in zip(starts, stops, edge_starts, edge_stops):
            perm, kd = _narrow_band_order(src[e0:e1] - lo, dst[e0:e1] - lo, points[lo:hi])
            pos[lo + perm] = np.arange(hi - lo)
            self.blocks.append((lo, hi, lo + perm, kd, offset))
            offset += (kd + 1) * (hi - lo)
        self.pos = pos
        self.size = offset
        self.edge_block = edge_block
        self.kd = np.array([blk[3] for blk in self.blocks], dtype=np.int64)
        self.offsets = np.array([blk[4] for blk in self.blocks], dtype=np.int64)
        self.starts = starts.astype(np.int64)

        self.perm = np.concatenate([blk[2] for blk in self.blocks]) if self.blocks else np.zeros(0, np.int64)
        self.stops = np.array([blk[1] for blk in self.blocks], dtype=np.int64)

    def gram(self, weight: np.ndarray) -> np.ndarray:
        """Bands of G = A^T A for rows e_src - weight * e_dst: each block's upper band, column-major."""
        return _assemble_bands(self.src, self.dst, weight, self.pos, self.edge_block, self.starts,
                               self.kd, self.offsets, self.size)

    def solver(self, weight: np.ndarray) -> _ShiftedSystem:
        return _ShiftedSystem(self, self.gram(weight))


class _ShiftedSystem:
    """Solves (I + s G) x = b for one G on :class:`BandedBlocks` and any s > 0."""

    def __init__(self, blocks: BandedBlocks, bands: np.ndarray):
        # Checked once here; each continuation step is then a solve for a new shift.
        self._system = BandedSystem(bands, blocks.offsets, blocks.kd, blocks.starts, blocks.stops, blocks.perm)
        self.solves = 0

    def solve(self, s: float, rhs: np.ndarray) -> np.ndarray:
        self.solves += 1
        two_d = rhs.ndim == 2
        x = self._system.solve(float(s), rhs if two_d else rhs[:, None])
        return x if two_d else x[:, 0]


@njit(cache=True)
def _assemble_bands(src, dst, weight, pos, edge_block, starts, kd, offsets, size):
    flat = np.zeros(size)
    for e in range(len(src)):
        b = edge_block[e]
        i = pos[src[e]]
        j = pos[dst[e]]
        w = weight[e]
        k = kd[b]
        base = offsets[b]
        # Upper band, column-major: entry (r, c), r <= c, at row k + r - c of column c.
        flat[base + i * (k + 1) + k] += 1.0
        flat[base + j * (k + 1) + k] += w * w
        r, c = (i, j) if i < j else (j, i)
        if r != c:
            flat[base + c * (k + 1) + k + r - c] -= w
        else:
            flat[base + c * (k + 1) + k] -= 2.0 * w
    return flat


def _narrow_band_order(src: np.ndarray, dst: np.ndarray, points: np.ndarray) -> tuple[np.ndarray, int]:
    """Permutation of a block's nodes with the narrower band of two candidates, and that band."""
    n = len(points)
    centred = points - points.mean(axis=0)
    axis = np.linalg.eigh(centred.T @ centred)[1][:, -1]
    best, best_kd = None, -1
    for perm in (np.argsort(centred @ axis, kind="stable"), _rcm(src, dst, n)):
        kd = _bandwidth(perm, src, dst)
        if best is None or kd < best_kd:
            best, best_kd = perm, kd
    return best, best_kd


@njit(cache=True)
def _bandwidth(perm, src, dst):
    pos = np.empty(len(perm), dtype=np.int64)
    for i in range(len(perm)):
        pos[perm[i]] = i
    kd = 0
    for e in range(len(src)):
        kd = max(kd, abs(pos[src[e]] - pos[dst[e]]))
    return kd


@njit(cache=True)
def _rcm(src, dst, n):
    """Reverse Cuthill-McKee order of the undirected graph of the edges, from a pseudo-peripheral node."""
    deg = np.zeros(n, dtype=np.int64)
    for e in range(len(src)):
        deg[src[e]] += 1
        deg[dst[e]] += 1
    ptr = np.zeros(n + 1, dtype=np.int64)
    for i in range(n):
        ptr[i + 1] = ptr[i] + deg[i]
    fill = ptr[:-1].copy()
    adj = np.empty(ptr[n], dtype=np.int64)
    for e in range(len(src)):
        adj[fill[src[e]]] = dst[e]
        fill[src[e]] += 1
        adj[fill[dst[e]]] = src[e]
        fill[dst[e]] += 1
    order = np.empty(n, dtype=np.int64)
    seen = np.zeros(n, dtype=np.bool_)
    count = 0
    for start in range(n):
        if seen[start]:
            continue
        # Two BFS sweeps move the root to a far end of its component.
        root = start
        for _ in range(2):
            level = np.full(n, -1, dtype=np.int64)
            queue = np.empty(n, dtype=np.int64)
            head, tail = 0, 1
            queue[0] = root
            level[root] = 0
            while head < tail:
                v = queue[head]
                head += 1
                for q in range(ptr[v], ptr[v + 1]):
                    w = adj[q]
                    if level[w] < 0:
                        level[w] = level[v] + 1
                        queue[tail] = w
                        tail += 1
            last = queue[tail - 1]
            for q in range(tail):
                v = queue[q]
                if level[v] == level[last] and deg[v] < deg[last]:
                    last = v
            root = last
        seen[root] = True
        order[count] = root
        head = count
        count += 1
        while head < count:
            v = order[head]
            head += 1
            first = count
            for q in range(ptr[v], ptr[v + 1]):
                w = adj[q]
                if not seen[w]:
                    seen[w] = True
                    order[count] = w
                    count += 1
            # Neighbours by increasing degree (insertion sort: a handful each).
            for x in range(first + 1, count):
                y = order[x]
                z = x - 1
                while z >= first and deg[order[z]] > deg[y]:
                    order[z + 1] = order[z]
                    z -= 1
                order[z + 1] = y
    return order[::-1].copy()


def _last_safe_step(start: int, thresholds: np.ndarray, bound) -> int:
    """Largest b > start such that thresholds[j] > bound(j) for every j in start+1 .. b-1.

    ``start`` is a step already known to have a zero split variable; ``bound`` maps an
    array of step indices to bounds on the largest split-variable term at those steps.
    """
    js = np.arange(start + 1, len(thresholds))
    if len(js) == 0:
        return start + 1
    unsafe = np.flatnonzero(thresholds[js] <= bound(js))
    return int(js[unsafe[0]]) if len(unsafe) else len(thresholds)


@njit(cache=True)
def _edge_sq(x, src, dst, weight):
    """Squared norm of x[src] - weight * x[dst] per edge (x is (N, C))."""
    out = np.empty(len(src))
    for e in range(len(src)):
        acc = 0.0
        for c in range(x.shape[1]):
            d = x[src[e], c] - weight[e] * x[dst[e], c]
            acc += d * d
        out[e] = acc
    return out


@njit(cache=True)
def _transpose_kept(x, src, dst, weight, keep, base):
    """A^T theta with theta_e = x[src] - weight * x[dst] on kept edges, else 0, added to ``base``."""
    out = base.copy()
    for e in range(len(src)):
        if keep[e]:
            i, j = src[e], dst[e]
            for c in range(x.shape[1]):
                d = x[i, c] - weight[e] * x[j, c]
                out[i, c] += d
                out[j, c] -= weight[e] * d
    return out


@njit(cache=True)
def _group_stats(x, edge_sq, src, groups, ngroups):
    """Per group: edge energy (sum), largest edge term, and radius of the rows about their mean."""
    energy = np.zeros(ngroups)
    largest = np.zeros(ngroups)
    for e in range(len(src)):
        g = groups[src[e]]
        energy[g] += edge_sq[e]
        largest[g] = max(largest[g], edge_sq[e])
    count = np.zeros(ngroups)
    mean = np.zeros((ngroups, x.shape[1]))
    for i in range(x.shape[0]):
        count[groups[i]] += 1.0
        for c in range(x.shape[1]):
            mean[groups[i], c] += x[i, c]
    radius = np.zeros(ngroups)
    for i in range(x.shape[0]):
        g = groups[i]
        acc = 0.0
        for c in range(x.shape[1]):
            d = x[i, c] - mean[g, c] / count[g]
            acc += d * d
        radius[g] = max(radius[g], np.sqrt(acc))
    return energy, np.sqrt(largest), radius


@njit(cache=True)
def _edge_terms(points, normals, src, dst):
    """c_e = n_i . n_j and d0_e = n_i . (p_i - p_j) for every edge (i, j)."""
    c = np.empty(len(src))
    d0 = np.empty(len(src))
    for e in range(len(src)):
        i, j = src[e], dst[e]
        c[e] = normals[i, 0] * normals[j, 0] + normals[i, 1] * normals[j, 1] + normals[i, 2] * normals[j, 2]
        d0[e] = (normals[i, 0] * (points[i, 0] - points[j, 0]) + normals[i, 1] * (points[i, 1] - points[j, 1])
                 + normals[i, 2] * (points[i, 2] - points[j, 2]))
    return c, d0


@njit(cache=True)
def _residual(t, d0, src, dst, c):
    """d0 + A t, A rows e_src - c e_dst."""
    r = np.empty(len(src))
    for e in range(len(src)):
        r[e] = d0[e] + t[src[e]] - c[e] * t[dst[e]]
    return r


@njit(cache=True)
def _at(v, src, dst, c, n):
    """A^T v."""
    out = np.zeros(n)
    for e in range(len(src)):
        out[src[e]] += v[e]
        out[dst[e]] -= c[e] * v[e]
    return out


def _unit_rows(u: np.ndarray) -> np.ndarray:
    return u / np.sqrt(np.einsum("ij,ij->i", u, u))[:, None]


def _normal_bound(u, betas, a, src, dst, groups, ngroups, scale, ones):
    """Bounds on max_e |D_e N_j|^2 for steps j > a + 1 (an array of j), from the iterate u = u(beta_a)."""
    energy, largest, radius = _group_stats(u, _edge_sq(u, src, dst, ones), src, groups, ngroups)

    def bound(js: np.ndarray) -> np.ndarray:
        # theta at step j is computed from the iterate u(beta_{j-1}).
        s = (betas[a] / betas[js - 1])[:, None]
        averaging = (s * largest + 2.0 * (1.0 - s) * radius) ** 2
        return np.max(scale * np.minimum(energy, averaging), axis=1)

    return bound


def smooth_normals(
    normals: np.ndarray, points: np.ndarray, src: np.ndarray, dst: np.ndarray, groups: np.ndarray,
    params: L0Params = L0Params(), blocks: BandedBlocks | None = None,
) -> tuple[np.ndarray, int]:
    """L0-smoothed unit normals (N, 3) over edges ``src -> dst`` and the number of solves.

    ``groups`` (N,) labels the regions, stored contiguously; no edge joins two of them.
    ``points`` only order the linear systems; ``blocks`` may carry that ordering in.

    Two certificates that the split variable stays zero, from an iterate u_a =
    (I + beta_a L)^-1 N0 (theta zero up to it), for the steps beta > beta_a:
    - energy: |D_e u(beta)|^2 <= u^T L u (beta) <= u_a^T L u_a (the energy only decreases);
    - averaging: u(beta) = s u_a + (1 - s) P u_a with s = beta_a / beta and P = (I + beta L)^-1,
      whose rows are non-negative and sum to one, so |D_e u(beta)| <= s max|D u_a| + 2 (1 - s) r_a,
      r_a the radius of the rows of u_a about their mean.
    Normalising rows at least rho = min_i m . n0_i long (m the mean normal) scales their
    difference by at most 1 / rho: |a - b|^2 = (|a| - |b|)^2 + 2 |a| |b| (1 - cos t)
    >= rho^2 |a/|a| - b/|b||^2.
    """
    n = len(normals)
    ngroups = int(groups.max()) + 1 if n else 0
    ones = np.ones(len(src))
    if blocks is None:
        blocks = BandedBlocks(src, dst, groups, points)
    system = blocks.solver(ones)
    betas = params.betas()
    thresholds = params.eta / betas
    mean = np.zeros((ngroups, 3))
    np.add.at(mean, groups, normals)
    mean /= np.maximum(np.linalg.norm(mean, axis=1, keepdims=True), 1e-300)
    rho = np.full(ngroups, np.inf)
    np.minimum.at(rho, groups, np.einsum("ij,ij->i", normals, mean[groups]))
    if np.any(rho <= 0):
        rho = np.where(rho > 0, rho, 0.0)
    scale = np.where(rho > 0, 1.0 / np.where(rho > 0, rho, 1.0) ** 2, np.inf)

    out, k, anchor = normals.copy(), 0, None
    while k < len(betas):
        keep = _edge_sq(out, src, dst, ones) >= thresholds[k]
        if keep.any():
            rhs = normals + betas[k] * _transpose_kept(out, src, dst, ones, keep, np.zeros_like(normals))
            out = _unit_rows(system.solve(betas[k], rhs))
            k, anchor = k + 1, None
            continue
        # theta_k is zero, so the next iterate is unit((I + beta_k L)^-1 N0); an anchor
        # certifies further steps, and one solve lands at the last certified one.
        b = k + 1 if anchor is None else _last_safe_step(k, thresholds, anchor)
        u = system.solve(betas[b - 1], normals)
        out = _unit_rows(u)
        anchor = _normal_bound(u, betas, b - 1, src, dst, groups, ngroups, scale, ones)
        k = b
    return out, system.solves


def reposition_points(
    points: np.ndarray, normals: np.ndarray, src: np.ndarray, dst: np.ndarray, groups: np.ndarray,
    params: L0Params = L0Params(), blocks: BandedBlocks | None = None,
) -> tuple[np.ndarray, int]:
    """Points (N, 3) moved along ``normals`` by the L0 repositioning, and the number of solves.

    While the split variable is zero the residual r(lambda) = (I + lambda A A^T)^-1 d0
    only shrinks as lambda grows, so its per-region energy certifies later steps.
    """
    n = len(points)
    ngroups = int(groups.max()) + 1 if n else 0
    c, d0 = _edge_terms(points, normals, src, dst)
    if blocks is None:
        blocks = BandedBlocks(src, dst, groups, points)
    system = blocks.solver(c)
    lambdas = params.lambdas()
    thresholds = params.delta_m2 / lambdas
    edge_group = groups[src]
    t, k, energy = np.zeros(n), 0, None
    while k < len(lambdas):
        r = _residual(t, d0, src, dst, c)
        keep = r * r >= thresholds[k]
        if keep.any():
            t = system.solve(lambdas[k], lambdas[k] * _at(np.where(keep, r, 0.0) - d0, src, dst, c, n))
            k, energy = k + 1, None
            continue
        b = k + 1 if energy is None else _last_safe_step(k, thresholds, lambda js, e=energy: e)
        t = system.solve(lambdas[b - 1], -lambdas[b - 1] * _at(d0, src, dst, c, n))
        r = _residual(t, d0, src, dst, c)
        energy = float(np.max(np.bincount(edge_group, weights=r * r, minlength=ngroups)))
        k = b
    return points + t[:, None] * normals, system.solves


# The paper's equations as written, with dense matrices and every step of the
# schedule: the reference for the tests and the baseline of the benchmark.


def smooth_normals_dense(normals: np.ndarray, idx: np.ndarray, params: L0Params = L0Params()) -> np.ndarray:
    """Eq. (7)-(8) on the stacked 3N vector with selection matrices C_j, one per neighbour rank."""
    n, k = idx.shape
    eye3n = np.eye(3 * n)
    a_mats = []
    for j in range(1, k):
        c_j = np.zeros((n, n))
        c_j[np.arange(n), idx[:, j]] = 1.0
        a_mats.append(eye3n - np.kron(c_j, np.eye(3)))
    ata = sum(a.T @ a for a in a_mats)
    n0 = normals.reshape(-1)
    vec = n0.copy()
    for beta in params.betas():
        rhs = n0.copy()
        for a in a_mats:
            diff = (a @ vec).reshape(n, 3)
            keep = np.einsum("ij,ij->i", diff, diff) >= params.eta / beta
            rhs += beta * a.T @ np.where(keep[:, None], diff, 0.0).reshape(-1)
        mat = np.linalg.solve(eye3n + beta * ata, rhs).reshape(n, 3)
        vec = (mat / np.linalg.norm(mat, axis=1, keepdims=True)).reshape(-1)
    return vec.reshape(n, 3)


def reposition_points_dense(
    points: np.ndarray, normals: np.ndarray, idx: np.ndarray, params: L0Params = L0Params()
) -> np.ndarray:
    """Eq. (9)-(12) with a dense A and a dense solve at every step."""
    src, dst = edges_from_knn(idx)
    n = len(points)
    c = np.einsum("ij,ij->i", normals[src], normals[dst])
    d0 = np.einsum("ij,ij->i", normals[src], points[src] - points[dst])
    a = np.zeros((len(src), n))
    a[np.arange(len(src)), src] = 1.0
    a[np.arange(len(src)), dst] -= c
    t = np.zeros(n)
    for lam in params.lambdas():
        r = d0 + a @ t
        w = np.where(r * r >= params.delta_m2 / lam, r, 0.0)
        t = np.linalg.solve(np.eye(n) + lam * a.T @ a, lam * a.T @ (w - d0))
    return points + t[:, None] * normals
