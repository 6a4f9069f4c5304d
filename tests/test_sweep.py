"""`rover-hil sweep`: grids, validation before any run, the local pool and a Dask
LocalCluster giving the same figures, failure isolation, resume after a killed sweep, and
the aggregate tables against statistics computed by hand."""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

from rover_hil.cli import main
from rover_hil.sweep import grid as grid_mod
from rover_hil.sweep import results as res
from rover_hil.sweep import runner

ROOT = Path(__file__).resolve().parent.parent
pytestmark = pytest.mark.timeout(600)

# Short runs: 3 s of simulated time without the camera, about 2 s each.
SHORT = {"duration_s": 3, "camera": False}


def write_grid(tmp_path: Path, data: dict, name: str = "grid.yaml") -> Path:
    p = tmp_path / name
    p.write_text(yaml.safe_dump(data, sort_keys=False))
    return p


def read_csv(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


# --------------------------------------------------------------------------- grids
def test_grid_is_the_product_of_its_axes_with_the_fixed_settings() -> None:
    g = grid_mod.parse_grid(
        {
            "fixed": {"slope_deg": 10, "camera": False},
            "axes": {"mode": ["feedback", "merged"], "seed": {"from": 3, "count": 2}},
        },
        "g.yaml",
    )
    assert [c.name for c in g.cases] == [
        "mode-feedback_seed-3",
        "mode-feedback_seed-4",
        "mode-merged_seed-3",
        "mode-merged_seed-4",
    ]
    assert g.axes == ("mode", "seed")
    argv = g.cases[0].argv()
    assert argv == [
        "--slope",
        "10",
        "--no-camera",
        "--mode",
        "feedback",
        *("--seed", "3", "--set", "sim.camera.texture_seed=3"),
    ]
    assert g.cases[0].condition() == (("mode", "feedback"),)


def test_explicit_cases_set_keys_and_inject_lists() -> None:
    g = grid_mod.parse_grid(
        {
            "cases": [
                {"mode": "feedback", "control.gains.k1": 50.0},
                {"mode": "none", "inject": ["gyro-dropout@1+1", "low-texture@2"]},
            ]
        },
        "g.yaml",
    )
    assert g.axes == ("mode", "control.gains.k1", "inject")
    assert g.cases[0].argv() == ["--mode", "feedback", "--set", "control.gains.k1=50"]
    assert g.cases[0].name == "mode-feedback_k1-50"
    assert g.cases[1].argv() == [
        "--mode",
        "none",
        "--inject",
        "gyro-dropout@1+1",
        "--inject",
        "low-texture@2",
    ]
    assert "/" not in g.cases[1].name and "@" not in g.cases[1].name


@pytest.mark.parametrize(
    ("data", "message"),
    [
        ({"axes": {"speed": [0.02]}}, "g.yaml: axes.speed: unknown parameter"),
        ({"axes": {"mode": []}}, "g.yaml: axes: mode: empty axis"),
        ({"axes": {"seed": [-1]}}, "g.yaml: axes: seed: -1 is not an integer >= 0"),
        ({"axes": {"mode": ["feedback", "feedback"]}}, "repeated value"),
        ({"axes": {"mode": ["none"]}, "fixed": {"mode": "none"}}, "axes.mode: also in fixed"),
        ({"axes": {"mode": "none"}}, "axes: mode: expected a list of values"),
        ({"axis": {"mode": ["none"]}}, "g.yaml: axis: unknown key"),
        ({"fixed": {"mode": "none"}}, "no axes: and no cases:"),
        ({"axes": {"control.gains.k1": [[1]]}}, "is not a single value"),
        ({"axes": {"mode": ["none"]}, "time_limit_s": 0}, "time_limit_s: must be a number > 0"),
        ([1, 2], "must be a mapping"),
    ],
)
def test_bad_grids_are_one_line_naming_the_key(data, message: str) -> None:
    with pytest.raises(grid_mod.GridError, match=message.replace(".", r"\.").replace("[", r"\[")):
        grid_mod.parse_grid(data, "g.yaml")


@pytest.mark.parametrize(
    ("axes", "message"),
    [
        (
            {"mode": ["feedback", "sideways"]},
            "axes.mode = sideways: argument --mode: invalid choice",
        ),
        ({"slope_deg": [10, 60]}, "axes.slope_deg = 60: --slope 60"),
        (
            {"control.gains.k1": [100, -1]},
            "axes.control.gains.k1 = -1: config/control.yaml (with --set control.gains.k1=-1): "
            "gains.k1: must be >= 0",
        ),
        (
            {"control.gains.k9": [1]},
            "axes.control.gains.k9 = 1: config/control.yaml (with --set control.gains.k9=1): "
            "gains.k9: unknown key",
        ),
        ({"inject": ["drop-node@x"]}, "axes.inject = drop-node@x: --inject drop-node@x"),
        ({"soil": ["no-such-soil"]}, "axes.soil = no-such-soil: "),
    ],
)
def test_a_value_drive_rejects_stops_the_sweep_before_any_run(
    tmp_path: Path, capsys, axes: dict, message: str
) -> None:
    grid = write_grid(tmp_path, {"fixed": SHORT, "axes": axes})
    out = tmp_path / "sweep"
    code = main(["sweep", str(grid), "--out", str(out)])
    err = capsys.readouterr().err.strip()
    assert code == 2
    assert len(err.splitlines()) == 1 and message in err, err
    assert not out.exists()  # nothing ran, nothing written


def test_existing_out_is_refused_and_resume_needs_a_sweep(tmp_path: Path, capsys) -> None:
    grid = write_grid(tmp_path, {"fixed": SHORT, "axes": {"mode": ["none"]}})
    (tmp_path / "taken").mkdir()
    assert main(["sweep", str(grid), "--out", str(tmp_path / "taken")]) == 2
    assert "already exists (use --resume" in capsys.readouterr().err
    assert main(["sweep", str(grid), "--out", str(tmp_path / "taken"), "--resume"]) == 2
    assert "is not a sweep directory" in capsys.readouterr().err


def test_scheduler_without_dask_says_what_to_install(tmp_path: Path, capsys, monkeypatch) -> None:
    grid = write_grid(tmp_path, {"fixed": SHORT, "axes": {"mode": ["none"]}})
    monkeypatch.setitem(sys.modules, "dask.distributed", None)  # import fails
    code = main(["sweep", str(grid), "--out", str(tmp_path / "s"), "--scheduler", "local"])
    err = capsys.readouterr().err.strip()
    assert code == 2 and err.count("\n") == 0
    assert "pip install 'rover-hil[cluster]'" in err


# --------------------------------------------------------------------------- running
TINY = {
    "fixed": SHORT,
    "time_limit_s": 120,
    "telemetry": False,
    "axes": {"mode": ["feedback", "none"], "seed": [0, 1]},
}


@pytest.fixture(scope="module")
def pool_sweep(tmp_path_factory) -> Path:
    tmp = tmp_path_factory.mktemp("pool")
    grid = write_grid(tmp, TINY)
    out = tmp / "sweep"
    assert main(["sweep", str(grid), "--out", str(out), "--workers", "2", "--json"]) == 0
    return out


def test_pool_sweep_writes_every_run_and_the_tables(pool_sweep: Path) -> None:
    rows = read_csv(pool_sweep / "results.csv")
    assert [r["name"] for r in rows] == [
        "mode-feedback_seed-0",
        "mode-feedback_seed-1",
        "mode-none_seed-0",
        "mode-none_seed-1",
    ]
    for r in rows:
        assert r["status"] == "ok" and r["exit_reason"] == "duration"
        assert float(r["wall_s"]) > 0 and r["axis.mode"] in ("feedback", "none")
        assert r["distance_error_m.rms"] != ""
        run_dir = pool_sweep / "runs" / r["name"]
        assert (run_dir / "summary.json").is_file()
        assert not (run_dir / "telemetry.mcap").exists()  # telemetry kept only if asked
    doc = json.loads((pool_sweep / "sweep.json").read_text())
    assert doc["done"] == 4 and doc["failed"] == {}
    agg = read_csv(pool_sweep / "aggregate.csv")
    assert {a["axis.mode"] for a in agg} == {"feedback", "none"}
    assert all(a["n"] == "2" for a in agg)
    comp = read_csv(pool_sweep / "comparisons.csv")
    assert {(c["a"], c["b"]) for c in comp} == {("feedback", "none")}


def test_the_aggregate_table_equals_statistics_of_the_rows(pool_sweep: Path) -> None:
    import statistics

    rows = read_csv(pool_sweep / "results.csv")
    agg = read_csv(pool_sweep / "aggregate.csv")
    fig = "distance_error_m.rms"
    vals = [abs(float(r[fig])) for r in rows if r["axis.mode"] == "feedback"]
    a = next(x for x in agg if x["axis.mode"] == "feedback" and x["figure"] == fig)
    assert float(a["mean"]) == pytest.approx(statistics.fmean(vals), rel=1e-12)
    assert float(a["sd"]) == pytest.approx(statistics.stdev(vals), rel=1e-9)
    assert float(a["min"]) == min(vals) and float(a["max"]) == max(vals)


def test_a_local_dask_cluster_gives_the_same_figures_as_the_pool(
    pool_sweep: Path, tmp_path: Path
) -> None:
    # Two of the pool's four cases (one per mode; a worker each): the same figures, run for
    # run, need no more.
    grid = write_grid(tmp_path, {**TINY, "axes": {"mode": ["feedback", "none"], "seed": [1]}})
    out = tmp_path / "dask"
    code = main(
        ["sweep", str(grid), "--out", str(out), "--workers", "2", "--scheduler", "local", "--json"]
    )
    assert code == 0
    dask = {r["name"]: r for r in read_csv(out / "results.csv")}
    pool = {r["name"]: r for r in read_csv(pool_sweep / "results.csv") if r["name"] in dask}
    assert set(pool) == set(dask) == {"mode-feedback_seed-1", "mode-none_seed-1"}
    figures = res.figure_columns(pool.values())
    assert len(figures) >= 8  # ground truth and estimate, the paper's four each
    for name in pool:
        for col in [*figures, "exit_reason", "final_pose.x", "final_pose.y"]:
            assert pool[name][col] == dask[name][col], (name, col)
        # the run directory came back from the worker
        assert (out / "runs" / name / "summary.json").is_file()


def test_a_failing_and_a_hanging_run_are_recorded_and_the_sweep_goes_on(
    tmp_path: Path, monkeypatch
) -> None:
    """Real processes: one case's drive exits with a traceback, one never ends; both are
    recorded with their reason, the others succeed, the exit code says a run failed."""
    real = runner.drive_argv

    def argv(args: list[str], run_dir: Path, settings: runner.RunSettings) -> list[str]:
        if run_dir.name == "mode-feedback_seed-1":
            return [sys.executable, "-c", "raise RuntimeError('controller exploded')"]
        if run_dir.name == "mode-none_seed-0":
            return [sys.executable, "-c", "import time; time.sleep(600)"]
        return real(args, run_dir, settings)

    monkeypatch.setattr(runner, "drive_argv", argv)
    grid = write_grid(tmp_path, {**TINY, "time_limit_s": 20})
    out = tmp_path / "sweep"
    code = main(["sweep", str(grid), "--out", str(out), "--workers", "2", "--json"])
    assert code == 1
    rows = {r["name"]: r for r in read_csv(out / "results.csv")}
    assert rows["mode-feedback_seed-0"]["status"] == "ok"
    assert rows["mode-none_seed-1"]["status"] == "ok"
    failed = rows["mode-feedback_seed-1"]
    assert failed["status"] == "failed" and "controller exploded" in failed["detail"]
    hung = rows["mode-none_seed-0"]
    assert hung["status"] == "timeout" and "time limit of 20 s" in hung["detail"]
    doc = json.loads((out / "sweep.json").read_text())
    assert set(doc["failed"]) == {"mode-feedback_seed-1", "mode-none_seed-0"}


def test_a_safety_stop_is_a_failed_run_with_its_reason(tmp_path: Path) -> None:
    grid = write_grid(
        tmp_path,
        {
            "fixed": {**SHORT, "duration_s": 6},
            "cases": [{"mode": "none"}, {"mode": "feedback", "inject": "drop-node:2@1"}],
        },
    )
    out = tmp_path / "sweep"
    assert main(["sweep", str(grid), "--out", str(out), "--workers", "2", "--json"]) == 1
    rows = {r["name"]: r for r in read_csv(out / "results.csv")}
    assert rows["mode-none"]["status"] == "ok"
    stopped = next(r for n, r in rows.items() if n != "mode-none")
    assert stopped["status"] == "safety_stop"
    assert stopped["exit_reason"] == "heartbeat_lost" and stopped["exit_code"] == "1"
    # telemetry is kept unless the grid says otherwise
    assert (out / "runs" / stopped["name"] / "telemetry.mcap").is_file()


def _sweep_children(marker: str) -> list[int]:
    """PIDs of live processes whose command line contains `marker`."""
    pids = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit() or int(d.name) == os.getpid():
            continue
        try:
            cmd = (d / "cmdline").read_bytes().replace(b"\0", b" ").decode()
            state = (d / "stat").read_text().split()[2]
        except OSError:
            continue
        if marker in cmd and "rover_hil.sweep.child" in cmd and state != "Z":
            pids.append(int(d.name))
    return pids


def _wait(cond, what: str, limit_s: float = 120.0) -> None:
    """Wait for an event; the limit only bounds a broken test, it is not a timing claim."""
    t0 = time.monotonic()
    while not cond():
        if time.monotonic() - t0 > limit_s:
            raise AssertionError(f"gave up waiting for {what}")
        time.sleep(0.1)


@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGINT])
def test_an_interrupted_sweep_loses_only_the_runs_in_flight(tmp_path: Path, sig) -> None:
    grid = write_grid(
        tmp_path,
        {"fixed": {**SHORT, "duration_s": 4}, "axes": {"mode": ["none"], "seed": [0, 1, 2, 3]}},
    )
    out = tmp_path / "sweep"
    cmd = [sys.executable, "-m", "rover_hil.cli", "sweep", str(grid), "--out", str(out)]
    p = subprocess.Popen([*cmd, "--workers", "1"], cwd=ROOT, stderr=subprocess.PIPE, text=True)
    runs = out / "runs"
    _wait(lambda: len(list(runs.glob(f"*/{runner.CASE_FILE}"))) >= 2, "two finished runs")
    _wait(lambda: _sweep_children(str(out)), "the third run to start")
    p.send_signal(sig)
    p.wait()
    if sig == signal.SIGINT:
        assert p.returncode == 130
        assert "--resume continues" in p.stderr.read()
    # The run in flight does not outlive the sweep (SIGTERM from the kernel or the sweep).
    _wait(lambda: not _sweep_children(str(out)), "the runs in flight to end")
    kept = {f.parent.name: f.read_text() for f in runs.glob(f"*/{runner.CASE_FILE}")}
    assert 2 <= len(kept) < 4
    p2 = subprocess.run([*cmd, "--resume", "--json"], cwd=ROOT, capture_output=True, text=True)
    assert p2.returncode == 0, p2.stderr
    rows = read_csv(out / "results.csv")
    assert [r["name"] for r in rows] == [f"mode-none_seed-{i}" for i in range(4)]
    assert all(r["status"] == "ok" for r in rows)
    assert json.loads(p2.stdout)["runs_this_invocation"] == 4 - len(kept)
    for name, text in kept.items():  # the runs finished before the kill were kept, not rerun
        assert (runs / name / runner.CASE_FILE).read_text() == text


