"""The paper's figures 1.2-1.4 for a run: formation in 3-D, consensus on x, on v_x.

Off-screen (Agg); each function writes one PNG and returns its path.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

__all__ = ["formation_3d", "consensus_x", "consensus_vx", "all_figures"]


def _colors(n: int):
    cmap = plt.get_cmap("tab10" if n <= 10 else "viridis")
    return [cmap(i if n <= 10 else i / max(n - 1, 1)) for i in range(n)]


def formation_3d(path: Path, t: np.ndarray, ids, eta: np.ndarray, H: np.ndarray, title: str = "") -> Path:
    """Fig. 1.2: trajectories (NED, depth down), start circles, final formation outlined."""
    fig = plt.figure(figsize=(7, 6))
    ax = fig.add_subplot(projection="3d")
    n = eta.shape[1]
    cols = _colors(n)
    show_labels = n <= 12
    for i in range(n):
        ax.plot(
            eta[:, i, 0],
            eta[:, i, 1],
            eta[:, i, 2],
            color=cols[i],
            lw=1.0,
            label=f"AUV {ids[i]}" if show_labels else None,
        )
        ax.scatter(*eta[0, i, :3], color=cols[i], marker="o", s=18)
        ax.scatter(*eta[-1, i, :3], color=cols[i], marker="s", s=24)
    final = eta[-1, :, :3]
    order = np.argsort(H[:, 0] + 1e-3 * H[:, 1]) if n <= 12 else np.arange(n)
    if n <= 12:
        ax.plot(final[order, 0], final[order, 1], final[order, 2], "k--", lw=0.8, label="final formation")
    ax.set_xlabel("x north (m)")
    ax.set_ylabel("y east (m)")
    ax.set_zlabel("z down (m)")
    ax.invert_zaxis()
    ax.set_title(title or "Formation control")
    if show_labels:
        ax.legend(fontsize=7, loc="upper left")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return Path(path)


def _time_plot(path: Path, t: np.ndarray, ids, series: np.ndarray, ylabel: str, title: str) -> Path:
    fig, ax = plt.subplots(figsize=(7, 4))
    n = series.shape[1]
    cols = _colors(n)
    for i in range(n):
        ax.plot(t, series[:, i], color=cols[i], lw=1.0, label=f"AUV {ids[i]}" if n <= 12 else None)
    ax.set_xlabel("t (s)")
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.grid(True, alpha=0.3)
    if n <= 12:
        ax.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return Path(path)


def consensus_x(path: Path, t, ids, eta, H) -> Path:
    """Fig. 1.3: the virtual-leader estimate x_i - H_i,x of every vehicle reaching consensus."""
    return _time_plot(path, t, ids, eta[:, :, 0] - H[None, :, 0], "x_i - H_i,x (m)", "Consensus on position x")


def consensus_vx(path: Path, t, ids, eta_dot) -> Path:
    """Fig. 1.4: the north velocity of every vehicle reaching consensus."""
    return _time_plot(path, t, ids, eta_dot[:, :, 0], "v_x (m/s)", "Consensus on linear velocity x")


def all_figures(folder: Path, t, ids, eta, eta_dot, H, title: str = "") -> list[Path]:
    folder = Path(folder)
    return [
        formation_3d(folder / "formation_3d.png", t, ids, eta, H, title),
        consensus_x(folder / "consensus_x.png", t, ids, eta, H),
        consensus_vx(folder / "consensus_vx.png", t, ids, eta_dot),
    ]
