"""Fitting k spheres to a link's surface points (steps 2-4 of :mod:`harness.sphere_fit`): seeds (principal-axis
quantiles, k-means++, the split of the k - 1 fit's largest sphere), Lloyd's k-means, radii that cover every point by
construction, Adam descent of the excess volume (Monte Carlo, a sigmoid per sphere), shrinking and pruning.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from .meshes import Mesh, inside_parts


def distances(points: np.ndarray, centres: np.ndarray) -> np.ndarray:
    return np.linalg.norm(points[:, None, :] - centres[None, :, :], axis=-1)


def _lloyd(points: np.ndarray, centres: np.ndarray, iters: int = 30) -> np.ndarray:
    centres = centres.copy()
    for _ in range(iters):
        near = np.argmin(distances(points, centres), axis=1)
        for j in range(len(centres)):
            if np.any(near == j):
                centres[j] = points[near == j].mean(axis=0)
    return centres


def _kmeanspp(points: np.ndarray, k: int, rng: np.random.Generator) -> np.ndarray:
    centres = [points[rng.integers(len(points))]]
    for _ in range(1, k):
        d2 = np.min(distances(points, np.array(centres)), axis=1) ** 2
        centres.append(points[rng.choice(len(points), p=d2 / d2.sum())])
    return np.array(centres)


def _axis_seeds(points: np.ndarray, k: int) -> np.ndarray:
    """k centres on the principal axis of the points, at the quantiles (i + 1/2) / k of their projections."""
    mean = points.mean(axis=0)
    axis = np.linalg.svd(points - mean, full_matrices=False)[2][0]
    proj = (points - mean) @ axis
    return mean + np.outer(np.quantile(proj, (np.arange(k) + 0.5) / k), axis)


def cover(points: np.ndarray, centres: np.ndarray, radii: np.ndarray) -> np.ndarray:
    """Radii that cover every point: each point goes to the sphere it lies deepest in (or nearest to covering
    it), each radius becomes the farthest of its points; a sphere given no point gets -inf (dropped)."""
    dist = distances(points, centres)
    owner = np.argmin(dist - radii[None, :], axis=1)  # a dropped sphere (-inf) owns nothing
    out = np.full(len(centres), -np.inf)
    np.maximum.at(out, owner, dist[np.arange(len(points)), owner])
    return out


def _exclusive(dist: np.ndarray, radii: np.ndarray, j: int) -> np.ndarray:
    """Points no sphere other than j covers (those j must cover)."""
    others = np.delete(dist - radii[None, :], j, axis=1)
    return np.all(others > 0.0, axis=1) if others.shape[1] else np.ones(len(dist), dtype=bool)


def shrink(points: np.ndarray, centres: np.ndarray, radii: np.ndarray) -> np.ndarray:
    """Each radius, largest first, down to the farthest point only it covers; a sphere left with none gets -inf.
    Every point covered before stays covered."""
    radii = radii.copy()
    dist = distances(points, centres)
    for j in np.argsort(-radii):
        if not np.isfinite(radii[j]):
            continue
        own = _exclusive(dist, radii, j)
        radii[j] = dist[own, j].max() if np.any(own) else -np.inf
    return radii


class MonteCarlo(NamedTuple):
    """Fixed uniform samples in a box [lo, hi], with whether each lies inside the link's geometry."""

    samples: np.ndarray
    inside: np.ndarray
    sample_volume_m3: float  # the box's volume over the number of samples drawn
    lo: np.ndarray
    hi: np.ndarray

    def outside_only(self) -> MonteCarlo:
        """The samples outside the geometry, each still worth the same volume (all the excess volume needs)."""
        keep = ~self.inside
        return self._replace(samples=self.samples[keep], inside=self.inside[keep])

    def contains(self, centres: np.ndarray, radii: np.ndarray) -> bool:
        """Whether every sphere lies inside the box (outside it, volume would go uncounted)."""
        live = np.isfinite(radii)
        c, r = centres[live], radii[live, None]
        return bool(np.all(c - r >= self.lo) and np.all(c + r <= self.hi))

    def volumes(self, centres: np.ndarray, radii: np.ndarray) -> tuple[float, float, float]:
        """(union, excess, uncovered) [m^3]: inside the spheres; inside them and outside the geometry; inside the
        geometry and outside them."""
        live = np.isfinite(radii)
        d2 = np.sum((self.samples[:, None, :] - centres[None, live, :]) ** 2, axis=-1)
        in_union = np.any(d2 <= radii[None, live] ** 2, axis=1)
        return (np.count_nonzero(in_union) * self.sample_volume_m3,
                np.count_nonzero(in_union & ~self.inside) * self.sample_volume_m3,
                np.count_nonzero(self.inside & ~in_union) * self.sample_volume_m3)

    def excess(self, centres: np.ndarray, radii: np.ndarray) -> float:
        return self.volumes(centres, radii)[1]

    def excess_gradient(self, centres: np.ndarray, radii: np.ndarray, tau_m: float):
        """The excess volume [m^3] and the gradient of its smoothed form (each sphere's indicator a sigmoid of
        (r - d) / tau, the union's 1 - prod (1 - s_k)) with respect to the centres (k, 3) and the radii (k,)."""
        live = np.isfinite(radii)
        diff = self.samples[:, None, :] - centres[None, :, :]  # (n, k, 3)
        d = np.linalg.norm(diff, axis=-1)
        excess = np.count_nonzero(np.any(d <= radii[None, :], axis=1) & ~self.inside) * self.sample_volume_m3
        z = (np.where(live, radii, 0.0)[None, :] - d) / tau_m
        s = 1.0 / (1.0 + np.exp(-np.clip(z, -40.0, 40.0)))
        s[:, ~live] = 0.0
        free = 1.0 - s
        prefix = np.cumprod(np.concatenate([np.ones((len(s), 1)), free[:, :-1]], axis=1), axis=1)
        others_free = prefix * _suffix_products(free)  # product over the other spheres of (1 - s)
        g = (~self.inside)[:, None] * others_free * s * free * (self.sample_volume_m3 / tau_m)
        d_r = g.sum(axis=0)
        d_c = np.einsum("nk,nki->ki", g / np.maximum(d, 1e-12), diff)
        d_r[~live] = 0.0
        d_c[~live] = 0.0
        return excess, d_c, d_r


