"""The map of a sweep: heatmaps (PNG, matplotlib Agg) and a Markdown section.

A run is *stabilised* when it ended ``ok`` with its largest Lyapunov exponent below
``lyap_max`` (default -0.01 per tau: clearly negative, beyond the estimator's spread) and its orbit's
half peak-to-peak in x below ``x_max`` (default 0.1: far inside the uncontrolled plant's orbit, whose
half peak-to-peak is about 1.3 at f_e = 30; an uncontrolled RK4 plant may settle on its own period-2
orbit with a negative exponent, so the exponent alone does not say the controller worked).

The panels are the combinations of the controllers and actuator presets in the results; each panel
is a heatmap over two swept numeric parameters (``x``, ``y``; the first two swept by default, one
gives a strip) whose colour is the share of the runs in a cell that were stabilised (the other
swept parameters and the seeds fall into the same cells), with the median exponent written in each
cell when the grid is small. Parameters with more than ``BINS_MAX`` distinct values (a Latin
hypercube) are cut into ``bins`` equal bins. The paper's operating point (f_e = 30 and the default
of every other parameter: sil.sweep.space.paper_value) is marked with a star where it lies on the map.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pyarrow as pa  # noqa: E402
from numpy.typing import NDArray  # noqa: E402

from sil.sweep.space import CATEGORICAL, paper_value  # noqa: E402

#: An axis with more distinct values than this is binned.
BINS_MAX = 16
#: Cells up to which the median exponent is written in each.
ANNOTATE_MAX = 160


@dataclass(frozen=True)
class Criterion:
    lyap_max: float = -0.01
    x_max: float = 0.1

    def text(self) -> str:
        return (
            f"status ok, largest Lyapunov exponent of the last window < {self.lyap_max:g} per tau and "
            f"x half peak-to-peak < {self.x_max:g}"
        )


def stabilised(t: pa.Table, crit: Criterion) -> NDArray[np.bool_]:
    status = np.array(t.column("status").to_pylist(), dtype=object)
    lyap = np.array(t.column("lyapunov").to_pylist(), dtype=float)
    xpp = np.array(t.column("x_half_pp").to_pylist(), dtype=float)
    with np.errstate(invalid="ignore"):
        out: NDArray[np.bool_] = (status == "ok") & (lyap < crit.lyap_max) & (xpp < crit.x_max)
    return out


def _col(t: pa.Table, name: str) -> NDArray[Any]:
    return np.array(t.column(name).to_pylist(), dtype=object if name in CATEGORICAL else float)


def numeric_axes(t: pa.Table, swept: Sequence[str]) -> list[str]:
    """The swept parameters that vary as numbers in the results (not the seeds)."""
    out = []
    for name in swept:
        if name in CATEGORICAL or name == "seed" or name not in t.column_names:
            continue
        if len({v for v in t.column(name).to_pylist() if v is not None}) > 1:
            out.append(name)
    return out


@dataclass
class _AxisCells:
    name: str
    index: NDArray[np.int64]  # the cell of each run
    labels: list[str]
    centres: NDArray[np.float64]

    @property
    def n(self) -> int:
        return len(self.labels)

    def position(self, value: float) -> float | None:
        """Where ``value`` lies on the axis in cell units, or None when outside it."""
        c = self.centres
        if not math.isfinite(value) or len(c) == 0:
            return None
        if len(c) == 1:
            return 0.0 if math.isclose(value, c[0]) else None
        half = (c[1] - c[0]) / 2, (c[-1] - c[-2]) / 2
        if value < c[0] - half[0] or value > c[-1] + half[1]:
            return None
        return float(np.interp(value, c, np.arange(len(c))))


def _cells(name: str, values: NDArray[np.float64], bins: int) -> _AxisCells:
    distinct = np.unique(values[np.isfinite(values)])
    if len(distinct) <= BINS_MAX:
        index = np.searchsorted(distinct, values)
        return _AxisCells(name, index.astype(np.int64), [f"{v:.4g}" for v in distinct], distinct)
    edges = np.linspace(distinct[0], distinct[-1], bins + 1)
    index = np.clip(np.searchsorted(edges, values, side="right") - 1, 0, bins - 1)
    centres = (edges[:-1] + edges[1:]) / 2
    return _AxisCells(name, index.astype(np.int64), [f"{v:.3g}" for v in centres], centres)


@dataclass
class Panel:
    controller: str
    actuator: str
    runs: int
    stabilised: int
    share: NDArray[np.float64]  # [y, x], NaN where no run
    median_lyap: NDArray[np.float64]
    paper: tuple[float, float] | None
    paper_run: dict[str, Any] | None


def _paper_number(name: str, actuator: str) -> float | None:
    v = paper_value(name, actuator)
    return float(v) if isinstance(v, int | float) and not isinstance(v, bool) else None


def _position(cells: _AxisCells | None, actuator: str) -> float | None:
    if cells is None:
        return 0.0
    v = _paper_number(cells.name, actuator)
    return None if v is None else cells.position(v)


def _panel_key(t: pa.Table) -> tuple[NDArray[Any], NDArray[Any]]:
    return _col(t, "controller"), _col(t, "actuator")


def build_panels(
    t: pa.Table, x: str | None, y: str | None, crit: Criterion, bins: int, axes: Sequence[str] = ()
) -> tuple[list[Panel], _AxisCells | None, _AxisCells | None]:
    ok = stabilised(t, crit)
    lyap = np.array(t.column("lyapunov").to_pylist(), dtype=float)
    ctrl, act = _panel_key(t)
    ax = _cells(x, _col(t, x), bins) if x else None
    ay = _cells(y, _col(t, y), bins) if y else None
    panels = []
    for c in sorted(set(ctrl)):
        for a in sorted(set(act)):
            sel = (ctrl == c) & (act == a)
            if not sel.any():
                continue
            nx, ny = (ax.n if ax else 1), (ay.n if ay else 1)
            share = np.full((ny, nx), np.nan)
            med = np.full((ny, nx), np.nan)
            ix = ax.index[sel] if ax else np.zeros(int(sel.sum()), np.int64)
            iy = ay.index[sel] if ay else np.zeros(int(sel.sum()), np.int64)
            oks, lys = ok[sel], lyap[sel]
            for j in range(ny):
                for i in range(nx):
                    cell = (ix == i) & (iy == j)
                    if cell.any():
                        share[j, i] = float(oks[cell].mean())
                        finite = lys[cell][np.isfinite(lys[cell])]
                        med[j, i] = float(np.median(finite)) if finite.size else np.nan
            px = _position(ax, a)
            py = _position(ay, a)
            paper = (px, py) if px is not None and py is not None else None
            panels.append(
                Panel(
                    c, a, int(sel.sum()), int(oks.sum()), share, med, paper, _paper_run(t, sel, ok, a, axes)
                )
            )
    return panels, ax, ay


def _paper_run(
    t: pa.Table, sel: NDArray[np.bool_], ok: NDArray[np.bool_], actuator: str, axes: Sequence[str]
) -> dict[str, Any] | None:
    """The run of this panel at the paper's operating point (every swept number at its paper value;
    a tuning left at the firmware's default counts as that default), if the sweep has it."""
    match = sel.copy()
    for name in axes:
        vals = _col(t, name)
        want = _paper_number(name, actuator)
        if want is None:
            continue
        if name.startswith(("gpc_", "smc_")):
            vals = np.where(np.isnan(vals), want, vals)
        with np.errstate(invalid="ignore"):
            match &= np.isclose(vals, want, rtol=1e-9, atol=1e-12) | (np.isinf(vals) & math.isinf(want))
    idx = np.flatnonzero(match)
    if idx.size == 0:
        return None
    i = int(idx[0])
    return {
        "lyapunov": t.column("lyapunov")[i].as_py(),
        "x_half_pp": t.column("x_half_pp")[i].as_py(),
        "stabilised": bool(ok[i]),
    }


