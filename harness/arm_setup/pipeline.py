"""``simppi-arm ARM.toml --out DIR``: everything an arm file needs derived, checked and written into DIR.

Four steps, each with a progress line, then a report (DIR/report.json, DIR/report.txt) and the commands to try it:

1. **check**: the arm file read and checked (shared.arms.arm_file.load_arm_file: a serial chain, limits, inertials,
   meshes MuJoCo reads), every backend built (check_arm: Pinocchio, the solver's chain, the MuJoCo plant), the
   collision shapes read by coal (a mesh that is not closed is noted: step 4 fits its convex hull);
2. **start pose**: the file's start_q checked (inside the limits, collision-free by the exact self-distance), or,
   without one (or with ``--search-start``), searched (shared.arms.start_pose.search_start_pose: inside the limits
   with a margin, collision-free, clear of the base and the floor, the best conditioned);
3. **self-collision network** (eq. 34): trained in NumPy (harness.arm_setup.collision_net), its held-out recall
   and accuracy printed; written in shared.self_collision.SelfCollisionNet's format;
4. **link spheres**: fitted (harness.sphere_fit) to what the MuJoCo plant collides of each link (a mesh as its
   convex hull, which contains the mesh; an open mesh is handled the same way): the moving links
   (derived.link_spheres_plant, also derived.link_spheres unless ``--mesh-spheres`` fits the meshes themselves) and
   the fixed base (derived.base_spheres_plant).

Then eq. 35's scale (:func:`manipulability_reference`): cost.manipulability.reference and mppi.goal_ik.mani_ref
(the FR3's 0.03 and 0.05) set to the arm's own manipulability at the quantile where the FR3 has 0.03, in the
written file's [config] (unless the arm file sets them). DIR then holds arm.toml (the arm file with start_q, its
[derived] paths and that [config] filled in, paths relative to DIR),
self_collision.npz, the spheres' JSON files and the report. A step whose inputs (a hash of the arm's URDF text,
meshes and pairs, and the step's settings) and outputs (their hashes) are those the report recorded is skipped;
``--force`` redoes every step. A failed step ends the command with one line naming the step and what to fix
(exit 2).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
import time
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import Callable, NamedTuple

import numpy as np

from harness.arm_setup.collision_net import NetSettings
from harness.sphere_fit.cli import FitSettings
from shared.errors import SimppiError

VERSION = 1  # of the steps' method: a change that alters their outputs bumps it (every step is redone)
ARM_FILE, NETWORK, REPORT_JSON, REPORT_TXT = "arm.toml", "self_collision.npz", "report.json", "report.txt"
PLANT_SPHERES, BASE_SPHERES, MESH_SPHERES = "link_spheres_plant.json", "base_spheres_plant.json", "link_spheres.json"
STEPS = ("check", "start pose", "self-collision network", "link spheres")
# simppi-arm's fit: lighter than simppi-fit-spheres' defaults (the shipped files'), minutes rather than tens of them
ARM_FIT = FitSettings(max_spheres=4, spacing_mm=4.0, fit_spacing_mm=8.0, steps=40, mc_samples=10000,
                      measure_samples=100000)


class StartSettings(NamedTuple):
    samples: int = 2000  # configurations drawn
    seed: int = 0
    margin: float = 0.1  # fraction of each joint's range kept clear at either end
    clearance_m: float = 0.01  # [m] exact self-distance at least
    search: bool = False  # search even where the file gives start_q


class Settings(NamedTuple):
    start: StartSettings = StartSettings()
    net: NetSettings = NetSettings(samples=100_000, epochs=100)
    spheres: FitSettings = ARM_FIT
    mesh_spheres: bool = False  # fit the meshes themselves for derived.link_spheres (else: the plant file)
    workers: int = 2  # processes labelling and fitting
    force: bool = False


class StepFailed(SimppiError):
    """Step ``index`` (1-based, of STEPS) failed: ``message`` says what and what to fix."""

    def __init__(self, index: int, message: str) -> None:
        super().__init__(f"simppi-arm step {index}/{len(STEPS)} ({STEPS[index - 1]}): {message}")
        self.index = index


# ----------------------------------------------------------------------------------------------------------------
# hashes


def file_hash(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def model_hash(af) -> str:
    """A hash of everything the derived data depend on: the URDF text the backends are built from (the file's URDF,
    locked joints, limits, inertials, mesh paths), every mesh file's bytes, the ignored pairs, the URDF the spheres
    are fitted to."""
    from shared.arms.arm_file import ignored_pairs, urdf_text

    h = hashlib.sha256()
    text = urdf_text(af, af.limit_sets[0])
    h.update(text.encode())
    for mesh in sorted({m.get("filename", "") for m in ET.fromstring(text).iter("mesh")}):
        h.update(mesh.encode())
        if Path(mesh).is_file():
            h.update(file_hash(Path(mesh)).encode())
    h.update(repr(sorted(tuple(sorted(p)) for p in ignored_pairs(af))).encode())
    fit_urdf = af.derived_path("spheres_fit_urdf")
    if fit_urdf is not None:
        h.update(file_hash(fit_urdf).encode())
    return h.hexdigest()


def settings_hash(*parts) -> str:
    return hashlib.sha256(json.dumps([VERSION, *parts], sort_keys=True, default=str).encode()).hexdigest()


# ----------------------------------------------------------------------------------------------------------------
# the steps


class Context:
    """What the steps share: the arm file, the output folder, the settings, the previous report, the log."""

    def __init__(self, source: Path, out: Path, settings: Settings, log: Callable[[str], None]) -> None:
        self.source, self.out, self.settings, self.log = source, out, settings, log
        self.previous = _read_report(out)
        self.steps: dict[str, dict] = {}
        self.af = None
        self.model_hash = ""

    def current(self, name: str, inputs: str) -> dict | None:
        """The previous record of step ``name`` if its inputs were ``inputs`` and its outputs are unchanged."""
        if self.settings.force:
            return None
        rec = self.previous.get("steps", {}).get(name)
        if not rec or rec.get("inputs") != inputs:
            return None
        for rel, digest in rec.get("outputs", {}).items():
            path = self.out / rel
            if not path.is_file() or file_hash(path) != digest:
                return None
        return rec


def _read_report(out: Path) -> dict:
    try:
        return json.loads((out / REPORT_JSON).read_text())
    except (OSError, ValueError):
        return {}


def step_check(ctx: Context) -> dict:
    """Step 1: the arm file and its URDF, every backend built; the collision shapes coal reads."""
    from harness.sphere_fit.meshes import collision_parts
    from shared.arms import SHIPPED
    from shared.arms.arm_file import load_arm_file, plant_dynamics
    from shared.arms.urdf_arm import check_arm
    from shared.link_spheres import arm_file_spec

    af = load_arm_file(ctx.source, need_start=False)
    if af.name in SHIPPED:
        from shared.arms.arm_file import ArmFileError

        raise ArmFileError(af.source, "name", af.name, f"a name no shipped arm has (not one of {list(SHIPPED)}): "
                           "set name = \"...\" in the arm file")
    arm = check_arm(af)
    pm = arm.pinocchio_model()
    hulls: list[str] = []
    parts = collision_parts(arm_file_spec(af), include_base=True, hulls=hulls)
    ctx.af, ctx.model_hash = af, model_hash(af)
    lim = arm.limits
    masses = [float(pm.inertias[j].mass) for j in range(1, pm.njoints)]
    return {"name": af.name, "dof": af.dof, "joints": list(af.joints), "frame": af.frame,
            "limit_set": af.limit_sets[0], "lower_rad": lim.lower_rad.tolist(), "upper_rad": lim.upper_rad.tolist(),
            "moving_masses_kg": [round(m, 4) for m in masses], "collision_links": list(parts),
            "collision_parts": sum(len(v) for v in parts.values()), "open_meshes_as_hulls": hulls,
            "plant": {k: list(v) for k, (v, _) in plant_dynamics(af).items()},
            "summary": f"{af.dof} joints {list(af.joints)}, frame {af.frame!r}, {len(parts)} links with collision "
                       f"shapes" + (f"; not closed, fitted as convex hulls: {hulls}" if hulls else "")}


def step_start_pose(ctx: Context) -> dict:
    """Step 2: the file's start pose checked, or a start pose searched."""
    import pinocchio as pin

    from shared.arms.start_pose import search_start_pose
    from shared.arms.urdf_arm import UrdfArm
    from shared.errors import ModelError
    from shared.self_collision import CollisionChecker

    af, st = ctx.af, ctx.settings.start
    if af.start_q and not st.search:
        arm = UrdfArm(arm_file=af)
        try:
            clearance = CollisionChecker(arm).distance(np.array(af.start_q))
        except ModelError:
            clearance = math.inf
        if clearance < st.clearance_m:
            raise ModelError(f"arm file {af.source}: invalid start_q = {list(af.start_q)}: expected a pose whose "
                             f"exact self-distance is at least {st.clearance_m} m (it is {clearance * 1e3:.1f} mm): "
                             "fix it, or leave start_q out (or pass --search-start) to search one")
        pm, fid = arm.pinocchio_model(), arm.frame_id()
        data = pm.createData()
        q = np.array(af.start_q)
        pin.computeJointJacobians(pm, data, q)
        pin.framesForwardKinematics(pm, data, q)
        sigma = float(np.linalg.svd(pin.getFrameJacobian(pm, data, fid, pin.LOCAL_WORLD_ALIGNED),
                                    compute_uv=False)[-1])
        p = data.oMf[fid].translation
        figures = {"sigma_min": sigma, "clearance_m": float(clearance), "x_m": float(p[0]), "y_m": float(p[1]),
                   "z_m": float(p[2])}
        q_out, how = tuple(af.start_q), "the arm file's, checked"
    else:
        try:
            q_out, figures = search_start_pose(af, st.samples, st.seed, st.margin, st.clearance_m)
        except ModelError as exc:
            raise ModelError(f"{exc} (--start-samples, --start-seed, --start-margin, --start-clearance)") from None
        how = f"searched ({st.samples} samples, seed {st.seed})"
    return {"start_q": list(q_out), "how": how, **figures,
            "summary": f"{how}: smallest singular value of the Jacobian {figures['sigma_min']:.3f}, self-distance "
                       f"{figures['clearance_m'] * 1e3:.1f} mm"}


