"""The FR3 self-collision model of the paper's section III-D.3 (eq. 34): exact labels and the learned classifier.

* :class:`CollisionChecker` labels a configuration by exact distances between the link collision shapes of
  ``panda_collision.urdf`` (Pinocchio + coal), leaving out same-link pairs and the pairs ``panda.srdf`` disables.
* :class:`SelfCollisionNet` is the network the solver evaluates per predicted state: joint angles -> two fully
  connected layers -> softmax over (free, colliding). Its weights ship inside the package
  (``shared/data/self_collision.npz``) and are retrained by ``scripts/train_self_collision.py``.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from shared.errors import ModelError
from shared.robot_model import RobotModel

WEIGHTS_PATH = Path(__file__).resolve().parent / "data" / "self_collision.npz"


class CollisionChecker:
    """Exact self-collision distance of an arm (the FR3 by default; negative = penetration) from Pinocchio and coal,
    over the link pairs on different joints that the arm does not ignore (Arm.ignored_collision_pairs)."""

    def __init__(self, model: RobotModel | None = None) -> None:
        import pinocchio as pin

        self._pin = pin
        self.model = model or RobotModel()
        self.pm = self.model.pinocchio_model()
        self.pd = self.pm.createData()
        self.gm = pin.buildGeomFromUrdfString(self.pm, self.model.urdf, pin.GeometryType.COLLISION)
        disabled = {frozenset(p) for p in self.model.ignored_collision_pairs()}
        links = [self.pm.frames[g.parentFrame].name for g in self.gm.geometryObjects]
        self.gm.addAllCollisionPairs()
        keep = [cp for cp in self.gm.collisionPairs if links[cp.first] != links[cp.second]
                and frozenset((links[cp.first], links[cp.second])) not in disabled]
        self.gm.removeAllCollisionPairs()
        for cp in keep:
            self.gm.addCollisionPair(cp)
        self.link_pairs = sorted({tuple(sorted((links[cp.first], links[cp.second]))) for cp in keep})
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
    metrics: dict

    @property
    def hidden(self) -> int:
        return self.w1.shape[1]

    @classmethod
    def load(cls, path: str | Path = WEIGHTS_PATH) -> SelfCollisionNet:
        """Load shipped or retrained weights; a missing or malformed file is a ModelError."""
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