def plot_map(
    panels: Sequence[Panel], ax: _AxisCells | None, ay: _AxisCells | None, path: Path, title: str
) -> Path:
    """One figure: a heatmap per (controller, actuator) panel."""
    controllers = sorted({p.controller for p in panels})
    actuators = sorted({p.actuator for p in panels})
    nr, nc = len(actuators), len(controllers)
    nx, ny = (ax.n if ax else 1), (ay.n if ay else 1)
    w = min(5.5, 1.5 + 0.35 * nx)
    h = min(4.5, 1.2 + (0.3 * ny if ay else 0.6))
    fig, axes = plt.subplots(
        nr, nc, figsize=(w * nc + 1.2, h * nr + 0.6), squeeze=False, layout="constrained"
    )
    im = None
    for p in panels:
        a = axes[actuators.index(p.actuator)][controllers.index(p.controller)]
        im = a.imshow(p.share, origin="lower", aspect="auto", cmap="RdYlGn", vmin=0.0, vmax=1.0)
        if nx * ny <= ANNOTATE_MAX:
            for j in range(ny):
                for i in range(nx):
                    v = p.median_lyap[j, i]
                    if math.isfinite(v):
                        a.text(i, j, f"{v:+.2f}", ha="center", va="center", fontsize=6)
        if p.paper is not None:
            a.plot(*p.paper, marker="*", ms=13, mfc="white", mec="black", mew=0.8, ls="none", label="paper")
        a.set_title(f"{p.controller.upper()}, {p.actuator}: {p.stabilised}/{p.runs} stabilised", fontsize=9)
        step_x = max(1, nx // 10)
        a.set_xticks(range(0, nx, step_x), ax.labels[::step_x] if ax else [""], fontsize=7)
        a.set_xlabel(ax.name if ax else "", fontsize=8)
        if ay:
            step_y = max(1, ny // 10)
            a.set_yticks(range(0, ny, step_y), ay.labels[::step_y], fontsize=7)
            a.set_ylabel(ay.name, fontsize=8)
        else:
            a.set_yticks([])
    for r in range(nr):
        for c in range(nc):
            if not any(p.actuator == actuators[r] and p.controller == controllers[c] for p in panels):
                axes[r][c].set_axis_off()
    fig.suptitle(title, fontsize=10)
    if im is not None:
        fig.colorbar(im, ax=axes, shrink=0.8, label="share stabilised (cell text: median exponent)")
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _runs_text(labels: Sequence[str], idx: Sequence[int]) -> str:
    """Cell indices as label ranges: 0, 1, 2, 5 -> "l0 to l2, l5"."""
    parts, start = [], None
    for k, i in enumerate(idx):
        if start is None:
            start = i
        if k + 1 == len(idx) or idx[k + 1] != i + 1:
            parts.append(labels[start] if start == i else f"{labels[start]} to {labels[i]}")
            start = None
    return ", ".join(parts)


def region_text(p: Panel, ax: _AxisCells | None, ay: _AxisCells | None) -> str:
    """Where the panel's runs were stabilised (cells with at least half of their runs): along x, and
    for each stretch of x with the same cells along y, those y."""
    good = p.share >= 0.5
    if not good.any():
        return "nowhere in the map"
    if good[~np.isnan(p.share)].all():
        return "everywhere in the map"
    if ax is None:
        return "stabilised"
    if ay is None:
        return f"{ax.name} {_runs_text(ax.labels, list(np.flatnonzero(good[0])))}"
    groups: list[tuple[list[int], tuple[int, ...]]] = []
    for i in range(ax.n):
        ys = tuple(int(j) for j in np.flatnonzero(good[:, i]))
        if groups and groups[-1][1] == ys and groups[-1][0][-1] == i - 1:
            groups[-1][0].append(i)
        else:
            groups.append(([i], ys))
    parts = [
        f"{ax.name} {_runs_text(ax.labels, xs)}: {ay.name} {_runs_text(ay.labels, list(ys))}"
        for xs, ys in groups
        if ys
    ]
    return "; ".join(parts)


def write_section(
    t: pa.Table,
    swept: Sequence[str],
    out: Path,
    *,
    report: Path,
    x: str | None = None,
    y: str | None = None,
    crit: Criterion | None = None,
    bins: int = 10,
    title: str = "Robustness map",
    level: int = 2,
) -> list[str]:
    """Heatmaps into ``out`` and the Markdown lines of the section (links relative to ``report``'s
    folder)."""
    crit = crit or Criterion()
    nums = numeric_axes(t, swept)
    x = x or (nums[0] if nums else None)
    y = y or (nums[1] if len(nums) > 1 and nums[1] != x else None)
    h = "#" * level
    n = t.num_rows
    status = t.column("status").to_pylist()
    failed = sum(s == "error" for s in status)
    lines = [
        f"{h} {title}",
        "",
        f"{n} closed-loop runs of the batch kernel"
        + (f" ({failed} failed: status `error` in the results)" if failed else "")
        + f", swept over {', '.join(f'`{s}`' for s in swept) or 'nothing'}. "
        f"Stabilised: {crit.text()}.",
        "",
    ]
    if n == 0:
        return lines
    panels, ax, ay = build_panels(t, x, y, crit, bins, nums)
    ctrl, act = _panel_key(t)
    controllers = sorted(set(ctrl))
    actuators = sorted(set(act))
    lines += [
        f"{h}# Which actuator carries which controller",
        "",
        "Share of the runs stabilised; at the paper's operating point (f_e = 30, every other parameter "
        "at its default), whether that run was, with its exponent (when the sweep does not hold that "
        "run: the share of the map's cell that holds the point, with its median exponent).",
        "",
        "| actuator | " + " | ".join(c.upper() for c in controllers) + " |",
        "|---" * (len(controllers) + 1) + "|",
    ]
    by = {(p.controller, p.actuator): p for p in panels}
    for a in actuators:
        cells = []
        for c in controllers:
            p = by.get((c, a))
            if p is None:
                cells.append("")
                continue
            txt = f"{100 * p.stabilised / p.runs:.0f} % of {p.runs}"
            if p.paper_run is not None:
                lyap = p.paper_run["lyapunov"]
                lyap_txt = f"{lyap:+.3f}" if lyap is not None and math.isfinite(lyap) else "n/a"
                txt += f"; paper's point: {'yes' if p.paper_run['stabilised'] else 'no'} ({lyap_txt})"
            elif p.paper is not None:
                i, j = round(p.paper[0]), round(p.paper[1])
                if math.isfinite(p.share[j, i]):
                    txt += f"; paper's cell: {100 * p.share[j, i]:.0f} % ({p.median_lyap[j, i]:+.3f})"
            cells.append(txt)
        lines.append(f"| {a} | " + " | ".join(cells) + " |")
    lines.append("")
    lines += [f"{h}# Stability region of each controller", ""]
    for p in panels:
        lines.append(
            f"- {p.controller.upper()}, {p.actuator}: {p.stabilised} of {p.runs} stabilised; "
            f"{region_text(p, ax, ay)}."
        )
    lines.append("")
    if panels:
        png = plot_map(panels, ax, ay, out / f"map_{x or 'runs'}{'_' + y if y else ''}.png", title)
        rel = png.relative_to(report.parent) if png.is_relative_to(report.parent) else png
        lines += [
            f"![{title}]({rel.as_posix()})",
            "",
            "Colour: share of the runs in a cell that were stabilised; "
            "the star: the paper's operating point.",
            "",
        ]
    return lines
