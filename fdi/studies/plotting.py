"""Plots in the style of the paper's figures (matplotlib, no display needed)."""

import numpy as np

from ..model import STATE_NAMES, STATE_UNITS

__all__ = ["plot_residuals", "plot_states", "plot_path", "pyplot"]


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
    _margins(fig, top=0.45 if title or zoom else 0.15)
    if path is not None:
        fig.savefig(path, dpi=110)
        plt.close(fig)
    return fig


def _margins(fig, left=0.95, right=0.15, bottom=0.5, top=0.15, hspace=0.45, wspace=0.2):
    """Fixed margins in inches (the y labels, the time axis, a title) instead of ``tight_layout``, which costs
    ~0.6 s a figure: most of what a short ``fdi simulate`` or ``fdi cosim`` spends after its run."""
    w, h = fig.get_size_inches()
    fig.subplots_adjust(left=left / w, right=1 - right / w, bottom=bottom / h, top=1 - top / h, hspace=hspace,
                        wspace=wspace)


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


def _at(t, v):
    """Index of the sample at time ``v`` (None stays None)."""
    if v is None:
        return None
    return int(np.clip(np.searchsorted(t, v - 1e-9), 0, len(t) - 1))


def plot_severity(series, path=None, truth=None, title=None):
    """Each flagged wheel's fault size as the data after its latch come in: the estimate and its interval against
    the end of the window used (:func:`fdi.severity.severity_over_time`), and the injected size when known.

    Parameters
    ----------
    series : dict
        ``{wheel: [SeverityEstimate, ...]}``.
    path : str or Path, optional
        Where to save the PNG; the figure is returned either way.
    truth : dict, optional
        ``{wheel: rho}`` injected (a simulation's faults).
    """
    plt = pyplot()
    wheels = sorted(series)
    fig, axes = plt.subplots(1, len(wheels), figsize=(4.6 * len(wheels) + 0.6, 3.6), squeeze=False)
    for a, w in zip(axes[0], wheels):
        ests = series[w]
        te = np.array([e.window[1] for e in ests])
        est = np.array([e.estimate for e in ests])
        a.fill_between(te, [e.low for e in ests], [e.high for e in ests], color="C0", alpha=0.25,
                       label=f"{ests[-1].level:.0%} interval")
        a.plot(te, est, color="C0", lw=1.4, label=r"estimate $\hat\rho$")
        if truth and w in truth:
            a.axhline(truth[w], color="C3", ls="--", lw=1.0, label=fr"injected $\rho$ = {truth[w]:g}")
        a.set_xlabel("end of the data used [s]")
        a.set_ylabel(r"lost fraction $\rho$")
        a.set_ylim(-0.05, 1.15)
        a.grid(alpha=0.3)
        a.set_title(f"wheel {w} (onset {ests[-1].onset:.3f} s)", fontsize=10)
        a.legend(fontsize=8, loc="lower right")
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    if path is not None:
        fig.savefig(path, dpi=110)
        plt.close(fig)
    return fig