def step_network(ctx: Context) -> dict:
    """Step 3: eq. 34's network trained in NumPy and written."""
    from harness.arm_setup.collision_net import train_arm_network

    st = ctx.settings.net
    trained = train_arm_network(ctx.af, ctx.af.name, st, ctx.settings.workers,
                                log=lambda line: ctx.log(f"      {line}"),
                                command=f"simppi-arm {ctx.source} ({json.dumps(st._asdict())})")
    path = ctx.out / NETWORK
    trained.net.save(path)
    m = trained.net.metrics
    u, b = m["held_out_uniform"], m["held_out_boundary"]
    return {"outputs": {NETWORK: file_hash(path)}, "held_out_uniform": u, "held_out_boundary": b,
            "validation_uniform": m["validation_uniform"], "threshold": m["threshold"],
            "summary": f"held-out uniform: recall {u['recall_colliding']:.4f}, accuracy {u['accuracy']:.4f} "
                       f"({u['colliding_fraction'] * 100:.1f} % colliding); near the boundary: recall "
                       f"{b['recall_colliding']:.4f}, accuracy {b['accuracy']:.4f}"}


def _fit_worker(job):
    """One link's spheres in a worker process: (arm file, link, parts, settings, cover) -> (link, file dict)."""
    from harness.sphere_fit.cli import fit_spheres
    from shared.link_spheres import arm_file_spec

    af, name, parts, settings, cover = job
    return name, fit_spheres(arm_file_spec(af), {name: parts}, settings, cover, "", log=lambda line: None)


