"""Plots of a run (the paper's Figs. 8-17) and the Markdown report that puts the runs side by side.

From a trace (``sil.trace``): control input over time (Figs. 8/15), time history of x and y
(Figs. 10/16), phase plane (Fig. 11), 3D phase plane over time (Figs. 12/17). PNG through
matplotlib's Agg backend (no display needed). The report reads each run's ``metrics.json``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from sil.analysis.trace import Trace  # noqa: E402

#: Points per curve: a 150,000-sample run is decimated for the plots (every n-th sample; the
#: envelope of a chaotic signal is kept well at 20,000 points).
MAX_POINTS = 20_000


def _decimate(tr: Trace) -> Trace:
    step = max(1, len(tr) // MAX_POINTS)
    return Trace(*(getattr(tr, c)[::step] for c in ("tau", "x", "y", "u_cmd", "u_applied", "latency_us")))


def _engage_line(ax: Any, engage: float | None) -> None:
    if engage is not None:
        ax.axvline(engage, color="0.4", lw=0.8, ls="--", label=f"engaged at {engage:g}")


def _save(fig: Any, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_run(tr: Trace, out: Path, title: str, engage: float | None) -> dict[str, Path]:
    """Write the four figures of one run into ``out``; returns {figure name: path}."""
    out.mkdir(parents=True, exist_ok=True)
    d = _decimate(tr)
    paths: dict[str, Path] = {}

    fig, ax = plt.subplots(figsize=(8, 3.2))
    ax.plot(d.tau, d.u_applied, lw=0.6, label="u applied (actuator output)")
    ax.plot(d.tau, d.u_cmd, lw=0.4, alpha=0.6, label="u commanded (torque frame)")
    _engage_line(ax, engage)
    ax.set(xlabel="tau", ylabel="u", title=f"{title}: control input (Figs. 8/15)")
    ax.legend(loc="upper left", fontsize=7)
    paths["control"] = _save(fig, out / "control_input.png")

    fig, axes = plt.subplots(2, 1, figsize=(8, 4.5), sharex=True)
    for ax, v, name in ((axes[0], d.x, "x"), (axes[1], d.y, "y")):
        ax.plot(d.tau, v, lw=0.5)
        _engage_line(ax, engage)
        ax.set_ylabel(name)
    axes[0].set_title(f"{title}: time history of x and y (Figs. 10/16)")
    axes[1].set_xlabel("tau")
    paths["time"] = _save(fig, out / "time_history.png")

    fig, ax = plt.subplots(figsize=(5, 5))
    pre = d.tau < (engage if engage is not None else math.inf)
    ax.plot(d.x[pre], d.y[pre], lw=0.3, color="0.6", label="before engagement")
    ax.plot(d.x[~pre], d.y[~pre], lw=0.5, color="C3", label="after engagement")
    ax.set(xlabel="x", ylabel="y", title=f"{title}: phase plane (Fig. 11)")
    ax.legend(loc="upper left", fontsize=7)
    paths["phase"] = _save(fig, out / "phase_plane.png")

    fig = plt.figure(figsize=(7, 5))
    ax3 = fig.add_subplot(projection="3d")
    ax3.plot(d.tau[pre], d.x[pre], d.y[pre], lw=0.3, color="0.6")
    ax3.plot(d.tau[~pre], d.x[~pre], d.y[~pre], lw=0.4, color="C3")
    ax3.set(xlabel="tau", ylabel="x", zlabel="y", title=f"{title}: 3D phase plane (Figs. 12/17)")
    paths["phase3d"] = _save(fig, out / "phase_plane_3d.png")
    return paths


def _fmt(v: Any, spec: str = ".4g") -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "n/a"
    if isinstance(v, int):
        return str(v)
    return format(v, spec)


def _get(m: dict[str, Any], path: str) -> Any:
    cur: Any = m
    for key in path.split("."):
        if not isinstance(cur, dict) or key not in cur:
            return None
        cur = cur[key]
    return cur


ROWS: tuple[tuple[str, str, str], ...] = (
    ("Lyapunov exponent before engagement (per tau)", "lyapunov.before", ".4f"),
    ("Lyapunov exponent after engagement, last window (per tau)", "lyapunov.after", ".4f"),
    ("Orbit half peak-to-peak x, last window", "orbit.x_half_pp", ".4g"),
    ("Orbit half peak-to-peak y, last window", "orbit.y_half_pp", ".4g"),
    ("Max distance from origin, last window", "orbit.r_max", ".4g"),
    ("Peak u after engagement", "control.u_peak", ".4g"),
    ("RMS u after engagement", "control.u_rms", ".4g"),
    ("Peak u, last window", "control_last.u_peak", ".4g"),
    ("RMS u, last window", "control_last.u_rms", ".4g"),
    ("State-to-torque latency p50 (us)", "latency_us.p50", ".0f"),
    ("State-to-torque latency p99 (us)", "latency_us.p99", ".0f"),
    ("State-to-torque latency max (us)", "latency_us.max", ".0f"),
    ("Deadline misses (firmware)", "firmware_deadline_misses", "d"),
    ("Rejected frames (firmware, all causes)", "rejected_frames", "d"),
    ("Torque frames rejected (actuator side, all causes)", "torque_rejected", "d"),
    ("Samples", "samples", "d"),
    ("Lock-step samples per wall second", "rate_samples_per_s", ".0f"),
)


def write_report(
    path: Path, runs: Sequence[tuple[str, dict[str, Any], dict[str, Path]]], notes: Sequence[str] = ()
) -> None:
    """Markdown: a table with one column per run (name, metrics, figures), the figures, notes."""
    lines = ["# Chaos control of the gear pair over SocketCAN: results", ""]
    if runs:
        m0 = runs[0][1]
        cfg = m0.get("config", {})
        lines += [
            f"Scenario: f_e = {cfg.get('f_e')}, controller engaged at tau = {cfg.get('engage')}, "
            f"duration {cfg.get('duration')} tau (sample 0.01), mode {cfg.get('mode')}, "
            f"numeric {cfg.get('numeric')}; bus {cfg.get('iface')}"
            + (" inside user-mode Linux." if m0.get("uml") else "."),
            "",
        ]
        act = cfg.get("actuator", {})
        if act:
            lines += [
                "Actuator: delay {delay} tau, bandwidth {bw} Hz (T = {tc:.4g} tau), rate limit {rate}/tau, "
                "|u| <= {umax}, frame LSB {lsb}, DAC LSB {dac}; torque applied at offset {off} tau "
                "into the sample (lock-step).".format(
                    delay=act.get("delay"),
                    bw=act.get("bandwidth_hz"),
                    tc=act.get("time_constant", float("nan")),
                    rate=act.get("rate_limit"),
                    umax=act.get("u_max"),
                    lsb=act.get("frame_lsb"),
                    dac=act.get("dac_lsb") or "none",
                    off=cfg.get("apply_offset"),
                ),
                "",
            ]
    header = "| | " + " | ".join(name for name, _, _ in runs) + " |"
    lines += [header, "|---" * (len(runs) + 1) + "|"]
    for label, key, spec in ROWS:
        cells = [_fmt(_get(m, key), spec) for _, m, _ in runs]
        if all(c == "n/a" for c in cells):
            continue
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    lines.append("")
    method = next((_get(m, "lyapunov.method") for _, m, _ in runs if _get(m, "lyapunov.method")), None)
    if method:
        lines += [f"Lyapunov exponents: {method}", ""]
    for note in notes:
        lines += [note, ""]
    for name, _, figs in runs:
        lines += [f"## {name}", ""]
        for key, p in figs.items():
            rel = p.relative_to(path.parent) if p.is_relative_to(path.parent) else p
            lines.append(f"![{name} {key}]({rel.as_posix()})")
        lines.append("")
    path.write_text("\n".join(lines))


def plot_comparison(traces: Sequence[tuple[str, Trace]], out: Path, engage: float, title: str) -> Path:
    """x over time of several runs in one figure (e.g. GPC with d = 0 against the right d)."""
    fig, ax = plt.subplots(figsize=(8, 3.5))
    for name, tr in traces:
        d = _decimate(tr)
        ax.plot(d.tau, d.x, lw=0.5, label=name)
    _engage_line(ax, engage)
    ax.set(xlabel="tau", ylabel="x", title=title)
    ax.legend(loc="upper left", fontsize=7)
    return _save(fig, out)


__all__ = ["plot_run", "write_report", "plot_comparison", "np"]