def test_report_of_a_sweep_draws_box_plots(pool_sweep: Path, tmp_path: Path, capsys) -> None:
    out = tmp_path / "rep"
    assert main(["report", str(pool_sweep), "--out", str(out)]) == 0
    pngs = sorted(p.name for p in out.glob("*.png"))
    assert "box-distance_error_m-rms.png" in pngs and len(pngs) == 4
    assert "figure" in capsys.readouterr().out  # the aggregate table


# --------------------------------------------------------------------------- tables by hand
def _row(mode: str, seed: int, d_rms: float, status: str = "ok") -> dict:
    return {
        "name": f"{mode}-{seed}",
        "status": status,
        "axis.mode": mode,
        "axis.seed": seed,
        "distance_error_m.rms": d_rms,
    }


def test_aggregate_and_paired_comparison_by_hand() -> None:
    rows = [
        *(_row("a", s, v) for s, v in enumerate([2.0, 4.0, 6.0, 8.0])),
        *(_row("b", s, v) for s, v in enumerate([1.0, 2.0, 3.0, 4.0])),
        _row("b", 9, 100.0, status="failed"),  # failed runs are counted, not averaged
    ]
    aggs = {dict(a.condition)["mode"]: a for a in res.aggregate(rows, ("mode", "seed"))}
    assert aggs["a"].summary.mean == 5.0 and aggs["b"].summary.mean == 2.5
    assert aggs["b"].summary.n == 4 and aggs["b"].failed == 1 and aggs["b"].runs == 5
    (c,) = res.compare_modes(rows, ("mode", "seed"))
    # differences 1, 2, 3, 4: t = 3.873 on 3 d.o.f., p = 0.0305; Wilcoxon exact p = 0.125
    assert (c.a, c.b, c.t.n) == ("a", "b", 4)
    assert c.t.statistic == pytest.approx(3.873, abs=1e-3)
    assert c.t.p == pytest.approx(0.0305, abs=5e-4)
    assert c.w.p == pytest.approx(0.125)
    assert c.verdict == "b lower"