def fit_links(af, spec, parts: dict, settings: FitSettings, cover: bool, generated_by: str, workers: int,
              log: Callable[[str], None]) -> dict:
    """The spheres file of the links ``parts``, fitted in ``workers`` processes (the same result as in one: each
    link's generator is seeded by its name)."""
    from harness.sphere_fit.cli import fit_spheres

    if workers <= 1 or len(parts) <= 1:
        result = fit_spheres(spec, parts, settings, cover, generated_by, log=log)
    else:
        import multiprocessing as mp

        order = sorted(parts, key=lambda n: -sum(len(m.triangles) for m in parts[n]))  # the largest first
        with mp.get_context("spawn").Pool(workers) as pool:
            done = dict(pool.imap_unordered(_fit_worker, [(af, n, parts[n], settings, cover) for n in order]))
        result = {**done[order[0]], "generated_by": generated_by, "links": {}, "coverage": {}}
        for name in parts:
            result["links"][name] = done[name]["links"][name]
            result["coverage"][name] = done[name]["coverage"][name]
            c = result["coverage"][name]
            log(f"{name}: {len(result['links'][name])} spheres, {c['covered']}/{c['vertices']} vertices covered, "
                f"excess {c['excess_volume_m3'] * 1e6:.1f} cm^3")
    return result