def _suffix_products(free: np.ndarray) -> np.ndarray:
    """Per column k, the product of the columns after k (1 for the last)."""
    out = np.ones_like(free)
    for j in range(free.shape[1] - 2, -1, -1):
        out[:, j] = out[:, j + 1] * free[:, j + 1]
    return out


def box_of(centres: np.ndarray, radii: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    live = np.isfinite(radii)
    return (centres[live] - radii[live, None]).min(axis=0), (centres[live] + radii[live, None]).max(axis=0)


def monte_carlo(parts: list[Mesh], lo: np.ndarray, hi: np.ndarray, n: int, rng: np.random.Generator,
                 pad_m: float = 0.0) -> MonteCarlo:
    lo, hi = lo - pad_m, hi + pad_m
    samples = lo + rng.random((n, 3)) * (hi - lo)
    return MonteCarlo(samples, inside_parts(parts, samples), float(np.prod(hi - lo)) / n, lo, hi)


def descend(points: np.ndarray, mc: MonteCarlo, centres: np.ndarray, steps: int, lr_m: float, tau_m: float):
    """Step 3: gradient descent (Adam) of the excess volume over the centres, the radii set by :func:`cover`
    after every step, so every point stays covered. d excess / d c_k counts the radius's change through the
    farthest point it covers: dr_k/dc_k = (c_k - p_far) / r_k. Returns the best (centres, radii, excess)."""
    radii = cover(points, centres, np.zeros(len(centres)))  # zeros: each point to its nearest centre
    best = (np.inf, centres.copy(), radii.copy())
    m, v = np.zeros_like(centres), np.zeros_like(centres)
    for t in range(1, steps + 2):
        value, d_c, d_r = mc.excess_gradient(centres, radii, tau_m)
        if value < best[0] and mc.contains(centres, radii):
            best = (value, centres.copy(), radii.copy())
        if t > steps:
            break
        dist = distances(points, centres)
        owner = np.argmin(dist - radii[None, :], axis=1)
        for j in np.flatnonzero(np.isfinite(radii)):
            mine = np.flatnonzero(owner == j)
            if len(mine) == 0:
                continue
            far = points[mine[np.argmax(dist[mine, j])]]
            d_c[j] += d_r[j] * (centres[j] - far) / max(radii[j], 1e-12)
        m = 0.9 * m + 0.1 * d_c
        v = 0.999 * v + 0.001 * d_c**2
        step = lr_m * 0.5 * (1 + np.cos(np.pi * t / steps)) + 0.02 * lr_m
        centres = centres - step * (m / (1 - 0.9**t)) / (np.sqrt(v / (1 - 0.999**t)) + 1e-30)
        radii = cover(points, centres, radii)
    return best[1], best[2], best[0]


def _split_seed(points: np.ndarray, previous: np.ndarray) -> np.ndarray:
    """The previous spheres' centres plus one: the largest sphere's points split in two along their principal
    axis (its centre replaced by the two halves' means)."""
    centres, radii = previous[:, :3], previous[:, 3]
    owner = np.argmin(distances(points, centres) - radii[None, :], axis=1)
    j = int(np.argmax(radii))
    mine = points[owner == j]
    halves = _lloyd(mine, _axis_seeds(mine, 2), iters=10)
    return np.concatenate([np.delete(centres, j, axis=0), halves])


def fit_link(parts: list[Mesh], k: int, fit_points: np.ndarray, cover_points: np.ndarray,
             rng: np.random.Generator, restarts: int, mc_samples: int, steps: int,
             previous: np.ndarray | None = None) -> np.ndarray:
    """At most k spheres (n <= k, 4) [x, y, z, r] covering every point of ``cover_points``; ``previous`` (the fit
    with k - 1) is split for one more seed and is itself a candidate, so more spheres never fit worse."""
    seeds = [_axis_seeds(fit_points, k)] + [_kmeanspp(fit_points, k, rng) for _ in range(restarts)]
    if previous is not None:
        seeds.append(_split_seed(fit_points, previous))
    candidates = [] if previous is None else [(previous[:, :3], previous[:, 3])]
    boxes = []
    for seed in seeds:
        centres = _lloyd(fit_points, seed)
        radii = cover(fit_points, centres, np.zeros(len(centres)))
        scale = float(np.mean(radii[np.isfinite(radii)]))
        mc = monte_carlo(parts, *box_of(centres, radii), mc_samples, rng, pad_m=0.2 * scale).outside_only()
        c, r, _ = descend(fit_points, mc, centres, steps, lr_m=0.05 * scale, tau_m=0.02 * scale)
        live = np.isfinite(r)
        c, r = c[live], r[live]
        candidates.append((c, shrink(cover_points, c, cover(cover_points, c, r))))
        boxes.append(box_of(*candidates[-1]))
    # compare every candidate on one set of samples around them all
    lo = np.min([b[0] for b in boxes] + [box_of(*c)[0] for c in candidates], axis=0)
    hi = np.max([b[1] for b in boxes] + [box_of(*c)[1] for c in candidates], axis=0)
    pad = 0.1 * max(float(np.max(r[np.isfinite(r)])) for _, r in candidates)  # room for prune() to grow spheres
    judge = monte_carlo(parts, lo, hi, 2 * mc_samples, rng, pad_m=pad).outside_only()
    c, r = min((prune(cover_points, judge, *cr) for cr in candidates), key=lambda cr: judge.excess(*cr))
    live = np.isfinite(r)
    return np.column_stack([c[live], r[live]])


def prune(points: np.ndarray, mc: MonteCarlo, centres: np.ndarray, radii: np.ndarray, slack: float = 0.01):
    """Drop spheres while dropping one (the others growing to cover its points, then shrinking) adds at most
    ``slack`` (1 %) to the excess volume: a sphere that alone covers only a sliver is not worth its cost."""
    live = np.isfinite(radii)
    centres, radii = centres[live], radii[live]
    value = mc.excess(centres, radii)
    improved = True
    while improved and len(radii) > 1:
        improved = False
        for j in np.argsort(radii):
            c = np.delete(centres, j, axis=0)
            r = shrink(points, c, cover(points, c, np.delete(radii, j)))
            v = mc.excess(c, r) if mc.contains(c, r) else np.inf
            if v <= value * (1 + slack) and np.all(np.isfinite(r)):
                centres, radii, value, improved = c, r, v, True
                break
    return centres, radii
