"""``simppi-arm ARM.toml --out DIR``: check an arm file, search its start pose, train its self-collision network
(eq. 34, NumPy), fit its link spheres and write it all into DIR with a report (harness.arm_setup.pipeline; the
recipe: docs/arms.md).

    simppi-arm docs/arm_files/xarm7.toml --out ~/arms/xarm7
    simppi-arm my_arm.toml --out out/my_arm --net-samples 200000 --net-epochs 150   # a better network, slower
    simppi-arm my_arm.toml --out out/my_arm --force                                # redo every step

Running it again skips the steps whose inputs and outputs are unchanged (recorded in DIR/report.json).
"""

from __future__ import annotations

import argparse
import sys

from harness.arm_setup.collision_net import NetSettings
from harness.arm_setup.pipeline import ARM_FIT, Settings, StartSettings, report_text, setup_arm
from shared.errors import SimppiError


def _positive(kind):
    def parse(text: str):
        try:
            value = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r}: expected a {kind.__name__} > 0") from None
        if not value > 0:
            raise argparse.ArgumentTypeError(f"{text!r}: expected a {kind.__name__} > 0")
        return value

    return parse


def parser() -> argparse.ArgumentParser:
    d = Settings()
    ap = argparse.ArgumentParser(prog="simppi-arm", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("arm", help="the arm file (TOML, docs/arms.md); start_q may be left out")
    ap.add_argument("--out", required=True, help="the folder to write into (yours, not the installed package)")
    ap.add_argument("--force", action="store_true", help="redo every step, current or not")
    ap.add_argument("--workers", type=_positive(int), default=d.workers,
                    help=f"processes labelling and fitting (default {d.workers})")
    g = ap.add_argument_group("start pose (step 2)")
    g.add_argument("--search-start", action="store_true", help="search a start pose even where the file gives one")
    g.add_argument("--start-samples", type=_positive(int), default=d.start.samples,
                   help=f"configurations drawn (default {d.start.samples})")
    g.add_argument("--start-seed", type=int, default=d.start.seed)
    g.add_argument("--start-margin", type=float, default=d.start.margin,
                   help=f"fraction of each joint's range kept clear at either end (default {d.start.margin})")
    g.add_argument("--start-clearance", type=float, default=d.start.clearance_m,
                   help=f"exact self-distance at least this [m] (default {d.start.clearance_m})")
    g = ap.add_argument_group("self-collision network (step 3, eq. 34)")
    n = d.net
    g.add_argument("--net-samples", type=_positive(int), default=n.samples,
                   help=f"uniform training configurations, as many again near the boundary (default {n.samples})")
    g.add_argument("--net-test-samples", type=_positive(int), default=n.test_samples,
                   help=f"held-out uniform configurations, as many again near the boundary (default {n.test_samples})")
    g.add_argument("--net-epochs", type=_positive(int), default=n.epochs, help=f"default {n.epochs}")
    g.add_argument("--net-hidden", type=_positive(int), default=n.hidden, help=f"hidden units (default {n.hidden})")
    g.add_argument("--net-batch", type=_positive(int), default=n.batch, help=f"mini-batch (default {n.batch})")
    g.add_argument("--net-recall", type=float, default=n.recall,
                   help=f"validation recall the threshold keeps (default {n.recall})")
    g.add_argument("--net-seed", type=int, default=n.seed)
    g = ap.add_argument_group("link spheres (step 4; simppi-fit-spheres' flags of the same names)")
    g.add_argument("--sphere-max", type=_positive(int), default=ARM_FIT.max_spheres,
                   help=f"cap on spheres per link (default {ARM_FIT.max_spheres})")
    g.add_argument("--sphere-spacing-mm", type=_positive(float), default=ARM_FIT.spacing_mm,
                   help=f"surface points to cover, spacing [mm] (default {ARM_FIT.spacing_mm})")
    g.add_argument("--sphere-fit-spacing-mm", type=_positive(float), default=ARM_FIT.fit_spacing_mm,
                   help=f"surface points the descent sees [mm] (default {ARM_FIT.fit_spacing_mm})")
    g.add_argument("--sphere-steps", type=_positive(int), default=ARM_FIT.steps,
                   help=f"descent steps per seed (default {ARM_FIT.steps})")
    g.add_argument("--sphere-mc-samples", type=_positive(int), default=ARM_FIT.mc_samples,
                   help=f"Monte Carlo samples while fitting (default {ARM_FIT.mc_samples})")
    g.add_argument("--sphere-measure-samples", type=_positive(int), default=ARM_FIT.measure_samples,
                   help=f"Monte Carlo samples of the recorded volumes (default {ARM_FIT.measure_samples})")
    g.add_argument("--mesh-spheres", action="store_true", help="also fit the meshes themselves for "
                   "derived.link_spheres (default: the plant file, whose shapes contain the meshes)")
    return ap


def settings_of(a: argparse.Namespace) -> Settings:
    return Settings(
        start=StartSettings(a.start_samples, a.start_seed, a.start_margin, a.start_clearance, a.search_start),
        net=NetSettings(samples=a.net_samples, test_samples=a.net_test_samples, hidden=a.net_hidden,
                        epochs=a.net_epochs, batch=a.net_batch, recall=a.net_recall, seed=a.net_seed),
        spheres=ARM_FIT._replace(max_spheres=a.sphere_max, spacing_mm=a.sphere_spacing_mm,
                                 fit_spacing_mm=a.sphere_fit_spacing_mm, steps=a.sphere_steps,
                                 mc_samples=a.sphere_mc_samples, measure_samples=a.sphere_measure_samples),
        mesh_spheres=a.mesh_spheres, workers=a.workers, force=a.force)


def main(argv: list[str] | None = None) -> int:
    a = parser().parse_args(argv)
    if not 0.0 < a.net_recall < 1.0:
        print(f"error: simppi-arm: --net-recall = {a.net_recall}: expected a fraction in (0, 1)", file=sys.stderr)
        return 2
    if not 0.0 <= a.start_margin < 0.5:
        print(f"error: simppi-arm: --start-margin = {a.start_margin}: expected a fraction in [0, 0.5) of each "
              "joint's range", file=sys.stderr)
        return 2
    try:
        report = setup_arm(a.arm, a.out, settings_of(a))
    except SimppiError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print()
    print(report_text(report), end="")
    return 0


def entry() -> None:
    """Console entry point ``simppi-arm``."""
    raise SystemExit(main())


if __name__ == "__main__":
    entry()