def _outside(spheres: list, points: np.ndarray) -> float:
    s = np.asarray(spheres, dtype=np.float64)
    d = np.linalg.norm(points[:, None, :] - s[None, :, :3], axis=-1) - s[None, :, 3]
    return float(max(0.0, d.min(axis=1).max()))


def step_spheres(ctx: Context) -> dict:
    """Step 4: the plant file (moving links), the base file, the mesh file (the plant file unless --mesh-spheres)."""
    from harness.sphere_fit.meshes import collision_parts, primitive_meshes
    from shared.arms.base import frame_index
    from shared.link_spheres import arm_file_spec, load_link_spheres

    af, st = ctx.af, ctx.settings.spheres
    spec = arm_file_spec(af)
    model = spec.model()
    meshes = collision_parts(spec, include_base=True)
    if spec.plant is not None and af.derived_path("spheres_fit_urdf") is None:
        plant = primitive_meshes(spec, include_base=True)  # what MuJoCo collides: each mesh's hull contains it
    else:
        plant = collision_parts(spec, include_base=True, primitives=True)

    def moving(name: str) -> bool:
        return model.frames[frame_index(model, name)].parentJoint != 0

    outputs, figures = {}, {}
    files = [(PLANT_SPHERES, {n: p for n, p in plant.items() if moving(n)}, True),
             (BASE_SPHERES, {n: p for n, p in plant.items() if not moving(n)}, True)]
    if ctx.settings.mesh_spheres:
        files.append((MESH_SPHERES, {n: p for n, p in meshes.items() if moving(n)}, False))
    for rel, parts, cover in files:
        if not parts:
            continue
        t0 = time.monotonic()
        ctx.log(f"      {rel}: {len(parts)} links")
        data = fit_links(af, spec, parts, st, cover, f"simppi-arm {ctx.source} ({json.dumps(st._asdict())})",
                         ctx.settings.workers, log=lambda line: ctx.log(f"        {line}"))
        path = ctx.out / rel
        path.write_text(json.dumps(data, indent=1) + "\n")
        loaded = load_link_spheres(af.name, path=path, model=model)  # the loader's checks
        # the meshes' vertices (each inside its hull) against the spheres: they must be covered too
        mesh_out = max((_outside(data["links"][n], np.concatenate([m.vertices for m in meshes[n]]))
                        for n in parts if n in meshes), default=0.0)
        outputs[rel] = file_hash(path)
        figures[rel] = {"links": len(loaded.links), "spheres": loaded.count, "seconds": round(time.monotonic() - t0, 1),
                        "vertices_covered": sum(c["covered"] for c in data["coverage"].values()),
                        "vertices": sum(c["vertices"] for c in data["coverage"].values()),
                        "surface_max_outside_m": max(c["surface_max_outside_m"] for c in data["coverage"].values()),
                        "mesh_vertices_max_outside_m": mesh_out,
                        "excess_volume_m3": sum(c["excess_volume_m3"] for c in data["coverage"].values())}
    if PLANT_SPHERES not in outputs:
        raise SimppiError(f"arm file {af.source}: no moving link has collision shapes: nothing for the obstacle "
                          "cost to keep away (give the links <collision> elements in the URDF)")
    p = figures[PLANT_SPHERES]
    return {"outputs": outputs, "files": figures,
            "summary": f"{p['spheres']} spheres on {p['links']} moving links"
                       + (f", {figures[BASE_SPHERES]['spheres']} on the base" if BASE_SPHERES in figures else "")
                       + f"; mesh vertices at most {p['mesh_vertices_max_outside_m'] * 1e3:.2f} mm outside"}


