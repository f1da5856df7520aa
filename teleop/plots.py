"""Figures in the layout of 5.1-5.19: top q_m and q_s, bottom tau_e and tau_mc."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from channel.loop import percentile  # noqa: E402
from common.simulator import Trace  # noqa: E402


def plot_run(trace: Trace, title: str, path: Path, column: int = 0) -> Path:
    """Write the two-panel figure of one scenario of a trace as PNG."""
    t = trace.t_s
    s = trace.signals
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    top.plot(t, s["q_m"][:, column], label="$q_m$")
    top.plot(t, s["q_s"][:, column], "--", label="$q_s$")
    top.set_ylabel("joint position (rad)")
    top.legend(loc="upper right")
    top.grid(True, alpha=0.3)
    bottom.plot(t, s["tau_e"][:, column], label=r"$\tau_e$")
    bottom.plot(t, s["tau_mc"][:, column], "--", label=r"$\tau_{mc}$")
    bottom.set_ylabel("torque (N m)")
    bottom.set_xlabel("time (s)")
    bottom.legend(loc="upper right")
    bottom.grid(True, alpha=0.3)
    contact = s["contact"][:, column]
    if contact.any():
        edges = np.flatnonzero(np.diff(contact.astype(int)))
        for ax in (top, bottom):
            for e in edges[:40]:
                ax.axvline(t[e], color="grey", linestyle="-.", linewidth=0.5)
    for ax in (top, bottom):
        lim = np.nanmax(np.abs(ax.get_ylim()))
        if not np.isfinite(lim) or lim > 1e3:
            ax.set_yscale("symlog", linthresh=1.0)
    fig.suptitle(title)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


VERDICT_LEVEL = {"unstable": 0.0, "marginal": 0.5, "stable": 1.0}


def plot_sweep(rows: list[dict[str, Any]], path: Path) -> Path:
    """Heat maps of the verdict (common.verdict) per controller over delay x stiffness."""
    controllers = list(dict.fromkeys(r["controller"] for r in rows))
    fig, axes = plt.subplots(1, len(controllers), figsize=(4 * len(controllers), 3.8), squeeze=False)
    for ax, c in zip(axes[0], controllers, strict=True):
        mine = [r for r in rows if r["controller"] == c]
        delays = sorted({r["delay_s"] for r in mine})
        ks = sorted({r["stiffness_nm_per_rad"] for r in mine})
        grid = np.zeros((len(delays), len(ks)))
        for r in mine:
            grid[delays.index(r["delay_s"]), ks.index(r["stiffness_nm_per_rad"])] = VERDICT_LEVEL[r["verdict"]]
        ax.pcolormesh(ks, delays, grid, cmap="RdYlGn", vmin=0, vmax=1, shading="nearest")
        ax.set_xscale("log")
        ax.set_title(f"{c}: green stable, yellow marginal, red unstable", fontsize=8)
        ax.set_xlabel("wall stiffness (N m/rad)")
        ax.set_ylabel("one-way delay (s)")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def plot_frequency_map(rows: list[dict[str, Any]], path: Path) -> Path:
    """Forced response (force felt, relative) over delay x operator frequency, resonances f = (2n+1)/(4T)
    drawn, and the verdict of each delay (which does not depend on the frequency) beside it."""
    delays = sorted({r["delay_s"] for r in rows})
    freqs = sorted({r["frequency_hz"] for r in rows})
    grid = np.full((len(delays), len(freqs)), np.nan)
    for r in rows:
        grid[delays.index(r["delay_s"]), freqs.index(r["frequency_hz"])] = np.log10(max(r["force_rel"], 1e-3))
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(9, 4), gridspec_kw={"width_ratios": [6, 1]}, sharey=True)
    mesh = ax.pcolormesh(freqs, delays, np.clip(grid, -1, 3), cmap="magma", shading="nearest")
    fig.colorbar(mesh, ax=ax, label="log10 force rel. (forced, thesis sine)")
    t = np.linspace(max(min(delays), 0.02), max(delays), 200)
    for n in range(6):
        ax.plot((2 * n + 1) / (4 * t), t, "c--", lw=0.8)
    ax.set_xlim(min(freqs), max(freqs))
    ax.set_xlabel("operator frequency (Hz); dashed: f = (2n+1)/(4T)")
    ax.set_ylabel("one-way delay T (s)")
    for d in delays:
        words = sorted({r["verdict"] for r in rows if r["delay_s"] == d})
        level = min(VERDICT_LEVEL[w] for w in words)
        bx.scatter([0], [d], c=[level], cmap="RdYlGn", vmin=0, vmax=1, s=120, marker="s")
        bx.text(0.3, d, "/".join(words), va="center", fontsize=7)
    bx.set_xlim(-0.5, 2.5)
    bx.set_xticks([])
    bx.set_title("verdict", fontsize=8)
    c = rows[0]["controller"]
    ax.set_title(f"{c}, free space: forced response by frequency; verdict (right) by delay alone", fontsize=9)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def plot_delays(delays_ms: dict[str, np.ndarray], path: Path) -> Path:
    """Histogram (log counts) of the one-way delay of each direction of a live run."""
    fig, axes = plt.subplots(1, len(delays_ms), figsize=(5 * len(delays_ms), 3.5), squeeze=False)
    for ax, (name, d) in zip(axes[0], delays_ms.items(), strict=True):
        if len(d):
            ax.hist(d, bins=200, log=True)
            ordered = sorted(d.tolist())
            p50, p99 = percentile(ordered, 50), percentile(ordered, 99)  # as `teleop report` gives them
            ax.set_title(f"{name}: p50 {p50:.2f} ms, p99 {p99:.2f} ms, max {d.max():.2f} ms", fontsize=9)
        ax.set_xlabel("one-way delay (ms)")
        ax.set_ylabel("messages")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def plot_learning(
    t_s: np.ndarray,
    position_error_rad: np.ndarray,
    fuzzy_nm: np.ndarray,
    model_error_nm: np.ndarray,
    title: str,
    path: Path,
) -> Path:
    """Learning curve of one run: tracking error q_m(t-T) - q_s (top); the fuzzy output against the
    true model error tau* it should learn (common.learning), both as 1 s running means (bottom)."""
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(8, 5.5), sharex=True)
    every = slice(None, None, 4)  # 250 points a second are plenty at this size
    top.plot(t_s[every], position_error_rad[every], lw=0.6)
    top.set_ylabel("$q_m(t-T) - q_s$ (rad)")
    top.grid(True, alpha=0.3)
    window = max(1, int(round(1.0 / float(t_s[1] - t_s[0]))))
    kernel = np.ones(window) / window
    for y, label, style in ((model_error_nm, r"model error $\tau^*$", "-"), (fuzzy_nm, "fuzzy output", "--")):
        bottom.plot(t_s[every], y[every], style, lw=0.3, alpha=0.35)
        mean = np.convolve(np.nan_to_num(y), kernel, mode="same")
        bottom.plot(t_s[every], mean[every], style, label=label + " (1 s mean)")
    bottom.set_ylabel("torque (N m)")
    bottom.set_xlabel("time (s)")
    bottom.legend(loc="upper right", fontsize=8)
    bottom.grid(True, alpha=0.3)
    for ax in (top, bottom):
        lim = np.nanmax(np.abs(ax.get_ylim()))
        if not np.isfinite(lim) or lim > 1e3:
            ax.set_yscale("symlog", linthresh=1.0)
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=80)
    plt.close(fig)
    return path
