"""Eq. 34's self-collision network for an arm (paper section III-D.3), trained in NumPy: labelled data, training,
the recall threshold and the held-out measurement.

The network and its file are shared.self_collision.SelfCollisionNet's (joint angles -> Linear(dof, H) -> ReLU ->
Linear(H, 2) -> softmax over (free, colliding)), so the solver's eq. 34 kernel (solver_side/kernels/
self_collision.py) evaluates it unchanged. ``scripts/train_self_collision.py`` trains the same network with PyTorch
(``--trainer torch``, the shipped networks) or with :func:`train_numpy` here; both share the data, the threshold and
the measurement below.

1. Data (:func:`sample_sets`): configurations uniform within the limits, plus as many near the collision boundary
   (uniform samples within ``near_m`` of contact, perturbed by N(0, ``perturb_rad``)), each labelled by the exact
   signed distance of the link collision shapes (shared.self_collision.CollisionChecker: Pinocchio + coal, meshes
   as their convex hulls, what MuJoCo collides): colliding when < 0.
2. Training (:func:`train_numpy`): cross-entropy weighted ``class_weight``:1 towards colliding, Adam on
   mini-batches, the learning rate on a cosine schedule over the epochs, fixed seeds.
3. Threshold (:func:`calibrate`): the largest p(colliding) threshold that keeps the colliding class's recall at or
   above the target on the uniform part of a validation split.
4. Measurement (:func:`metrics`) on held-out sets drawn with another seed.
"""

from __future__ import annotations

import math
import multiprocessing as mp
import platform
import time
from typing import Callable, NamedTuple

import numpy as np

from shared.errors import ModelError
from shared.self_collision import CollisionChecker, SelfCollisionNet

LABEL = ("colliding when the exact signed distance between two checked collision shapes (meshes as their convex "
         "hulls) < 0 (Pinocchio + coal)")


class NetSettings(NamedTuple):
    """How the network is trained (simppi-arm's flags of the same names)."""

    samples: int = 50_000  # uniform training configurations (as many again near the boundary)
    test_samples: int = 20_000  # held-out uniform configurations (as many again near the boundary)
    hidden: int = 128  # hidden units (the shipped networks': 128)
    epochs: int = 60
    batch: int = 512
    lr: float = 3e-3  # Adam's initial learning rate
    class_weight: float = 3.0  # cross-entropy weight of the colliding class (the free class: 1)
    recall: float = 0.993  # validation recall the threshold keeps
    seed: int = 0
    near_m: float = 0.05  # [m] the boundary set's uniform samples within this of contact
    perturb_rad: float = 0.05  # [rad] ... perturbed by N(0, this)


# ----------------------------------------------------------------------------------------------------------------
# labels

_checker: CollisionChecker | None = None


def build_arm(ref):
    """The arm of ``ref``: a shared.arms.arm_file.ArmFile (built as it is, registered or not) or (name, arm file path)
    of the registry (the path registered first where given)."""
    from shared.arms.arm_file import ArmFile
    from shared.arms.urdf_arm import UrdfArm

    if isinstance(ref, ArmFile):
        return UrdfArm(arm_file=ref)
    from shared.arms import arms, register_arm_file

    name, path = ref
    if path:
        register_arm_file(path)
    return arms[name].model()


def _init_worker(ref) -> None:
    global _checker
    _checker = CollisionChecker(build_arm(ref))


def _distances(qs: np.ndarray) -> np.ndarray:
    return _checker.distances(qs)