# ----------------------------------------------------------------------------------------------------------------
# eq. 35's scale

# The fraction of uniform configurations within the FR3's limits whose manipulability sqrt(det(J J^T)) is below
# eq. 35's reference 0.03 (cost.manipulability.reference, chosen for the FR3): 0.452 of 4000 (seed 0; the UR5's
# 0.03 is its 0.69 quantile). The measure scales with the arm (a 6-row J: as length^3 and with its geometry): the
# Z1's 0.99 quantile is 0.034, so at 0.03 the term pulls at 96 % of its poses, and it held one of 3 random goals
# 5.3 mm short (docs/arms.md, "The Z1"). An arm simppi-arm derives gets the reference at this quantile of its own.
MANIPULABILITY_QUANTILE = 0.45
MANIPULABILITY_SAMPLES = 2000


def manipulability_reference(arm, samples: int = MANIPULABILITY_SAMPLES, seed: int = 0,
                             quantile: float = MANIPULABILITY_QUANTILE) -> float:
    """Eq. 35's reference for ``arm`` (an Arm): the ``quantile`` of sqrt(det(J J^T)) of its controlled frame over
    ``samples`` configurations uniform within its limits (``np.random.default_rng(seed)``), to 3 significant
    digits. For the FR3 it gives 0.03 to within its sampling (tests/test_arm_setup.py)."""
    from robot_side.tracking import FrameKinematics

    kin = FrameKinematics(arm)
    rng = np.random.default_rng(seed)
    qs = rng.uniform(arm.limits.lower_rad, arm.limits.upper_rad, size=(samples, arm.dof))
    mani = np.array([kin.pose_and_manipulability(q)[2] for q in qs])
    return float(f"{np.quantile(mani, quantile):.3g}")


def scale_config(af, reference: float) -> tuple[tuple[str, float], ...]:
    """The [config] entries of eq. 35's scale (the arm file's own [config] keys win): the term's reference and the
    goal-time IK's manipulability reference, in the FR3's ratio (0.05 / 0.03)."""
    from harness.random_goals import GOAL_MANIPULABILITY_OVER_REFERENCE

    own = {k for k, _ in af.config}
    entries = (("cost.manipulability.reference", reference),
               ("mppi.goal_ik.mani_ref", float(f"{reference * GOAL_MANIPULABILITY_OVER_REFERENCE:.3g}")))
    return tuple((k, v) for k, v in entries if k not in own)


# ----------------------------------------------------------------------------------------------------------------
# the arm file written, the commands to try it


def _relative(text: str, af, out: Path) -> str:
    from shared.arms.arm_file import ERD

    if text.startswith(ERD):
        return text
    return os.path.relpath(af.path(text), out)


