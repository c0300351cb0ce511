#!/usr/bin/env python3
"""Train an arm's self-collision network (paper section III-D.3, eq. 34) and ship it in the package.

1. Data: configurations sampled uniformly within the arm's joint limits, plus as many again near the collision
   boundary (uniform samples within 5 cm of contact, perturbed by 0.05 rad), each labelled by the exact signed
   distance between the link collision shapes (shared.self_collision.CollisionChecker: Pinocchio + coal, meshes as
   their convex hulls). A separate uniform set and boundary set, drawn with other seeds, are held out for the final
   measurement.
2. Training: joint angles -> Linear(dof, H) -> ReLU -> Linear(H, 2) -> softmax, cross-entropy weighted towards the
   colliding class, Adam with a cosine schedule, fixed seeds (PyTorch, CPU).
3. Threshold: the largest p(colliding) threshold that keeps the recall of the colliding class at or above
   --recall on the uniform part of the validation split.
4. Measurement on the held-out sets (and, not a label, how often a link beyond the first joint reaches below the
   base's plane z = 0: the models have no floor); the weights, threshold and metrics go to the arm's weights file
   (shared.self_collision.weights_path: shared/data/self_collision.npz for the FR3,
   shared/data/<arm>_self_collision.npz for another arm).

The data, the threshold and the measurement are harness.arm_setup.collision_net's; ``--trainer torch`` (the
default, the shipped networks) needs the training extra (pip install -e '.[train]'); ``--trainer numpy`` trains the
same network in NumPy (what simppi-arm uses: no extra needed).

    python scripts/train_self_collision.py                 # the shipped FR3 network (160 s on the 2-core machine)
    python scripts/train_self_collision.py --arm ur5       # the shipped UR5 network (996.3 s, the machine shared)
    python scripts/train_self_collision.py --quick         # a small smoke run, written to /tmp
    python scripts/train_self_collision.py --quick --trainer numpy   # the same without torch
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from pathlib import Path

import numpy as np

from harness.arm_setup.collision_net import LABEL, Labeller, NetSettings, calibrate, metrics, sample_sets, train_numpy
from shared.arms import arms, register_arm_file
from shared.errors import ModelError, SimppiError
from shared.self_collision import CollisionChecker, SelfCollisionNet, weights_path


def _progress(parts, total: int, desc: str):
    from tqdm import tqdm

    return tqdm(parts, total=total, desc=desc, unit="chunk")


def below_floor_fraction(arm, qs: np.ndarray) -> float:
    """Fraction of configurations in which a link beyond the first joint reaches below the base's plane z = 0
    (MuJoCo, the plant's shapes and a plane added at z = 0). The base and the link the first joint turns are left
    out: the FR3's link 1 sits 9 cm down inside the base's housing at every configuration. Not a label: neither the
    model nor the plant has a floor."""
    import mujoco

    spec = arm.mujoco_spec()
    floor = spec.worldbody.add_geom()
    floor.type, floor.size = mujoco.mjtGeom.mjGEOM_PLANE, [0.0, 0.0, 1.0]
    floor.name = "below_floor_check"
    m = spec.compile()
    d = mujoco.MjData(m)
    plane = m.geom("below_floor_check").id
    weld, parent = m.body_weldid, m.body_parentid
    first = {b for b in range(m.nbody) if weld[parent[weld[b]]] == 0}  # the base's weld and its child's
    hits = 0
    for q in qs:
        d.qpos[:] = q
        mujoco.mj_forward(m, d)
        hits += any(plane in (c.geom1, c.geom2) and int(m.geom_bodyid[c.geom1 + c.geom2 - plane]) not in first
                    for c in d.contact[:d.ncon])
    return hits / max(1, len(qs))


def train(q: np.ndarray, colliding: np.ndarray, hidden: int, epochs: int, seed: int, lim) -> SelfCollisionNet:
    import torch
    from tqdm import tqdm

    torch.manual_seed(seed)
    mid = (lim.upper_rad + lim.lower_rad) / 2.0
    half = (lim.upper_rad - lim.lower_rad) / 2.0
    x = torch.tensor((q - mid) / half, dtype=torch.float32)
    y = torch.tensor(colliding.astype(np.int64))
    net = torch.nn.Sequential(torch.nn.Linear(q.shape[1], hidden), torch.nn.ReLU(), torch.nn.Linear(hidden, 2))
    opt = torch.optim.Adam(net.parameters(), lr=3e-3)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, epochs)
    loss_fn = torch.nn.CrossEntropyLoss(weight=torch.tensor([1.0, 3.0]))
    gen = torch.Generator().manual_seed(seed)
    for _ in tqdm(range(epochs), desc="training", unit="epoch"):
        order = torch.randperm(len(x), generator=gen)
        for i in range(0, len(x), 1024):
            batch = order[i:i + 1024]
            opt.zero_grad()
            loss_fn(net(x[batch]), y[batch]).backward()
            opt.step()
        sched.step()
    layers = [m for m in net if isinstance(m, torch.nn.Linear)]
    def as_np(t):
        return t.detach().numpy().astype(np.float64)

    return SelfCollisionNet(w1=as_np(layers[0].weight).T.copy(), b1=as_np(layers[0].bias),
                            w2=as_np(layers[1].weight).T.copy(), b2=as_np(layers[1].bias), q_mid=mid, q_half=half,
                            threshold=0.5, metrics={})


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--arm", default="fr3", help=f"the arm whose network to train, within its default limit set: a "
                    f"name of {tuple(arms)} or an arm file (.toml, docs/arms.md); default fr3")
    ap.add_argument("--samples", type=int, default=600_000, help="uniform training samples (as many again near "
                    "the boundary); default 600000")
    ap.add_argument("--test-samples", type=int, default=100_000, help="held-out uniform samples (and as many "
                    "near the boundary); default 100000")
    ap.add_argument("--hidden", type=int, default=128, help="hidden units (default 128)")
    ap.add_argument("--epochs", type=int, default=40, help="training epochs (default 40)")
    ap.add_argument("--recall", type=float, default=0.993, help="validation recall the threshold keeps (0.993)")
    ap.add_argument("--seed", type=int, default=0, help="seed of sampling and training (default 0)")
    ap.add_argument("--workers", type=int, default=2, help="labelling processes (default 2)")
    ap.add_argument("--out", default="", help="weights file (default: the arm file's derived.self_collision; "
                    "shared/data/self_collision.npz for the FR3, shared/data/ur5_self_collision.npz for the UR5; for "
                    "an arm file that names none, <arm>_self_collision.npz beside it)")
    ap.add_argument("--trainer", choices=("torch", "numpy"), default="torch", help="torch (the shipped networks; "
                    "needs the train extra) or numpy (harness.arm_setup.collision_net.train_numpy: Adam on "
                    "mini-batches of 1024, the same network and file); default torch")
    ap.add_argument("--quick", action="store_true", help="20000 samples, 3 epochs, written to /tmp (smoke test)")
    args = ap.parse_args(argv)
    args.arm_file = ""
    if args.arm.endswith(".toml") or Path(args.arm).is_file():
        try:
            desc = register_arm_file(args.arm)
        except SimppiError as exc:
            ap.error(f"--arm {args.arm}: {exc}")
        args.arm, args.arm_file = desc.name, str(Path(args.arm).resolve())
        if not args.out and desc.derived_path("self_collision") is None:
            args.out = str(Path(args.arm_file).with_name(f"{desc.name}_self_collision.npz"))
    elif args.arm not in arms:
        ap.error(f"--arm {args.arm!r}: one of {tuple(arms)} or an arm file (.toml)")
    if args.quick:
        args.samples, args.test_samples, args.epochs = 20_000, 5_000, 3
        if not args.out:
            args.out = f"/tmp/{weights_path(args.arm).stem}_quick.npz"
    args.out = args.out or str(weights_path(args.arm))
    t0 = time.time()
    arm = arms[args.arm].model()
    try:
        checker = CollisionChecker(arm)
    except ModelError as exc:
        ap.error(f"--arm {args.arm}: {exc}")
    lim = arm.limits
    with Labeller((args.arm, args.arm_file), args.workers, _progress) as label:
        qu, du, qb, db = sample_sets(label, lim.lower_rad, lim.upper_rad, args.samples, args.seed, "train")
        tu, tdu, tb, tdb = sample_sets(label, lim.lower_rad, lim.upper_rad, args.test_samples, args.seed + 1000,
                                       "held-out")
    q = np.concatenate([qu, qb])
    d = np.concatenate([du, db])
    rng = np.random.default_rng(args.seed)
    order = rng.permutation(len(q))
    n_val = len(q) // 10
    val, fit = order[:n_val], order[n_val:]
    if args.trainer == "torch":
        net = train(q[fit], d[fit] < 0.0, args.hidden, args.epochs, args.seed, lim)
        import torch

        trainer = {"torch": torch.__version__}
    else:
        settings = NetSettings(hidden=args.hidden, epochs=args.epochs, batch=1024, seed=args.seed)
        net = train_numpy(q[fit], d[fit] < 0.0, lim.lower_rad, lim.upper_rad, settings)
        trainer = {}
    val_uniform = val[val < len(qu)]  # the threshold is set on the uniform part, the distribution measured below
    net = calibrate(net, q[val_uniform], d[val_uniform] < 0.0, args.recall)

    result = {
        "held_out_uniform": metrics(net, tu, tdu),
        "held_out_boundary": metrics(net, tb, tdb),
        "validation_uniform": metrics(net, q[val_uniform], d[val_uniform]),
        "threshold": round(net.threshold, 6),
        "hidden": args.hidden, "epochs": args.epochs, "train_samples": int(len(fit)), "seed": args.seed,
        "recall_target": args.recall, "arm": args.arm, "joints": list(arm.joints),
        "label": LABEL, "trainer": args.trainer,
        "checked": {"shape_pairs": checker.shape_pairs, "link_pairs": [f"{a}/{b}" for a, b in checker.link_pairs]},
        "below_floor_uniform": {"fraction": round(below_floor_fraction(arm, tu), 4), "counted": False,
                                "note": "a link beyond the first joint below z = 0 (held-out uniform set); no "
                                        "floor in the model, so not a label"},
        "versions": {"python": platform.python_version(), **trainer, "numpy": np.__version__},
        "command": " ".join(["python", "scripts/train_self_collision.py",
                             *(argv if argv is not None else sys.argv[1:])]),
        "seconds": round(time.time() - t0, 1),
    }
    net = SelfCollisionNet(**{**net.__dict__, "metrics": result})
    net.save(args.out)
    print(json.dumps(result, indent=2))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