def plot_path(t, x, ref, rnorm, threshold, path=None, fault_time=None, latch_times=None, stop_time=None,
              title=None, switch_time=None, switch_label=None):
    """The X-Y path of a moving robot beside its evaluated residuals.

    Left: the true path (solid) and the reference (dashed), with the start, the
    fault point, each flag's latch point and the stop point marked.  Right: one
    panel per residual ``||rbar_i||`` against the threshold, with the same events.

    Parameters
    ----------
    t : array_like, shape (N,)
    x : array_like, shape (N, 6)
        True states (``X, Y`` are the first two columns).
    ref : array_like, shape (N, 3) or None
        Reference pose ``(X, Y, phi)``.
    rnorm : array_like, shape (N, k)
    threshold : float
    path : str or Path, optional
        Where to save the PNG; the figure is returned either way.
    fault_time, stop_time : float, optional
    latch_times : sequence of float or None, optional
    title : str, optional
    switch_time, switch_label : float and str, optional
        Where the supervisor switched to carrying on (``on_fault``), and what it switched to.
    """
    plt = pyplot()
    t = np.asarray(t)
    x = np.asarray(x)
    rnorm = np.atleast_2d(np.asarray(rnorm))
    k = rnorm.shape[1]
    latch_times = list(latch_times) if latch_times is not None else [None] * k
    fig = plt.figure(figsize=(15, 6))
    gs = fig.add_gridspec(2 * k, 3, width_ratios=[1.15, 0.6, 1.35], wspace=0.28, hspace=0.5)
    ax = fig.add_subplot(gs[:, 0])
    ks = _at(t, stop_time)
    if ref is not None:
        ref = np.asarray(ref)
        end = len(t) if ks is None else ks + 1
        ax.plot(ref[:end, 0], ref[:end, 1], ls="--", color="0.45", lw=1.0, label="reference")
        if end < len(t):
            ax.plot(ref[end - 1:, 0], ref[end - 1:, 1], ls=":", color="0.75", lw=0.9, label="reference after the stop")
    events = []
    kf = _at(t, fault_time)
    if kf is not None:
        events.append((kf, dict(marker="X", color="C3", ms=11, ls="none", label=f"fault at {fault_time:.3f} s")))
    markers = ["v", "^", "<", ">", "d"]
    for i, lt in enumerate(latch_times):
        kl = _at(t, lt)
        if kl is not None:
            events.append((kl, dict(marker=markers[i % len(markers)], color=f"C{i + 4}", ms=9, mfc="none", mew=1.8,
                                    ls="none", label=f"flag {i + 1} at {lt:.3f} s")))
    kw = _at(t, switch_time)
    if kw is not None:
        events.append((kw, dict(marker="*", color="C1", ms=13, ls="none",
                                label=f"{switch_label or 'switch'} from {switch_time:.3f} s")))
    if ks is not None:
        events.append((ks, dict(marker="s", color="C2", ms=8, mfc="none", mew=1.8, ls="none",
                                label=f"stop at {stop_time:.3f} s")))
        events.append((len(t) - 1, dict(marker="s", color="C2", ms=5, ls="none", label="rest")))
    axes_path = [ax]
    if events:
        ins = fig.add_subplot(gs[:k, 1])
        axes_path.append(ins)
    for a in axes_path:
        if ref is not None:
            a.plot(ref[:end, 0], ref[:end, 1], ls="--", color="0.45", lw=1.0)
        a.plot(x[:, 0], x[:, 1], color="C0", lw=1.2, label="robot (true)" if a is ax else None)
        for kk, style in events:
            a.plot([x[kk, 0]], [x[kk, 1]], **(style if a is ax else dict(style, label=None)))
    ax.plot(x[0, 0], x[0, 1], "o", color="k", ms=6, label="start")
    if events:
        ke = [kk for kk, _ in events]
        lo, hi = min(ke), max(ke)
        pts = x[max(0, lo - 300):hi + 1, :2]
        c = 0.5 * (pts.min(axis=0) + pts.max(axis=0))
        half = max(0.5 * float(np.ptp(pts, axis=0).max()) * 1.3, 2e-3)
        ins.set_xlim(c[0] - half, c[0] + half)
        ins.set_ylim(c[1] - half, c[1] + half)
        ins.set_aspect("equal", adjustable="box")
        ins.tick_params(labelsize=7)
        ins.xaxis.set_major_locator(plt.MaxNLocator(4))
        ins.yaxis.set_major_locator(plt.MaxNLocator(5))
        ins.grid(alpha=0.3)
        ins.set_title("zoom: around the fault" if kf is not None else "zoom: around the stop", fontsize=9)
        ax.indicate_inset_zoom(ins, edgecolor="0.5")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("X [m]")
    ax.set_ylabel("Y [m]")
    ax.grid(alpha=0.3)
    ax.set_title("path" if title is None else title, fontsize=10)
    lax = fig.add_subplot(gs[k:, 1])
    lax.axis("off")
    lax.legend(*ax.get_legend_handles_labels(), loc="center", fontsize=8, frameon=False)
    axes = [fig.add_subplot(gs[2 * i:2 * i + 2, 2]) for i in range(k)]
    for i, a in enumerate(axes):
        a.plot(t, rnorm[:, i], lw=0.8, color="C0", label=fr"$\|\bar r_{i + 1}\|$")
        a.axhline(threshold, color="C3", ls="--", lw=0.9, label="threshold")
        if fault_time is not None:
            a.axvline(fault_time, color="0.4", ls=":", lw=0.9, label="fault")
        if stop_time is not None:
            a.axvline(stop_time, color="C2", ls="-.", lw=0.8, label="stop")
        if latch_times[i] is not None:
            a.plot([latch_times[i]], [threshold], "v", color="C3", ms=7, label=f"flag {i + 1}")
        top = float(np.nanmax(rnorm[:, i])) if rnorm.size else 1.0
        a.set_ylim(0, max(3 * threshold, 1.1 * top))
        a.set_ylabel(f"r{i + 1}")
        a.grid(alpha=0.3)
        a.legend(loc="upper left", fontsize=7, ncol=5)
        if i < k - 1:
            a.tick_params(labelbottom=False)
    axes[-1].set_xlabel("time [s]")
    axes[0].set_title("evaluated residuals", fontsize=10)
    fig.subplots_adjust(left=0.05, right=0.985, top=0.93, bottom=0.09)
    if path is not None:
        fig.savefig(path, dpi=110)
        plt.close(fig)
    return fig