def write_arm_file(ctx: Context, start_q, outputs: dict, config: tuple = ()) -> Path:
    """DIR/arm.toml: the arm file with start_q, [derived] and the ``config`` entries (scale_config) filled in, its
    own paths made relative to DIR."""
    from shared.arms.arm_file import arm_file_toml, load_arm_file

    af = ctx.af
    derived = {"self_collision": NETWORK, "link_spheres_plant": PLANT_SPHERES,
               "link_spheres": MESH_SPHERES if MESH_SPHERES in outputs else PLANT_SPHERES}
    if BASE_SPHERES in outputs:
        derived["base_spheres_plant"] = BASE_SPHERES
    fit_urdf = dict(af.derived).get("spheres_fit_urdf")
    if fit_urdf is not None:
        derived["spheres_fit_urdf"] = _relative(fit_urdf, af, ctx.out)
    new = dataclasses.replace(
        af, urdf=_relative(af.urdf, af, ctx.out), srdf=_relative(af.srdf, af, ctx.out) if af.srdf else "",
        package_dirs=tuple(_relative(d, af, ctx.out) for d in af.package_dirs), start_q=tuple(start_q),
        derived=tuple(derived.items()), config=(*af.config, *config))
    text = (f"# written by simppi-arm from {ctx.source} (docs/arms.md): start_q, [derived] and eq. 35's scale in "
            f"[config] are derived; "
            f"paths are relative to this file\n" + arm_file_toml(new))
    path = ctx.out / ARM_FILE
    if not path.is_file() or path.read_text() != text:
        path.write_text(text)
    load_arm_file(path)  # it loads as written
    return path


def try_commands(arm_path: Path, af) -> list[str]:
    """The commands that run the derived arm: a lockstep loopback to a reachable goal, random reachable goals."""
    from types import SimpleNamespace

    from harness.random_goals import goal_limit_margins, goal_min_manipulability, make_goals
    from shared.arms.urdf_arm import UrdfArm
    from shared.config import LimitCost, ManipulabilityCost

    arm = UrdfArm(arm_file=af)
    config = dict(af.config)
    # simppi-bench-goals' draw (--min-manipulability and --limit-margin auto) with the written file's configuration
    cfg = SimpleNamespace(cost=SimpleNamespace(
        manipulability=SimpleNamespace(reference=config.get("cost.manipulability.reference",
                                                            ManipulabilityCost.reference)),
        limits=SimpleNamespace(margin_rad=config.get("cost.limits.margin_rad", LimitCost.margin_rad))))
    goal = make_goals(arm, 1, 0, min_manipulability=goal_min_manipulability(cfg), clearance_m=0.01,
                      limit_margin_rad=goal_limit_margins(cfg, arm))[0]
    import pinocchio as pin

    quat = pin.Quaternion(goal.rotation)
    numbers = [*goal.position, quat.w, quat.x, quat.y, quat.z]
    return [f"python scripts/loopback_sim.py --mode lockstep --duration 3 --device cpu --arm {arm_path} "
            f"--goal {' '.join(f'{v:.4f}' for v in numbers)}",
            f"simppi-bench-goals --arm {arm_path} --goals 5 --hold 5 --seed 0"]


# ----------------------------------------------------------------------------------------------------------------


def package_dirs() -> list[Path]:
    """The installed package's folders (DIR must not be inside one)."""
    root = Path(__file__).resolve().parents[2]
    return [root / name for name in ("shared", "solver_side", "robot_side", "harness")]


