"""The figures of ``python -m gammawatch.sitl paper --plot``: J(t) against γ (Figs. 5–6), final φ (Fig. 7)."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import matplotlib

matplotlib.use("Agg")  # files only: no display on CI or a companion computer
import matplotlib.pyplot as plt

if TYPE_CHECKING:
    from .paper import PaperConfig, Trace

COLOURS = {"gradient": "tab:blue", "santos": "tab:green", "cbf": "goldenrod"}
LABELS = {"gradient": "gradient (Sugimoto 2015)", "santos": "Santos et al. 2019", "cbf": "constraint-based (18)"}


def plot(path: Path, traces: dict[str, Trace], cfg: PaperConfig, scenario: str) -> None:
    f = cfg.field
    fig = plt.figure(figsize=(4.2 * (1 + len(traces)), 4.0), layout="constrained")
    grid = fig.add_gridspec(1, 1 + len(traces), width_ratios=[1.6] + [1.0] * len(traces))
    ax = fig.add_subplot(grid[0, 0])
    for name, trace in traces.items():
        ax.plot(trace.t, trace.J, color=COLOURS[name], label=LABELS[name], lw=1.2)
    ax.axhline(cfg.search.gamma, color="tab:red", lw=1.0, label=f"γ = {cfg.search.gamma:g}")
    ax.set(xlabel="t (s)", ylabel="J", title=f"{scenario}: J(t), {len(cfg.initial)} drones")
    ax.legend(fontsize=8, loc="lower left")
    for k, (name, trace) in enumerate(traces.items(), start=1):
        axm = fig.add_subplot(grid[0, k])
        image = axm.imshow(
            trace.phi_end, origin="lower", extent=(f.x_min, f.x_max, f.y_min, f.y_max),
            vmin=0.0, vmax=1.0, cmap="viridis",
        )
        axm.plot(trace.p_end[:, 0], trace.p_end[:, 1], "w^", ms=6)
        axm.set(title=f"φ at t = {trace.t[-1] + cfg.dt:g} s: {name}", xlabel="x (m)", ylabel="y (m)")
    fig.colorbar(image, ax=fig.axes[1:], shrink=0.8, label="φ")
    fig.savefig(path, dpi=110)
    plt.close(fig)