class Labeller:
    """Exact signed distances of configurations, in ``workers`` processes (1: in this one). A context manager."""

    def __init__(self, ref, workers: int = 1, progress: Callable | None = None) -> None:
        self.ref, self.workers, self.progress = ref, max(1, int(workers)), progress
        self._pool = None
        self._checker = None

    def __enter__(self) -> Labeller:
        if self.workers > 1:
            self._pool = mp.get_context("spawn").Pool(self.workers, initializer=_init_worker, initargs=(self.ref,))
        else:
            self._checker = CollisionChecker(build_arm(self.ref))
        return self

    def __exit__(self, *exc) -> None:
        if self._pool is not None:
            self._pool.close()
            self._pool.join()
            self._pool = None

    def __call__(self, qs: np.ndarray, desc: str = "") -> np.ndarray:
        chunks = np.array_split(qs, max(1, len(qs) // 2000))
        if self._pool is None:
            parts = (self._checker.distances(c) for c in chunks)
        else:
            parts = self._pool.imap(_distances, chunks)
        if self.progress is not None:
            parts = self.progress(parts, total=len(chunks), desc=desc)
        return np.concatenate(list(parts))


class LabelledSets(NamedTuple):
    q_uniform: np.ndarray  # (n, dof) [rad]
    d_uniform: np.ndarray  # (n,) exact signed distance [m]
    q_boundary: np.ndarray
    d_boundary: np.ndarray


def sample_sets(label: Callable, lower: np.ndarray, upper: np.ndarray, n: int, seed: int, tag: str,
                near_m: float = 0.05, perturb_rad: float = 0.05) -> LabelledSets:
    """n configurations uniform within [lower, upper] and n near the boundary, with their exact distances."""
    rng = np.random.default_rng(seed)
    q_uniform = rng.uniform(lower, upper, size=(n, len(lower)))
    d_uniform = label(q_uniform, f"{tag} uniform")
    near = q_uniform[np.abs(d_uniform) < near_m]
    if len(near) == 0:
        raise ModelError(f"none of {n} uniform configurations lies within {near_m} m of a self-collision: no "
                         "boundary to learn (more samples, or an arm whose links cannot meet)")
    picks = near[rng.integers(0, len(near), n)]
    q_boundary = np.clip(picks + rng.normal(0.0, perturb_rad, picks.shape), lower, upper)
    d_boundary = label(q_boundary, f"{tag} boundary")
    return LabelledSets(q_uniform, d_uniform, q_boundary, d_boundary)


# ----------------------------------------------------------------------------------------------------------------
# the network


def untrained_network(dof: int, hidden: int, lower: np.ndarray, upper: np.ndarray, seed: int) -> SelfCollisionNet:
    """The network before training: each layer's weights and biases uniform in +-1/sqrt(fan_in) (PyTorch's
    nn.Linear default), the input normalisation of the limits, threshold 0.5."""
    rng = np.random.default_rng(seed)
    a1, a2 = 1.0 / math.sqrt(dof), 1.0 / math.sqrt(hidden)
    mid, half = (upper + lower) / 2.0, (upper - lower) / 2.0
    return SelfCollisionNet(w1=rng.uniform(-a1, a1, (dof, hidden)), b1=rng.uniform(-a1, a1, hidden),
                            w2=rng.uniform(-a2, a2, (hidden, 2)), b2=rng.uniform(-a2, a2, 2),
                            q_mid=np.asarray(mid, dtype=np.float64), q_half=np.asarray(half, dtype=np.float64),
                            threshold=0.5, metrics={})


def loss_and_gradient(params: list[np.ndarray], x: np.ndarray, y: np.ndarray, weight: np.ndarray):
    """The weighted cross-entropy of (w1, b1, w2, b2) on inputs x (n, dof) with labels y (n,) in {0, 1}
    (sum_i weight[y_i] (-log p_i[y_i]) / sum_i weight[y_i], PyTorch's weighted mean) and its gradient."""
    w1, b1, w2, b2 = params
    z = x @ w1 + b1
    h = np.maximum(z, 0.0)
    logits = h @ w2 + b2
    logits = logits - logits.max(axis=1, keepdims=True)
    p = np.exp(logits)
    p /= p.sum(axis=1, keepdims=True)
    w = weight[y]
    total = w.sum()
    n = len(y)
    loss = float(np.sum(w * -np.log(np.maximum(p[np.arange(n), y], 1e-300))) / total)
    g_logits = p.copy()
    g_logits[np.arange(n), y] -= 1.0
    g_logits *= (w / total)[:, None]
    g_h = g_logits @ w2.T
    g_z = g_h * (z > 0.0)
    return loss, [x.T @ g_z, g_z.sum(axis=0), h.T @ g_logits, g_logits.sum(axis=0)]


def train_numpy(q: np.ndarray, colliding: np.ndarray, lower: np.ndarray, upper: np.ndarray,
                settings: NetSettings | None = None, log: Callable[[str], None] | None = None) -> SelfCollisionNet:
    """Step 2: the network fitted to (q, colliding) by Adam (beta 0.9 / 0.999) on shuffled mini-batches of
    ``settings.batch``, the learning rate lr * (1 + cos(pi e / epochs)) / 2 in epoch e (PyTorch's cosine annealing,
    stepped per epoch), from :func:`untrained_network` (seed ``settings.seed``); threshold 0.5."""
    st = settings or NetSettings()
    net = untrained_network(q.shape[1], st.hidden, lower, upper, st.seed)
    x = (np.asarray(q, dtype=np.float64) - net.q_mid) / net.q_half
    y = np.asarray(colliding, dtype=np.int64)
    weight = np.array([1.0, st.class_weight])
    params = [net.w1.copy(), net.b1.copy(), net.w2.copy(), net.b2.copy()]
    m = [np.zeros_like(p) for p in params]
    v = [np.zeros_like(p) for p in params]
    rng = np.random.default_rng(st.seed + 1)
    t = 0
    for epoch in range(st.epochs):
        lr = st.lr * 0.5 * (1.0 + math.cos(math.pi * epoch / st.epochs))
        order = rng.permutation(len(x))
        losses = []
        for i in range(0, len(x), st.batch):
            batch = order[i:i + st.batch]
            loss, grads = loss_and_gradient(params, x[batch], y[batch], weight)
            losses.append(loss)
            t += 1
            for p, g, mk, vk in zip(params, grads, m, v, strict=True):
                mk *= 0.9
                mk += 0.1 * g
                vk *= 0.999
                vk += 0.001 * g * g
                p -= lr * (mk / (1 - 0.9**t)) / (np.sqrt(vk / (1 - 0.999**t)) + 1e-8)
        if log is not None and (epoch + 1) % max(1, st.epochs // 4) == 0:
            log(f"epoch {epoch + 1}/{st.epochs}: loss {np.mean(losses):.4f}")
    w1, b1, w2, b2 = params
    return SelfCollisionNet(w1=w1, b1=b1, w2=w2, b2=b2, q_mid=net.q_mid, q_half=net.q_half, threshold=0.5,
                            metrics={})


def calibrate(net: SelfCollisionNet, q: np.ndarray, colliding: np.ndarray, recall: float) -> SelfCollisionNet:
    """Step 3: the largest threshold keeping the recall of the colliding class >= ``recall`` on (q, colliding)."""
    p = net.probability(q[colliding])
    if len(p) == 0:
        raise ModelError("no colliding configuration in the validation set: the threshold cannot be set (more "
                         "samples)")
    threshold = float(np.quantile(p, 1.0 - recall, method="lower"))
    return SelfCollisionNet(**{**net.__dict__, "threshold": threshold})


def metrics(net: SelfCollisionNet, q: np.ndarray, d: np.ndarray) -> dict:
    """Step 4: recall, precision of the colliding class and accuracy of ``net`` against exact distances d."""
    pred = net.colliding(q)
    truth = d < 0.0
    tp = int(np.sum(pred & truth))
    return {"samples": int(len(q)), "colliding_fraction": round(float(truth.mean()), 4),
            "recall_colliding": round(tp / max(1, int(truth.sum())), 4),
            "precision_colliding": round(tp / max(1, int(pred.sum())), 4),
            "accuracy": round(float(np.mean(pred == truth)), 4)}


class TrainedNetwork(NamedTuple):
    net: SelfCollisionNet  # with its metrics (the record the file keeps)
    seconds: float


def train_arm_network(ref, name: str, settings: NetSettings | None = None, workers: int = 1,
                      log: Callable[[str], None] | None = None, command: str = "") -> TrainedNetwork:
    """Steps 1-4 for the arm of ``ref`` (:func:`build_arm`), named ``name`` (recorded as the file's "arm", which the
    solver checks), with the NumPy trainer: the network with its record."""
    t0 = time.monotonic()
    arm = build_arm(ref)
    try:
        checker = CollisionChecker(arm)
    except ModelError as exc:
        raise ModelError(f"arm {name!r} has no pair of collision shapes to learn ({exc})") from None
    lo, hi = arm.limits.lower_rad, arm.limits.upper_rad
    st = settings or NetSettings()
    with Labeller(ref, workers) as label:
        train = sample_sets(label, lo, hi, st.samples, st.seed, "train", st.near_m, st.perturb_rad)
        held = sample_sets(label, lo, hi, st.test_samples, st.seed + 1000, "held-out", st.near_m, st.perturb_rad)
    if log is not None:
        log(f"labelled {2 * (st.samples + st.test_samples)} configurations ({time.monotonic() - t0:.1f} s)")
    q = np.concatenate([train.q_uniform, train.q_boundary])
    d = np.concatenate([train.d_uniform, train.d_boundary])
    order = np.random.default_rng(st.seed).permutation(len(q))
    n_val = len(q) // 10
    val, fit = order[:n_val], order[n_val:]
    net = train_numpy(q[fit], d[fit] < 0.0, lo, hi, st, log)
    val_uniform = val[val < st.samples]  # the threshold is set on the uniform part, the distribution measured
    net = calibrate(net, q[val_uniform], d[val_uniform] < 0.0, st.recall)
    seconds = time.monotonic() - t0
    record = {
        "held_out_uniform": metrics(net, held.q_uniform, held.d_uniform),
        "held_out_boundary": metrics(net, held.q_boundary, held.d_boundary),
        "validation_uniform": metrics(net, q[val_uniform], d[val_uniform]),
        "threshold": round(net.threshold, 6),
        "hidden": st.hidden, "epochs": st.epochs, "batch": st.batch, "train_samples": int(len(fit)),
        "seed": st.seed, "recall_target": st.recall, "arm": name, "joints": list(arm.joints), "label": LABEL,
        "checked": {"shape_pairs": checker.shape_pairs, "link_pairs": [f"{a}/{b}" for a, b in checker.link_pairs]},
        "trainer": "numpy (harness.arm_setup.collision_net.train_numpy)",
        "versions": {"python": platform.python_version(), "numpy": np.__version__},
        "command": command,
        "seconds": round(seconds, 1),
    }
    return TrainedNetwork(SelfCollisionNet(**{**net.__dict__, "metrics": record}), seconds)