def setup_arm(source: str | Path, out: str | Path, settings: Settings | None = None,
              log: Callable[[str], None] | None = None) -> dict:
    """Run the four steps for the arm file ``source`` into the folder ``out``; the report (also written). A failed
    step raises StepFailed."""
    settings = settings or Settings()
    log = log or (lambda line: print(line, flush=True))
    source, out = Path(source), Path(out).expanduser().resolve()
    for pkg in package_dirs():
        if out == pkg or pkg in out.parents:
            raise StepFailed(1, f"--out {out}: expected a folder of your own, not inside the installed package "
                             f"({pkg})")
    if out.exists() and not out.is_dir():
        raise StepFailed(1, f"--out {out}: expected a folder (it is a file)")
    out.mkdir(parents=True, exist_ok=True)
    ctx = Context(source, out, settings, log)
    t_all = time.monotonic()
    runs = [("check", step_check, None),  # always run: cheap, and it reads the arm the others' inputs hash
            ("start pose", step_start_pose, lambda: [list(ctx.af.start_q), settings.start._asdict()]),
            ("self-collision network", step_network, lambda: [settings.net._asdict()]),
            ("link spheres", step_spheres, lambda: [settings.spheres._asdict(), settings.mesh_spheres])]
    for index, (name, fn, inputs_of) in enumerate(runs, start=1):
        t0 = time.monotonic()
        inputs = "" if inputs_of is None else settings_hash(ctx.model_hash, *inputs_of())
        prev = ctx.current(name, inputs) if inputs else None
        if prev is not None:
            ctx.steps[name] = {**prev, "status": "skipped (current)"}
            log(f"[{index}/{len(runs)}] {name}: skipped, its inputs and outputs unchanged: {prev['summary']}")
            continue
        log(f"[{index}/{len(runs)}] {name} ...")
        try:
            rec = fn(ctx)
        except SimppiError as exc:
            raise StepFailed(index, str(exc)) from None
        seconds = round(time.monotonic() - t0, 1)
        ctx.steps[name] = {"inputs": inputs, "outputs": rec.pop("outputs", {}), **rec, "status": "done",
                           "seconds": seconds}
        log(f"[{index}/{len(runs)}] {name}: {rec['summary']} ({seconds} s)")
        # recorded at once, with the previous run's records of the steps still to come: a later step that fails
        # leaves this one current for the next run
        partial = {**ctx.previous.get("steps", {}), **ctx.steps}
        (out / REPORT_JSON).write_text(json.dumps({"arm_file": str(source), "out": str(out), "version": VERSION,
                                                   "steps": partial, "complete": False}, indent=1) + "\n")
    outputs = {k: v for rec in ctx.steps.values() for k, v in rec.get("outputs", {}).items()}
    from shared.arms.urdf_arm import UrdfArm

    t0 = time.monotonic()
    reference = manipulability_reference(UrdfArm(arm_file=ctx.af))
    scale = scale_config(ctx.af, reference)
    log(f"eq. 35's scale: manipulability at the {MANIPULABILITY_QUANTILE} quantile {reference} (the FR3's 0.03)"
        + (f"; [config] {', '.join(f'{k} = {v}' for k, v in scale)}" if scale else "; the arm file sets its own")
        + f" ({time.monotonic() - t0:.1f} s)")
    arm_path = write_arm_file(ctx, ctx.steps["start pose"]["start_q"], outputs, scale)
    from shared.arms.arm_file import arm_notes, load_arm_file

    written = load_arm_file(arm_path)
    report = {"arm_file": str(source), "out": str(out), "version": VERSION, "steps": ctx.steps, "complete": True,
              "arm": str(arm_path), "notes": arm_notes(written), "try": try_commands(arm_path, written),
              "manipulability": {"quantile": MANIPULABILITY_QUANTILE, "reference": reference, "config": dict(scale)},
              "seconds": round(time.monotonic() - t_all, 1)}
    (out / REPORT_JSON).write_text(json.dumps(report, indent=1) + "\n")
    (out / REPORT_TXT).write_text(report_text(report))
    return report


def report_text(report: dict) -> str:
    lines = [f"simppi-arm {report['arm_file']} -> {report['out']} ({report['seconds']} s)", ""]
    for i, (name, rec) in enumerate(report["steps"].items(), start=1):
        took = f"{rec['seconds']} s" + (" when done" if rec["status"] != "done" else "")
        lines.append(f"{i}. {name} [{rec['status']}, {took}]: {rec['summary']}")
    m = report.get("manipulability")
    if m:
        lines += ["", f"eq. 35's scale: manipulability {m['reference']} at the {m['quantile']} quantile (the FR3's "
                  "0.03)" + "".join(f"; {k} = {v}" for k, v in m["config"].items())]
    lines += ["", f"arm file: {report['arm']}"]
    lines += [f"note: {n}" for n in report["notes"]]
    lines += ["", "try it:"] + [f"  {c}" for c in report["try"]]
    return "\n".join(lines) + "\n"
