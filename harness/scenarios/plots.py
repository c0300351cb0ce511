"""The scenarios' plot kinds, named in a scene file's ``[plot]`` table by ``kind`` with its ``title`` and
parameters: each a function ``(run, path, title, other, **parameters)`` that writes a PNG (``other``: the reported
comparison run as (label, trace), or None)."""

from __future__ import annotations

import inspect
from pathlib import Path
from typing import Callable

import numpy as np

import harness.scenarios.geometry as geo
from harness.scenarios.checks import Run
from shared.errors import ConfigError

PLOTS: dict[str, Callable] = {}


def kind(fn: Callable) -> Callable:
    PLOTS[fn.__name__.removeprefix("plot_")] = fn
    return fn


def plot_params(spec: dict, where: str) -> dict:
    """The parameters of a [plot] table (less ``kind`` and ``title``), checked against its kind's signature."""
    fn = PLOTS[spec["kind"]]
    allowed = [n for n in inspect.signature(fn).parameters if n not in ("run", "path", "title", "other")]
    if not isinstance(spec.get("title"), str):
        raise ConfigError(f"{where}.title", spec.get("title"), "the plot's title, a string")
    params = {k: v for k, v in spec.items() if k not in ("kind", "title")}
    for k in params:
        if k not in allowed:
            raise ConfigError(f"{where}.{k}", params[k], f"a parameter of plot kind {spec['kind']!r}: "
                              f"{allowed or 'none'}")
    return params


def draw(run: Run, path: str, other: tuple[str, dict] | None = None) -> None:
    spec = run.scenario.plot
    PLOTS[spec["kind"]](run, path, spec["title"], other, **plot_params(spec, "plot"))


def pyplot():
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError as exc:
        raise ConfigError("--plot", "matplotlib",
                          "matplotlib installed (a dependency of simppi): pip install -e .") from exc
    return plt


def _save(fig, path: str, title: str) -> None:
    fig.suptitle(title)
    fig.tight_layout()
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)


@kind
def plot_yaw(run: Run, path: str, title: str, other, joints: list[int] = (0, 1, 6)) -> None:
    """The flange's yaw, commanded and measured, and joints ``joints`` (0-based) against their limits."""
    from shared.arms import build_arm

    plt = pyplot()
    lim = build_arm(run.cfg.model).limits
    trace, t = run.trace, run.trace["t_s"]
    commanded, measured = geo.commanded_and_measured_yaw(run.scenario, run.trace)
    fig, ax = plt.subplots(1 + len(joints), 1, figsize=(8, 9), sharex=True)
    ax[0].plot(t, np.unwrap(commanded), "k--", label="commanded")
    ax[0].plot(t, measured, label="measured")
    ax[0].set_ylabel("flange yaw [rad]")
    ax[0].legend()
    for a, j in zip(ax[1:], joints, strict=True):
        a.plot(t, trace["q"][:, j])
        for v in (lim.lower_rad[j], lim.upper_rad[j]):
            a.axhline(v, color="r", lw=0.8)
        a.set_ylabel(f"q{j + 1} [rad]")
    ax[-1].set_xlabel("time [s]")
    _save(fig, path, title)


@kind
def plot_manipulability(run: Run, path: str, title: str, other, min: float = 0.02) -> None:  # noqa: A002
    """Manipulability against ``min`` and the position error."""
    plt = pyplot()
    t = run.trace["t_s"]
    fig, ax = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    ax[0].plot(t, run.trace["manipulability"])
    ax[0].axhline(min, color="r", lw=0.8, label=f"{min:g}")
    ax[0].set_ylabel("sqrt(det(J J^T))")
    ax[0].legend()
    ax[1].semilogy(t, run.trace["pos_err"])
    ax[1].set_ylabel("position error [m]")
    ax[1].set_xlabel("time [s]")
    _save(fig, path, title)


@kind
def plot_link_distance(run: Run, path: str, title: str, other, every: int = 20) -> None:
    """Position error and the closest exact link distance (every ``every``-th tick)."""
    plt = pyplot()
    t_d, dist = geo.min_link_distances(run.trace, every, run.robot)
    fig, ax = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    ax[0].plot(run.trace["t_s"], run.trace["pos_err"])
    ax[0].set_ylabel("position error [m]")
    ax[1].plot(t_d, dist * 1e3)
    ax[1].axhline(0.0, color="r", lw=0.8)
    ax[1].set_ylabel("closest link distance [mm]")
    ax[1].set_xlabel("time [s]")
    _save(fig, path, title)


@kind
def plot_errors(run: Run, path: str, title: str, other, label: str = "dynamic horizon") -> None:
    """Position and orientation error (log), with the comparison run's beside them."""
    plt = pyplot()
    runs = [(label, run.trace)] + ([other] if other else [])
    fig, ax = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    for name, tr in runs:
        ax[0].semilogy(tr["t_s"], np.maximum(tr["pos_err"], 1e-6), label=name)
        ax[1].semilogy(tr["t_s"], np.maximum(tr["ori_err"], 1e-6), label=name)
    ax[0].set_ylabel("position error [m]")
    ax[1].set_ylabel("orientation error [rad]")
    ax[1].set_xlabel("time [s]")
    ax[0].legend()
    _save(fig, path, title)


@kind
def plot_clearance(run: Run, path: str, title: str, other) -> None:
    """Position error (log) and the link spheres' clearance to the nearest obstacle."""
    plt = pyplot()
    t_c, d = geo.trace_clearance(run.scenario.scene, run.trace, run.robot)
    fig, ax = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    ax[0].semilogy(run.trace["t_s"], np.maximum(run.trace["pos_err"], 1e-6))
    ax[0].set_ylabel("position error [m]")
    ax[1].plot(t_c, d.min(axis=1) * 1e3)
    ax[1].axhline(0.0, color="r", lw=0.8)
    ax[1].set_ylabel("clearance of the link spheres [mm]")
    ax[1].set_xlabel("time [s]")
    _save(fig, path, title)
