"""The experiments' plots (matplotlib, headless).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np



def pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_errors(path: str, traces: dict, ylabel: str, key: str, title: str, hline: float | None = None) -> None:
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(8, 4))
    for label, tr in traces.items():
        ax.semilogy(tr["t_s"], np.maximum(tr[key], 1e-9), label=label)
    if hline is not None:
        ax.axhline(hline, color="k", ls="--", lw=0.8)
    ax.set_xlabel("time [s]")
    ax.set_ylabel(ylabel)
    ax.legend()
    save_figure(fig, path, title)


def plot_pos_ori(path: str, traces: dict, title: str) -> None:
    plt = pyplot()
    fig, ax = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    for label, tr in traces.items():
        ax[0].semilogy(tr["t_s"], np.maximum(tr["pos_err"], 1e-9), label=label)
        ax[1].semilogy(tr["t_s"], np.maximum(tr["ori_err"], 1e-9), label=label)
    ax[0].set_ylabel("position error [m]")
    ax[1].set_ylabel("orientation error [rad]")
    ax[1].set_xlabel("time [s]")
    ax[0].legend()
    save_figure(fig, path, title)


def plot_grid(path: str, traces: dict, title: str) -> None:
    plt = pyplot()
    fig, axes = plt.subplots(3, 3, figsize=(10, 8), sharex=True, sharey=True)
    for ax, (label, tr) in zip(axes.flat, traces.items(), strict=True):
        ax.semilogy(tr["t_s"], np.maximum(tr["e_cur"], 1e-9))
        ax.axhline(1e-3, color="k", ls="--", lw=0.8)
        ax.set_title(label, fontsize=9)
    for ax in axes[-1]:
        ax.set_xlabel("time [s]")
    save_figure(fig, path, title)


def plot_fig15(path: str, traces: dict, targets: list, every: float) -> None:
    plt = pyplot()
    fig, ax = plt.subplots(4, 1, figsize=(9, 9), sharex=True)
    first = next(iter(traces.values()))
    styles = ["-.", ":"]
    for j, name in enumerate("xyz"):
        ax[j].plot(first.t_s, first.goal_pos[:, j], label="target")
        for (label, tr), style in zip(traces.items(), styles, strict=False):
            ax[j].plot(tr.t_s, tr.pos[:, j], style, label=label)
        ax[j].set_ylabel(f"{name} [m]")
    for (label, tr), style in zip(traces.items(), styles, strict=False):
        ax[3].semilogy(tr.t_s, np.maximum(tr.ori_err, 1e-6), style, label=label)
    ax[3].set_ylabel("orientation error [rad]")
    for i, (kind, _, _) in enumerate(targets):
        if kind != "reachable":
            for a in ax:
                a.axvspan(i * every, (i + 1) * every, color="tab:blue" if kind == "out of reach" else "tab:green",
                          alpha=0.12)
    ax[0].legend()
    ax[3].set_xlabel("time [s] (blue: out of reach, green: self-colliding)")
    save_figure(fig, path, "Fig. 15: nine targets switched in turn")


def save_figure(fig, path: str, title: str) -> None:
    fig.suptitle(title)
    fig.tight_layout()
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    pyplot().close(fig)
