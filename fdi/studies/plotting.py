"""Plots in the style of the paper's figures (matplotlib, no display needed)."""

import numpy as np

from ..model import STATE_NAMES, STATE_UNITS

__all__ = ["plot_residuals", "plot_states", "pyplot"]


def pyplot():
    """matplotlib's pyplot on the Agg backend (no display needed)."""
    import matplotlib  # lazy: importing matplotlib costs ~0.3 s, and most commands draw nothing
    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt  # lazy: as above
    return plt


def plot_residuals(t, rnorm, threshold, path=None, fault_time=None, latch_times=None, title=None,
                   stop_time=None):
    """One panel per evaluated residual ``||rbar_i||`` against the threshold.

    Parameters
    ----------
    t : array_like, shape (N,)
    rnorm : array_like, shape (N, k)
    threshold : float
    path : str or Path, optional
        Where to save the PNG; the figure is returned either way.
    fault_time : float, optional
        Drawn as a vertical line.
    latch_times : sequence of float or None, optional
        Marked on each panel.
    """
    plt = pyplot()
    rnorm = np.atleast_2d(np.asarray(rnorm))
    t = np.asarray(t)
    k = rnorm.shape[1]
    zoom = fault_time is not None
    fig, axes = plt.subplots(k, 2 if zoom else 1, figsize=(11 if zoom else 8, 2.1 * k + 0.6), squeeze=False,
                             gridspec_kw={"width_ratios": [2.2, 1]} if zoom else None)
    for i in range(k):
        for col, ax in enumerate(axes[i]):
            sel = slice(None)
            if col == 1:
                sel = (t >= fault_time - 0.2) & (t <= fault_time + 0.8)
            ax.plot(t[sel], rnorm[sel, i], lw=0.8, color="C0", label=fr"$\|\bar r_{i + 1}\|$")
            ax.axhline(threshold, color="C3", ls="--", lw=0.9, label="threshold")
            if fault_time is not None:
                ax.axvline(fault_time, color="0.4", ls=":", lw=0.9, label="fault")
            if stop_time is not None and (col == 0 or stop_time <= fault_time + 0.8):
                ax.axvline(stop_time, color="C2", ls="-.", lw=0.8, label="stop")
            if latch_times is not None and latch_times[i] is not None:
                ax.plot([latch_times[i]], [threshold], "v", color="C3", ms=7,
                        label=f"flag {i + 1} at {latch_times[i]:.3f} s")
            top = float(np.nanmax(rnorm[:, i])) if rnorm.size else 1.0
            ax.set_ylim(0, max(3 * threshold, 1.1 * top))
            ax.grid(alpha=0.3)
            if col == 0:
                ax.set_ylabel(f"r{i + 1}")
                ax.legend(loc="upper left", fontsize=7, ncol=5)
    axes = axes[:, 0] if not zoom else axes
    if zoom:
        axes[0, 1].set_title("around the fault", fontsize=9)
        axes[-1, 1].set_xlabel("time [s]")
        axes = axes[:, 0]
    axes[-1].set_xlabel("time [s]")
    if title:
        axes[0].set_title(title)
    fig.tight_layout()
    if path is not None:
        fig.savefig(path, dpi=110)
        plt.close(fig)
    return fig


def plot_states(t, x, path=None, title=None):
    """The six states over time."""
    plt = pyplot()
    fig, axes = plt.subplots(3, 2, figsize=(9, 6), sharex=True)
    for j, ax in enumerate(axes.T.ravel()):
        ax.plot(t, x[:, j], lw=0.8)
        ax.set_ylabel(f"{STATE_NAMES[j]} [{STATE_UNITS[j]}]")
        ax.grid(alpha=0.3)
    for ax in axes[-1]:
        ax.set_xlabel("time [s]")
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    if path is not None:
        fig.savefig(path, dpi=110)
        plt.close(fig)
    return fig
