"""gear-sil sweep without a cluster: the parameter space (grid, Latin hypercube, YAML and TOML files),
the refusals before any run starts, stable run ids, the Parquet store, a run that raises, the map.
The Dask runs (2 workers against serial, resume, failures) are in tests/test_sweep_dask.py."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from sil.batch import Measure, from_flat, run
from sil.cli import main
from sil.scenario import Scenario
from sil.sweep import results, run_sweep, write_report
from sil.sweep.runner import run_chunk
from sil.sweep.space import (
    Spec,
    expand,
    load_spec_file,
    parse_axis,
    parse_set,
    row_to_flat,
    run_id,
)
from sil.sweep.store import Store


def _spec(*grid: str, sets: tuple[str, ...] = (), lhs: tuple[str, ...] = (), samples: int = 0) -> Spec:
    return Spec(
        base=dict(parse_set(s) for s in sets),
        grid=tuple(parse_axis(g, "grid") for g in grid),
        lhs=tuple(parse_axis(x, "lhs") for x in lhs),
        samples=samples,
        base_source={parse_set(s)[0]: f"--set {parse_set(s)[0]}" for s in sets},
    )


def _cli(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str]:
    with pytest.raises(SystemExit) as exc:
        main(["sweep", *argv])
    return int(exc.value.code or 0), capsys.readouterr().err


def test_grid_is_the_product_and_each_point_is_its_scenario() -> None:
    pts = expand(_spec("controller=gpc,smc", "f_e=20:40:3", "act_delay=0.001,0.002", sets=("duration=200",)))
    assert len(pts) == 2 * 3 * 2
    combos = {(p.row["controller"], p.row["f_e"], p.row["act_delay"]) for p in pts}
    assert combos == {(c, f, d) for c in ("gpc", "smc") for f in (20.0, 30.0, 40.0) for d in (0.001, 0.002)}
    assert all(p.row["duration"] == 200.0 for p in pts)
    # the stored row is the full configuration: from it the same scenario comes back
    sc, _ = from_flat(row_to_flat(pts[0].row))
    assert sc.controller == pts[0].row["controller"] and sc.f_e == pts[0].row["f_e"]
    assert sc.actuator.delay == pts[0].row["act_delay"] and sc.duration == 200.0


def test_run_id_is_the_configuration_not_its_spelling() -> None:
    a = expand(_spec("seed=1,2", sets=("jitter=uniform", "jitter_tau=0.001")))
    b = expand(_spec("seed=1:2:2", sets=("jitter=uniform", "jitter_tau=1e-3")))
    assert [p.run_id for p in a] == [p.run_id for p in b]
    assert len({p.run_id for p in a}) == 2
    # one field changed: another id; repeats in a grid are one run
    row = dict(a[0].row)
    row["f_e"] = 29.0
    assert run_id(row) != a[0].run_id
    assert len(expand(_spec("f_e=30,30.0,30"))) == 1


def test_latin_hypercube_covers_each_range_once_per_stratum() -> None:
    pts = expand(_spec("controller=gpc,smc", lhs=("f_e=20:40", "act_delay=0.0001:0.01:log"), samples=10))
    assert len(pts) == 20
    for ctrl in ("gpc", "smc"):
        f = np.array([p.row["f_e"] for p in pts if p.row["controller"] == ctrl])
        d = np.array([p.row["act_delay"] for p in pts if p.row["controller"] == ctrl])
        # a Latin hypercube: one point in each of the 10 equal strata of each range
        assert sorted(np.floor((f - 20) / 2).astype(int)) == list(range(10))
        assert sorted(np.floor(np.log10(d / 1e-4) / 0.2).astype(int)) == list(range(10))
    # an integer parameter is drawn as integers
    seeds = expand(_spec(lhs=("seed=0:1000",), samples=5, sets=("jitter=uniform",)))
    assert all(isinstance(p.row["seed"], int) for p in seeds)


def test_yaml_and_toml_files_give_the_same_sweep(tmp_path: Path) -> None:
    (tmp_path / "s.yaml").write_text(
        "base:\n  duration: 200\ngrid:\n  controller: [gpc, smc]\n  f_e: {start: 20, stop: 40, num: 3}\n"
        "lhs:\n  samples: 4\n  seed: 7\n  ranges:\n    act_delay: [0.0, 0.01]\n"
    )
    (tmp_path / "s.toml").write_text(
        "[base]\nduration = 200\n[grid]\ncontroller = ['gpc', 'smc']\n"
        "f_e = {start = 20, stop = 40, num = 3}\n"
        "[lhs]\nsamples = 4\nseed = 7\n[lhs.ranges]\nact_delay = {lo = 0.0, hi = 0.01}\n"
    )
    a = expand(load_spec_file(tmp_path / "s.yaml"))
    b = expand(load_spec_file(tmp_path / "s.toml"))
    assert len(a) == 2 * 3 * 4
    assert [p.run_id for p in a] == [p.run_id for p in b]


@pytest.mark.parametrize(
    ("argv", "needle"),
    [
        (["--grid", "act_delay=0.001,20"], "--grid act_delay: delay must be in [0, 10], got 20.0"),
        (["--grid", "f_e=20:2000:3"], "--grid f_e: f_e must be in [0, 1000], got 1010.0"),
        (
            ["--lhs", "p_loss_state=0:2", "--samples", "4"],
            "--lhs p_loss_state: p_loss_state must be in [0, 1]",
        ),
        (["--set", "duration=-1"], "--set duration: duration must be in [0.01, 1e+06], got -1.0"),
        (["--grid", "actuator=magnetic,pneumatic"], "--grid actuator: actuator must be one of magnetic"),
        (["--grid", "wobble=1,2"], "--grid wobble: unknown sweep parameter 'wobble' (known: "),
        (["--set", "act_pieces=2.5"], "--set act_pieces: act_pieces must be an integer, got '2.5'"),
        (
            ["--set", "controller=smc", "--grid", "smc_phi=0.02,0"],
            "--grid smc_phi: the firmware's gear_ctrl_init refuses the smc tuning smc_phi=0",
        ),
        (["--grid", "f_e=20,30", "--grid", "f_e=40"], "f_e is swept twice"),
    ],
)
def test_bad_parameters_are_refused_before_any_run(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], argv: list[str], needle: str
) -> None:
    code, err = _cli(capsys, *argv, "--out", str(tmp_path / "out"), "--serial", "--no-progress")
    assert code == 2, err
    assert needle in err, err
    assert not (tmp_path / "out").exists()  # nothing ran, nothing was written


def test_a_bad_value_in_a_file_names_the_file_and_key(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    cfg = tmp_path / "sweep.yaml"
    cfg.write_text("grid:\n  controller: [gpc]\n  jitter_tau: [0.001, 5]\n")
    code, err = _cli(capsys, "--config", str(cfg), "--out", str(tmp_path / "o"), "--serial")
    assert code == 2 and "sweep.yaml: grid.jitter_tau: jitter_tau must be in [0, 1], got 5" in err, err
    cfg.write_text("grid:\n  f_e: [30]\nsweeps: {}\n")
    code, err = _cli(capsys, "--config", str(cfg), "--out", str(tmp_path / "o"), "--serial")
    assert code == 2 and "unknown section(s) sweeps" in err, err


def test_run_chunk_records_a_run_that_raises_and_goes_on() -> None:
    good = expand(_spec("controller=smc", sets=("duration=50", "engage=10")))[0]
    bad = row_to_flat(good.row) | {"smc_phi": 0.0}  # past the sweep's checks: the firmware refuses it
    rows = run_chunk([("bad", bad), (good.run_id, row_to_flat(good.row))])
    assert rows[0]["status"] == "error" and "refused its tuning" in rows[0]["error"]
    assert rows[1]["status"] == "ok"
    direct = run(Scenario(controller="smc", duration=50.0, engage=10.0), Measure())
    assert rows[1]["lyapunov"] == direct["lyapunov"] and rows[1]["u_cmd_rms"] == direct["u_cmd_rms"]


def test_serial_sweep_writes_parquet_with_the_full_configuration_and_resumes(tmp_path: Path) -> None:
    spec = _spec("controller=gpc,smc", "f_e=25,35", sets=("duration=120", "engage=20"))
    summary, pts = run_sweep(spec, tmp_path, serial=True, progress=False, flush_rows=2)
    assert (summary.total, summary.computed, summary.skipped, summary.failed) == (4, 4, 0, 0)
    assert len(Store(tmp_path / "results").files()) == 2  # written every 2 runs
    t = results(tmp_path, pts)
    assert t.num_rows == 4 and set(t.column("status").to_pylist()) == {"ok"}
    for rec in t.to_pylist():
        sc, m = from_flat(row_to_flat(rec))
        r = run(sc, m)
        assert rec["x_half_pp"] == r["x_half_pp"] and rec["timeouts"] == r["timeouts"]
        assert rec["act_u_max"] == 4.0 and rec["actuator"] == "magnetic" and math.isnan(rec["gpc_lambda"])
    again, _ = run_sweep(spec, tmp_path, serial=True, progress=False)
    assert (again.computed, again.skipped) == (0, 4)
    assert Store(tmp_path / "results").read().num_rows == 4


def test_map_marks_the_paper_point_and_says_which_actuator_carries_which_controller(tmp_path: Path) -> None:
    spec = _spec(
        "controller=gpc,smc",
        "actuator=magnetic,hydraulic",
        "f_e=28,30",
        sets=("duration=700", "engage=100", "window=300"),
    )
    _, pts = run_sweep(spec, tmp_path, serial=True, progress=False)
    lines = write_report(tmp_path, spec, pts)
    text = (tmp_path / "sweep.md").read_text()
    assert text == "\n".join(lines) + "\n"
    assert "### Which actuator carries which controller" in text and "| hydraulic |" in text
    # The paper's f_e = 30 is in the sweep: each panel says whether that run was stabilised. The
    # default GPC does not carry the hydraulic driver (README: a saturated limit cycle), the SMC does.
    row = next(line for line in lines if line.startswith("| hydraulic |"))
    gpc_cell, smc_cell = row.split("|")[2:4]
    assert "paper's point: no" in gpc_cell and "paper's point: yes" in smc_cell
    png = tmp_path / "maps" / "map_f_e.png"
    assert png.stat().st_size > 10_000 and "](maps/map_f_e.png)" in text
