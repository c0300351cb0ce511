"""The self-collision model of the paper's section III-D.3 (eq. 34) for any arm of ``shared.arms.arms`` that has
collision shapes: exact labels and the learned classifier.

* :class:`CollisionChecker` labels a configuration by exact signed distances between the arm's link collision
  shapes (Pinocchio + coal): the FR3's primitives of ``panda_collision.urdf``, the convex hulls of the UR5's
  collision meshes (what MuJoCo collides). It leaves out pairs on one link or one joint, adjacent links (on joints
  one apart in the tree) and the pairs the arm ignores (``Arm.ignored_collision_pairs``: its SRDF's).
* :class:`SelfCollisionNet` is the network the solver evaluates per predicted state: joint angles -> two fully
  connected layers -> softmax over (free, colliding). Each arm's weights ship inside the package
  (:func:`weights_path`: ``shared/data/self_collision.npz`` for the FR3, ``shared/data/<arm>_self_collision.npz``
  for the others) and are retrained by ``scripts/train_self_collision.py --arm <arm>``.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from shared.errors import ModelError
from shared.arms.fr3 import FR3

DATA_DIR = Path(__file__).resolve().parent / "data"
WEIGHTS_PATH = DATA_DIR / "self_collision.npz"  # the FR3's (the first arm's file kept its name)


def weights_path(arm: str = "fr3") -> Path:
    """The weights file of arm ``arm`` (a name of ``shared.arms.arms``): its arm file's derived.self_collision, else
    ``shared/data/<arm>_self_collision.npz`` (where ``scripts/train_self_collision.py`` writes by default); whether
    it exists is load's check."""
    if not isinstance(arm, str) or not arm or not arm.isidentifier():
        raise ModelError(f"invalid arm name {arm!r} for a self-collision weights file: expected a name of "
                         "shared.arms.arms")
    from shared.arms import arms

    declared = arms[arm].derived_path("self_collision") if arm in arms else None
    return declared or (WEIGHTS_PATH if arm == "fr3" else DATA_DIR / f"{arm}_self_collision.npz")


class CollisionChecker:
    """Exact self-collision distance of an arm (the FR3 by default; negative = penetration) from Pinocchio and coal.

    Shapes: the URDF's collision elements, each mesh replaced by its convex hull. MuJoCo collides a mesh as its
    convex hull, and coal's signed distance needs convex shapes (between two triangle meshes it reports no
    penetration depth, so overlapping meshes would read as touching, not colliding). Primitives stay as they are.

    Pairs checked: every pair of shapes except those on the same link or on the same joint, adjacent links (their
    joints one apart in the kinematic tree: what MuJoCo's parent filter leaves out, e.g. a link fixed to the last
    link and the link before it) and the link pairs the arm ignores (Arm.ignored_collision_pairs)."""

    def __init__(self, model=None) -> None:
        import pinocchio as pin

        self._pin = pin
        self.model = model or FR3()
        self.pm = self.model.pinocchio_model()
        self.pd = self.pm.createData()
        self.gm = pin.buildGeomFromUrdfString(self.pm, self.model.urdf, pin.GeometryType.COLLISION)
        for g in self.gm.geometryObjects:
            if hasattr(g.geometry, "buildConvexHull"):  # a triangle mesh (BVH model): its convex hull (qhull)
                g.geometry.buildConvexHull(True, "Qt")
                g.geometry = g.geometry.convex
        disabled = {frozenset(p) for p in self.model.ignored_collision_pairs()}
        links = [self.pm.frames[g.parentFrame].name for g in self.gm.geometryObjects]
        joints = [g.parentJoint for g in self.gm.geometryObjects]
        parents = list(self.pm.parents)

        def adjacent(a: int, b: int) -> bool:
            return joints[a] == joints[b] or parents[joints[a]] == joints[b] or parents[joints[b]] == joints[a]

        self.gm.addAllCollisionPairs()
        keep = [(cp.first, cp.second) for cp in self.gm.collisionPairs]  # indices, copied before the pairs go
        keep = [(a, b) for a, b in keep if links[a] != links[b] and not adjacent(a, b)
                and frozenset((links[a], links[b])) not in disabled]
        if not keep:
            raise ModelError(f"the {type(self.model).__name__} model has no pair of collision shapes to check (a "
                             "self-collision check needs the URDF's collision elements)")
        self.gm.removeAllCollisionPairs()
        for a, b in keep:
            self.gm.addCollisionPair(pin.CollisionPair(a, b))
        self.link_pairs = sorted({tuple(sorted((links[a], links[b]))) for a, b in keep})
        self.shape_pairs = len(keep)
        self.gd = self.gm.createData()

    def distance(self, q: np.ndarray) -> float:
        """Smallest signed distance [m] over the checked pairs (< 0: the shapes overlap)."""
        self._pin.computeDistances(self.pm, self.pd, self.gm, self.gd, np.asarray(q, dtype=np.float64))
        return min(r.min_distance for r in self.gd.distanceResults)

    def distances(self, qs: np.ndarray) -> np.ndarray:
        return np.array([self.distance(q) for q in qs])


@dataclass(frozen=True)
class SelfCollisionNet:
    """x = (q - mid) / half; h = relu(x W1 + b1); p = softmax(h W2 + b2)[1]; colliding when p >= threshold."""

    w1: np.ndarray  # (dof, hidden)
    b1: np.ndarray  # (hidden,)
    w2: np.ndarray  # (hidden, 2)
    b2: np.ndarray  # (2,)
    q_mid: np.ndarray  # (dof,) input normalisation
    q_half: np.ndarray  # (dof,)
    threshold: float  # decision threshold on p(colliding), calibrated for recall
    metrics: dict  # the quality table and how it was trained (scripts/train_self_collision.py); "arm" when recorded

    @property
    def hidden(self) -> int:
        return self.w1.shape[1]

    @classmethod
    def load(cls, path: str | Path = WEIGHTS_PATH) -> SelfCollisionNet:
        """Load shipped or retrained weights (the FR3's by default; ``weights_path(arm)`` for another arm's); a
        missing or malformed file is a ModelError."""
        try:
            with np.load(path, allow_pickle=False) as f:
                net = cls(w1=f["w1"], b1=f["b1"], w2=f["w2"], b2=f["b2"], q_mid=f["q_mid"], q_half=f["q_half"],
                          threshold=float(f["threshold"]), metrics=json.loads(str(f["metrics"])))
        except (OSError, KeyError, ValueError) as exc:
            raise ModelError(f"cannot load the self-collision network from {path}: {exc}; retrain it with "
                             "scripts/train_self_collision.py") from exc
        if net.w1.shape[0] != len(net.q_mid) or net.w2.shape != (net.hidden, 2):
            raise ModelError(f"self-collision network in {path} has inconsistent shapes")
        return net

    def save(self, path: str | Path) -> None:
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        np.savez(path, w1=self.w1, b1=self.b1, w2=self.w2, b2=self.b2, q_mid=self.q_mid, q_half=self.q_half,
                 threshold=np.float64(self.threshold), metrics=json.dumps(self.metrics))

    def probability(self, q: np.ndarray) -> np.ndarray:
        """p(colliding) for configurations q (..., dof): the NumPy forward pass."""
        x = (np.asarray(q, dtype=np.float64) - self.q_mid) / self.q_half
        h = np.maximum(x @ self.w1 + self.b1, 0.0)
        logits = h @ self.w2 + self.b2
        return 1.0 / (1.0 + np.exp(logits[..., 0] - logits[..., 1]))  # softmax, second class

    def colliding(self, q: np.ndarray) -> np.ndarray:
        return self.probability(q) >= self.threshold
