"""The report's PNG plots, after the paper's figures: J(t) against γ (Fig. 13), each drone's battery
against E_min (Fig. 12), the trajectories over the final φ (Fig. 7), and who searched."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only: a ground station has no display
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.axes import Axes
from matplotlib.ticker import MaxNLocator

from .source import Mission

DPI = 110


def _certificate(ax: Axes, m: Mission, phi: np.ndarray) -> None:
    t = np.array([row["t"] for row in m.ticks]) - m.t0
    J_ub = np.array([np.nan if row["J_ub"] is None else row["J_ub"] for row in m.ticks])
    in_force = np.array([bool(row["in_force"]) for row in m.ticks])
    # shaded: the ticks at which the team certificate was in force (ground_station.certificate_watch)
    ax.fill_between(t, 0, 1, where=in_force, step="post", transform=ax.get_xaxis_transform(),
                    color="tab:green", alpha=0.15, lw=0, label="certificate in force")
    ax.plot(t, [row["J"] for row in m.ticks], color="tab:blue", lw=1.0, label="J")
    ax.step(t, [row["gamma"] for row in m.ticks], where="post", color="tab:red", lw=1.0, label="γ")
    ax.plot(t, J_ub, color="grey", lw=0.8, ls="--", label="J_ub (sweep bound)")
    ax.set(xlabel="t (s)", ylabel="J", title="J(t) against γ")
    ax.legend(fontsize=8, loc="lower left")


def _battery(ax: Axes, m: Mission, phi: np.ndarray) -> None:
    ctrl = m.cfg.controller
    for drone, track in m.tracks.items():
        ax.plot(track.t, track.E, lw=1.0, label=drone)
    ax.axhline(ctrl.E_min, color="tab:red", lw=1.0, label=f"E_min = {ctrl.E_min:g}")
    ax.axhline(ctrl.E_max, color="grey", lw=0.8, ls="--", label=f"E_max = {ctrl.E_max:g}")
    ax.set(xlabel="t (s)", ylabel="E", title="battery of each drone")
    ax.legend(fontsize=8, loc="lower left", ncols=2)


def _trajectories(ax: Axes, m: Mission, phi: np.ndarray) -> None:
    f = m.cfg.field.grid()
    image = ax.imshow(phi, origin="lower", extent=(f.x_min, f.x_max, f.y_min, f.y_max), vmin=0.0, vmax=1.0, cmap="viridis")
    ax.figure.colorbar(image, ax=ax, shrink=0.8, label="φ")
    pads = {d.id: d.pad for d in m.cfg.drones}
    for drone, track in m.tracks.items():
        # only where it covered ground: the climb off its pad and the landing say nothing of the search
        line, = ax.plot(np.where(track.covering, track.x, np.nan), np.where(track.covering, track.y, np.nan), lw=0.7, label=drone)
        ax.plot(track.x[-1:], track.y[-1:], "^", color=line.get_color(), ms=6)
        if drone in pads:
            ax.plot(*pads[drone], "s", color=line.get_color(), ms=6, mec="white")
    ax.set(xlabel="x (m)", ylabel="y (m)", title=f"trajectories over φ at t = {m.duration:.0f} s (■ pad, ▲ last)")
    ax.legend(fontsize=8, loc="upper right")


def _searching(ax: Axes, m: Mission, phi: np.ndarray) -> None:
    t = np.array([row["t"] for row in m.ticks]) - m.t0
    ax.step(t, [row["n"] for row in m.ticks], where="post", color="grey", lw=1.0, label="covering (n)")
    ax.step(t, [len(row["searching"].split(",")) if row["searching"] else 0 for row in m.ticks],
            where="post", color="tab:blue", lw=1.2, label="searching")
    ax.set(xlabel="t (s)", ylabel="drones", title="drones covering and searching", ylim=(-0.2, len(m.cfg.drones) + 0.5))
    ax.yaxis.set_major_locator(MaxNLocator(integer=True))
    ax.legend(fontsize=8, loc="upper right")


# file name → (what it shows, how it is drawn)
PLOTS: dict[str, tuple[str, Callable[[Axes, Mission, np.ndarray], None]]] = {
    "J.png": ("J(t) against γ and the sweep bound J_ub; shaded where the certificate was in force (paper Fig. 13)", _certificate),
    "battery.png": ("every drone's battery E(t) against E_min (paper Fig. 12)", _battery),
    "trajectories.png": ("trajectories over the final φ (paper Fig. 7)", _trajectories),
    "searching.png": ("drones covering ground and searching over time", _searching),
}


def write(out: Path, m: Mission, phi: np.ndarray) -> list[Path]:
    """Every plot of ``PLOTS`` into ``out``; ``phi`` is φ at the last tick."""
    written = []
    for name, (_, draw) in PLOTS.items():
        fig, ax = plt.subplots(figsize=(7.0, 4.2), layout="constrained")
        draw(ax, m, phi)
        fig.savefig(out / name, dpi=DPI)
        plt.close(fig)
        written.append(out / name)
    return written