def test_reference_rows_put_the_paper_beside_ours() -> None:
    rows = [_row("a", s, v) for s, v in enumerate([0.01, 0.03])]
    aggs = res.aggregate(rows, ("mode", "seed"))
    refs = res.reference_rows(
        [{"source": "Table 6", "where": {"mode": "a"}, "figures": {"distance_error_m.rms": 0.011}}],
        aggs,
    )
    (r,) = refs
    assert r["paper"] == 0.011 and r["ours"].mean == pytest.approx(0.02)
    text = res.format_tables(aggs, [], refs)
    head, line = text.splitlines()[-2:]
    assert head.split() == [
        "source",
        "condition",
        "figure",
        "paper",
        "ours",
        "+-",
        "sd",
        "ratio",
        "n",
    ]
    assert line.split() == ["Table", "6", "mode", "a", "distance_error_m.rms", "0.011", "0.02"] + [
        "0.01414",
        "x1.818",
        "2",
    ]
    # Nothing is cut: a long figure name and condition appear whole.
    long = "motion_capture.orientation_error_deg.final"
    refs = [{**refs[0], "figure": long, "condition": (("mode", "feedforward"), ("slope", 10))}]
    assert long in res.format_tables(aggs, [], refs)
    assert "mode feedforward, slope 10" in res.format_tables(aggs, [], refs)


def test_the_papers_grid_is_valid_and_names_the_papers_tables(capsys) -> None:
    """config/sweeps/paper.yaml parses and every case passes drive's validation (its runs
    take half an hour: docs/control.md has what they gave)."""
    from rover_hil.commands import sweep

    path = ROOT / "config" / "sweeps" / "paper.yaml"
    g = sweep.load_grid(path)
    assert len(g.cases) == 64 and g.axes == ("mode", "slope_deg", "seed")
    sweep.validate(g, path, None)
    sources = {r["source"] for r in g.reference}
    assert {"Table 4, 10 deg (#1 #2)", "Table 6, 5 deg (#1 #2)"} <= sources
    figures = {f for r in g.reference for f in r["figures"]}
    assert all(f.endswith(res.FIGURE_SUFFIXES) for f in figures)
