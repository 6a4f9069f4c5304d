"""What new VO results would buy: cost and accuracy of candidate VO parameter sets against
today's defaults (config/sensors.yaml vo:), on the same rendered frames of known motion.

Issue 19 wants >= 8x real time with VO and the bridge's CPU <= 10 % of a core; both are
bound by OpenCV's Lucas-Kanade, whose results the ideal reference fixes. Whether VO's
results may change is the issue owner's decision; this tool gives it figures. It changes no
default: every candidate is a list of `sensors.vo.KEY=VALUE` overrides, validated by the
config loader as `rover-hil --set` would be.

Offline (always): frame pairs of known motion rendered as tools/bench_vo.py renders them
(its `_pairs`: up to 8 px and 1.5 deg between the frames, motion blur of the 30 Hz motion),
by firmware_sim's CameraRenderer for the ideal camera and for the field profile's camera
(this seed's camera errors and contrast field; the height error under the camera is 0, so
no defocus). Per set and camera:
- cost per frame pair: thread CPU of `estimate_motion` in blocks over all pairs, the sets
  interleaved block by block (best and median of the blocks), as a ratio to the defaults'
  of the same invocation; OpenCV's pool is off (cv2.setNumThreads(0)) so that the calling
  thread does all the work. `--cachegrind`: instructions per pair too (valgrind, a child per
  set, (run with the set's passes - run without) / pairs), which the host's load does not move;
- accuracy: translation error [px] median / p95 and rotation error [deg] median / max of the
  accepted estimates, against the motion a perfect VO of that camera would report (for the
  field camera: its own axes and true pixel size, so the scale and mount errors that every
  set shares are left out); its deviation from the defaults' estimate of the same pair; the
  rejects by reason.

Closed loop (`--closed-loop NAME ...`): `rover-hil --set ... drive --path straight` (the
default profile, field; lockstep) per seed, each set beside the defaults, in an order that
rotates per seed, after an uncounted 2 s warm-up drive. Per run: the exit, the truth's final
and rms orientation / distance errors, the estimate's drift from the truth at the end, VO
frames, rejects (by reason, from the /vo topic) and vo_stale events, wall, pace and process
CPU (tools/bench_sim.py's `drive`; the CPU from the child's rusage). The runs end at the
path's end by the estimate, so their lengths differ: the cost is compared per rover second.

Real-time budget (`--budget NAME ...`): tools/bench_budget.py's `measure` (the bridge's own
thread CPU in a real-time drive, in this process) with the set's overrides, alternating with
the defaults. bench_budget has no option for config overrides: its `run_loops` is wrapped
here to put the `--set`s in front of the drive's arguments.

    .venv/bin/python tools/vo_tradeoff.py [--list] [--pairs 200] [--blocks 7] [--cachegrind]
        [--candidate NAME:KEY=V,KEY=V ...] [--closed-loop NAME ...] [--seeds 0 1 2]
        [--budget NAME ...] [--budget-s 15]
"""

from __future__ import annotations

import argparse
import contextlib
import math
import os
import re
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from collections import Counter
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

TOOLS = Path(__file__).resolve().parent
ROOT = TOOLS.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(TOOLS))

from rover_hil.config import load  # noqa: E402
from rover_hil.sections import VOConfig  # noqa: E402
from rover_hil.validate import ConfigError  # noqa: E402

DEFAULTS = "defaults"
# The candidates of issue 19, round 7: fewer windows, a smaller window, one level less,
# fewer iterations (with a coarser stop), and combinations. A 6x5 grid has 30 windows, as
# many as min_inliers asks for: one window lost rejects the pair, so it is also tried with
# min_inliers 20 (and confidence_inliers scaled with the window count, 60 * 30 / 80 ~ 22);
# an 8x6 grid likewise with min_inliers 18 (30 * 48 / 80; a pair without overlap gives 2-5).
BUILTIN: tuple[str, ...] = (
    "grid8x6:grid_cols=8,grid_rows=6",
    "grid6x5:grid_cols=6,grid_rows=5",
    "grid6x5-min20:grid_cols=6,grid_rows=5,min_inliers=20,confidence_inliers=22",
    "levels2:lk_levels=2",
    "win15:lk_window_px=15",
    "iters10:lk_max_iters=10,lk_epsilon_px=0.03",
    "8x6+l2+i10:grid_cols=8,grid_rows=6,lk_levels=2,lk_max_iters=10,lk_epsilon_px=0.03",
    "8x6+w15+l2+i10:grid_cols=8,grid_rows=6,lk_window_px=15,lk_levels=2,lk_max_iters=10,"
    "lk_epsilon_px=0.03",
    "6x5m20+w15+l2+i10:grid_cols=6,grid_rows=5,min_inliers=20,confidence_inliers=22,"
    "lk_window_px=15,lk_levels=2,lk_max_iters=10,lk_epsilon_px=0.03",
    "w15+l2+i10:lk_window_px=15,lk_levels=2,lk_max_iters=10,lk_epsilon_px=0.03",
    "8x6m18+l2+i10:grid_cols=8,grid_rows=6,min_inliers=18,confidence_inliers=36,lk_levels=2,"
    "lk_max_iters=10,lk_epsilon_px=0.03",
)
FPS = 30.0  # the camera rate the pairs' motion is made at (bench_vo._pairs)
# Not a parameter set: the ceiling of every one. VO's estimate_motion rejects each frame pair
# at once (no OpenCV work; bench_budget's --split-pool does the same), the VO dropout limit
# lifted; the camera still renders and the estimator runs on without VO.
NO_VO = "no-vo"
NO_VO_SETS = ("control.safety.vo_max_dropout_s=1000000",)
NO_VO_LAUNCH = (
    "import sys\n"
    "from rover_hil.estimation.visual_odometry import _reject\n"
    "from rover_hil.runtime import vo_worker\n"
    "vo_worker.estimate_motion = lambda *a, **k: _reject('vo_tradeoff: VO left out', 0)\n"
    "from rover_hil.cli import main\n"
    "sys.exit(main(sys.argv[1:]))"
)


@dataclass(frozen=True)
class Candidate:
    name: str
    overrides: tuple[str, ...]  # "sensors.vo.KEY=VALUE", as `rover-hil --set` takes them
    params: VOConfig

    def set_args(self) -> list[str]:
        return [x for o in (*self.overrides, *self.extra) for x in ("--set", o)]

    @property
    def extra(self) -> tuple[str, ...]:
        return NO_VO_SETS if self.name == NO_VO else ()


def parse_candidate(spec: str) -> tuple[str, tuple[str, ...]]:
    """`NAME:KEY=V,KEY=V` (or `KEY=V,...`, named after its overrides) -> (name, overrides).
    KEY is a field of config/sensors.yaml's vo: section, with or without `sensors.vo.`."""
    name, sep, body = spec.partition(":")
    if not sep:
        name, body = "", spec
    if "=" in name:
        raise ValueError(f"candidate {spec!r}: a name may not contain '='")
    items = [x.strip() for x in body.split(",") if x.strip()]
    if not items:
        raise ValueError(f"candidate {spec!r}: no KEY=VALUE")
    overrides = []
    for item in items:
        key, eq, value = item.partition("=")
        key = key.strip().removeprefix("sensors.vo.")
        if not eq or not key or not value.strip() or "." in key:
            raise ValueError(f"candidate {spec!r}: {item!r} is not KEY=VALUE of the vo: section")
        overrides.append(f"sensors.vo.{key}={value.strip()}")
    return name.strip() or ",".join(items), tuple(overrides)


def candidates(specs: Sequence[str]) -> list[Candidate]:
    """The defaults first, then each spec's set, validated by the config loader."""
    out = [Candidate(DEFAULTS, (), load().sensors.vo)]
    for spec in specs:
        name, overrides = parse_candidate(spec)
        if any(c.name == name for c in out):
            raise ValueError(f"candidate {name!r} given twice")
        try:
            params = load(overrides=list(overrides)).sensors.vo
        except ConfigError as e:
            raise ValueError(f"candidate {name!r}: {e}") from None
        if params == out[0].params:
            raise ValueError(f"candidate {name!r} is the defaults")
        out.append(Candidate(name, overrides, params))
    return out


def pick(cands: Sequence[Candidate], names: Sequence[str]) -> list[Candidate]:
    """The defaults and the named candidates, in that order (NO_VO: VO left out)."""
    by = {c.name: c for c in cands}
    by.setdefault(NO_VO, Candidate(NO_VO, (), cands[0].params))
    missing = [n for n in names if n not in by]
    if missing:
        raise ValueError(f"unknown candidate(s) {', '.join(missing)}: one of {', '.join(by)}")
    return [cands[0], *(by[n] for n in names if n != DEFAULTS)]


def reason_kind(reason: str) -> str:
    """A reject reason without its figures: 'too few inliers: 12 < 30' -> 'too few inliers'."""
    head = reason.split(":", 1)[0]
    return re.sub(r"[-+]?\d[\d.]*", "#", head).strip()


# ----------------------------------------------------------------------------- frames
@dataclass
class Frames:
    """Frame pairs of one camera and what a perfect VO of that camera would report."""

    camera: str
    mm_per_px: float  # the configured pixel size (what the bridge's VO is given)
    pairs: list  # (prev, curr, body truth (dx_m, dy_m, dyaw_rad)), bench_vo._pairs
    truth_px: np.ndarray  # (N, 2): the truth in the camera's axes, in its true pixels
    render_ms: float


def render_frames(camera: str, n: int, seed: int, pair_seed: int = 2) -> Frames:
    """`n` pairs (translation and rotation, bench_vo's mixed set) of the ideal camera or the
    field profile's camera of sim seed `seed`."""
    import bench_vo

    from firmware_sim.camera import CameraRenderer

    cfg = load()
    cam = cfg.sensors.camera
    errors, conditions, mount = None, None, 0.0
    if camera == "field":
        from firmware_sim.field import draw_camera_errors

        errors, contrast = draw_camera_errors(cfg, seed)
        sd = cfg.sim.field.camera.contrast_sd  # type: ignore[union-attr]
        # the bed's contrast under the camera, as FieldRig.camera_conditions gives it; the
        # height error needs the plane under the wheels, which a pose alone does not give
        conditions = lambda x, y: (max(0.0, 1.0 + sd * float(contrast(x, y))), 0.0)  # noqa: E731
        mount = errors.mount_yaw_rad
    r = CameraRenderer(cam, cfg.sim.camera, errors, conditions)
    try:
        pairs, t_render = bench_vo._pairs(r, n, rotate=True, seed=pair_seed)
    finally:
        r.close()
    # The camera's axes are the body's turned by the mount yaw: d_cam = R(-mount) d_body.
    c, s = math.cos(mount), math.sin(mount)
    d = np.array([p[2] for p in pairs])
    truth = np.stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]], axis=1)
    return Frames(camera, cam.mm_per_px, pairs, truth / r.m_per_px, t_render * 1e3)


def estimate_all(frames: Frames, params: VOConfig) -> list:
    """Every pair's estimate, with the gyro's yaw step (the truth) and the frame interval, as
    the bridge's VO worker gives them."""
    from rover_hil.estimation.visual_odometry import estimate_motion

    mm = frames.mm_per_px
    return [
        estimate_motion(a, b, mm, params, gyro_dyaw_rad=float(d[2]), dt_s=1.0 / FPS)
        for a, b, d in frames.pairs
    ]


def accuracy(frames: Frames, ests: list, base: list) -> dict:
    """Errors of the accepted estimates against the truth, and against the defaults' `base`."""
    px = frames.mm_per_px * 1e-3
    terr, rerr, dev, kinds = [], [], [], Counter()
    for e, b, t, (_, _, d) in zip(ests, base, frames.truth_px, frames.pairs, strict=True):
        if not e.ok:
            kinds[reason_kind(e.reason)] += 1
            continue
        terr.append(math.hypot(e.dx_m / px - t[0], e.dy_m / px - t[1]))
        rerr.append(abs(math.degrees(e.dyaw_rad - d[2])))
        if b.ok:
            dev.append(math.hypot(e.dx_m - b.dx_m, e.dy_m - b.dy_m) / px)
    q = lambda v, f: float(f(v)) if v else math.nan  # noqa: E731
    return {
        "t_med": q(terr, np.median),
        "t_p95": q(terr, lambda v: np.percentile(v, 95)),
        "r_med": q(rerr, np.median),
        "r_max": q(rerr, np.max),
        "dev_med": q(dev, np.median),
        "dev_p95": q(dev, lambda v: np.percentile(v, 95)),
        "rejected": sum(kinds.values()),
        "reasons": dict(kinds),
        "tracked": float(np.mean([e.tracked for e in ests])),
        "inliers": float(np.mean([e.inliers for e in ests if e.ok])) if terr else math.nan,
        "confidence": float(np.mean([e.confidence for e in ests if e.ok])) if terr else math.nan,
    }


def cost_blocks(frames: Frames, cands: Sequence[Candidate], blocks: int, n: int) -> dict[str, list]:
    """Thread CPU [ms] per pair of each candidate, one figure per block over the first `n`
    pairs; the candidates interleaved block by block, the order rotated each block."""
    from rover_hil.estimation.visual_odometry import estimate_motion

    mm = frames.mm_per_px
    work = [(a, b, float(d[2])) for a, b, d in frames.pairs[:n]]
    out: dict[str, list] = {c.name: [] for c in cands}
    for c in cands:  # warm: the grid's memo, OpenCV's first calls
        estimate_motion(work[0][0], work[0][1], mm, c.params, gyro_dyaw_rad=work[0][2])
    for k in range(blocks):
        for j in range(len(cands)):
            c = cands[(j + k) % len(cands)]
            p = c.params
            t0 = time.thread_time()
            for a, b, g in work:
                estimate_motion(a, b, mm, p, gyro_dyaw_rad=g, dt_s=1.0 / FPS)
            out[c.name].append((time.thread_time() - t0) / len(work) * 1e3)
    return out


# ----------------------------------------------------------------------------- cachegrind
def _child_count(npz: Path, specs: Sequence[str], index: int, passes: int) -> None:
    """In a cachegrind child: every candidate warmed on the first pair, then `passes` passes
    over all pairs with candidate `index` (none when `passes` is 0): the difference of two
    children's counts is those passes' instructions."""
    import cv2

    from rover_hil.estimation.visual_odometry import estimate_motion

    cv2.setNumThreads(0)
    data = np.load(npz)
    a, b, g, mm = data["prev"], data["curr"], data["gyro"], float(data["mm"])
    cands = candidates(specs)
    for c in cands:
        estimate_motion(a[0], b[0], mm, c.params, gyro_dyaw_rad=float(g[0]), dt_s=1.0 / FPS)
    p = cands[index].params
    for _ in range(passes):
        for i in range(len(a)):
            estimate_motion(a[i], b[i], mm, p, gyro_dyaw_rad=float(g[i]), dt_s=1.0 / FPS)


def _cachegrind_run(out: Path, npz: Path, specs: Sequence[str], index: int, passes: int) -> int:
    cmd = [
        "valgrind", "--tool=cachegrind", "--cache-sim=no", f"--cachegrind-out-file={out}",
        sys.executable, str(Path(__file__).resolve()), "--_child", str(npz),
        "--_index", str(index), "--_passes", str(passes),
        *(x for s in specs for x in ("--candidate", s)),
    ]  # fmt: skip
    env = {**os.environ, "OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"}
    subprocess.run(cmd, cwd=ROOT, env=env, check=True, capture_output=True)
    for line in out.read_text().splitlines():
        if line.startswith("summary:"):
            return int(line.split()[1])
    raise RuntimeError(f"{out}: no summary line")


def instructions(
    frames: Frames, cands: Sequence[Candidate], specs: Sequence[str], n: int, tmp: Path
) -> dict[str, float]:
    """Instructions per frame pair of each candidate (the first `n` pairs of `frames`)."""
    npz = tmp / f"frames-{frames.camera}.npz"
    sub = frames.pairs[:n]
    np.savez(
        npz,
        prev=np.stack([p[0] for p in sub]),
        curr=np.stack([p[1] for p in sub]),
        gyro=np.array([p[2][2] for p in sub]),
        mm=frames.mm_per_px,
    )
    base = _cachegrind_run(tmp / f"cg-{frames.camera}-base.out", npz, specs, 0, 0)
    return {
        c.name: (_cachegrind_run(tmp / f"cg-{frames.camera}-{i}.out", npz, specs, i, 1) - base)
        / len(sub)
        for i, c in enumerate(cands)
    }


# ----------------------------------------------------------------------------- closed loop
def closed_loop(cands: Sequence[Candidate], seeds: Sequence[int], duration: float | None) -> list:
    """One `rover-hil drive --path straight` per candidate and seed, the candidates' order
    rotated per seed so that none always runs first."""
    import json

    import bench_sim

    from rover_hil.telemetry.reader import read_run

    tmp = Path(tempfile.mkdtemp(prefix="vo_tradeoff-loop-"))
    extra = [] if duration is None else ["--duration", f"{duration:g}"]
    # a first run of an invocation is slower (files and the page cache warming): not counted
    bench_sim.drive(tmp / "warm-up", ["--duration", "2"])
    rows = []
    bin_dir = bench_sim.BIN
    for k, seed in enumerate(seeds):
        for j in range(len(cands)):
            c = cands[(j + k) % len(cands)]
            out = tmp / f"{c.name}-s{seed}"
            ru0 = resource.getrusage(resource.RUSAGE_CHILDREN)
            load0 = os.getloadavg()[0]
            if c.name == NO_VO:  # bench_sim.drive runs BIN/rover-hil: here, the launcher
                bench_sim.BIN = _no_vo_bin(tmp)
            try:
                r = bench_sim.drive(out, ["--seed", str(seed), *extra], c.set_args())
            finally:
                bench_sim.BIN = bin_dir
            ru1 = resource.getrusage(resource.RUSAGE_CHILDREN)
            s = json.loads((out / "summary.json").read_text())
            vo = read_run(out, {"/vo"}).topic("/vo")
            reasons = Counter(reason_kind(x) for x in vo.strings("reason") if x) if vo else {}
            rows.append(
                {
                    "set": c.name,
                    "seed": seed,
                    "rc": r["rc"],
                    "exit": r["exit"],
                    "rover_s": r["rover_s"],
                    "wall_s": r["wall_s"],
                    "cpu_s": ru1.ru_utime + ru1.ru_stime - ru0.ru_utime - ru0.ru_stime,
                    "load": load0,
                    "orient_final": s["orientation_error_deg"]["final"],
                    "orient_rms": s["orientation_error_deg"]["rms"],
                    "dist_final_mm": s["distance_error_m"]["final"] * 1e3,
                    "dist_rms_mm": s["distance_error_m"]["rms"] * 1e3,
                    "final": s["final_pose"],
                    # the estimate's drift from the truth at the end: VO's odometry error
                    "drift_mm": 1e3
                    * math.hypot(
                        s["final_estimate"]["x"] - s["final_pose"]["x"],
                        s["final_estimate"]["y"] - s["final_pose"]["y"],
                    ),
                    "drift_yaw_deg": s["final_estimate"]["yaw_deg"] - s["final_pose"]["yaw_deg"],
                    "vo_frames": s["vo"]["frames"],
                    "vo_rejected": s["vo"]["rejected"],
                    "vo_reasons": dict(reasons),  # of the /vo topic's results
                    "vo_stale": sum(e["kind"] == "vo_stale" for e in s["events"]),
                    "pace_p50": float(np.median(r["pace_ms"])) if r["pace_ms"] else math.nan,
                }
            )
            print(_loop_row(rows[-1]), flush=True)
    return rows


def _no_vo_bin(tmp: Path) -> Path:
    """A folder whose `rover-hil` is this interpreter running NO_VO_LAUNCH."""
    d = tmp / "no-vo-bin"
    exe = d / "rover-hil"
    if not exe.exists():
        d.mkdir(exist_ok=True)
        exe.write_text(f"#!{sys.executable}\n{NO_VO_LAUNCH}\n")
        exe.chmod(0o755)
    return d


def _loop_row(r: dict) -> str:
    return (
        f"  {r['set']:20s} seed {r['seed']}: exit {r['exit']:9s} ({r['rc']}), "
        f"{r['rover_s']:5.1f} s rover in {r['wall_s']:5.2f} s wall ({r['rover_s'] / r['wall_s']:4.2f}x), "
        f"CPU {r['cpu_s']:5.2f} s, pace p50 {r['pace_p50']:5.1f} ms/rover s; truth orientation "
        f"final {r['orient_final']:+.3f} rms {r['orient_rms']:.3f} deg, distance final "
        f"{r['dist_final_mm']:+.2f} rms {r['dist_rms_mm']:.2f} mm; estimate's drift "
        f"{r['drift_mm']:.1f} mm {r['drift_yaw_deg']:+.3f} deg; VO rejected "
        f"{r['vo_rejected']}/{r['vo_frames']} ({', '.join(f'{k} {v}' for k, v in r['vo_reasons'].items())}), "
        f"vo_stale {r['vo_stale']}  (load {r['load']:.1f})"
    )


# ----------------------------------------------------------------------------- budget
@contextlib.contextmanager
def _sets_in_front(sets: list[str]) -> Iterator[None]:
    """bench_budget.measure's drive with `sets` in front of its arguments."""
    import bench_budget

    run = bench_budget.run_loops
    bench_budget.run_loops = lambda argv, **kw: run([*sets, *argv], **kw)
    try:
        yield
    finally:
        bench_budget.run_loops = run


def budget(cands: Sequence[Candidate], rounds: int, seconds: float) -> list:
    import bench_budget

    bench_budget._name_notifiers()  # the drives' CAN receive thread from the master's
    tmp = Path(tempfile.mkdtemp(prefix="vo_tradeoff-budget-"))
    rows = []
    for k in range(rounds):
        for j in range(len(cands)):
            c = cands[(j + k) % len(cands)]
            load0 = os.getloadavg()[0]
            with _sets_in_front(c.set_args() if c.name != NO_VO else []):
                # measure() leaves VO's OpenCV work out itself, and lifts the dropout limit
                r = bench_budget.measure(tmp / f"{c.name}-{k}", seconds, c.name != NO_VO)
            total = sum(r["bridge_cpu_s"].values())
            vo = sum(v for n, v in r["bridge_cpu_s"].items() if n.startswith("visual odometry"))
            pool = r["bridge_cpu_s"].get(bench_budget.POOL, 0.0)
            row = {
                "set": c.name,
                "share": total / r["wall_s"],
                "vo_share": vo / r["wall_s"],
                "pool_share": pool / r["wall_s"],
                "fps": (r["vo_frames"] or 0) / r["wall_s"],
                "exit": r["exit"],
                "load": load0,
            }
            rows.append(row)
            print(
                f"  {c.name:20s} round {k}: bridge {row['share']:6.2%} of a core (VO thread "
                f"{row['vo_share']:5.2%}, OpenCV's pool {row['pool_share']:5.2%}), VO "
                f"{row['fps']:4.1f} frames/s, exit {row['exit']}  (load {load0:.1f})",
                flush=True,
            )
    return rows


# ----------------------------------------------------------------------------- main
def _print_offline(
    frames: Frames,
    cands: Sequence[Candidate],
    acc: dict,
    cost: dict,
    instr: dict | None,
    cost_pairs: int,
    cg_pairs: int,
) -> None:
    base_best = min(cost[DEFAULTS])
    base_med = statistics.median(cost[DEFAULTS])
    print(
        f"\n== {frames.camera} camera: accuracy over {len(frames.pairs)} pairs (render "
        f"{frames.render_ms:.2f} ms/frame); cost: thread CPU per pair, best / median of "
        f"{len(cost[DEFAULTS])} interleaved blocks of {cost_pairs} pairs, ratio to the defaults"
        + (f"; instructions per pair (cachegrind, {cg_pairs} pairs)" if instr else "")
    )
    for c in cands:
        a, t = acc[c.name], cost[c.name]
        best, med = min(t), statistics.median(t)
        ins = ""
        if instr:
            ins = f"  {instr[c.name] / 1e6:6.2f} M ({instr[c.name] / instr[DEFAULTS]:4.2f})"
        reasons = ", ".join(f"{k} {v}" for k, v in sorted(a["reasons"].items())) or "-"
        print(
            f"  {c.name:20s} {best:6.3f} / {med:6.3f} ms ({best / base_best:4.2f} / "
            f"{med / base_med:4.2f}){ins}  err {a['t_med']:.4f} / {a['t_p95']:.4f} px, rot "
            f"{a['r_med']:.5f} / {a['r_max']:.5f} deg; vs defaults {a['dev_med']:.4f} / "
            f"{a['dev_p95']:.4f} px; tracked {a['tracked']:.1f} inliers {a['inliers']:.1f} "
            f"conf {a['confidence']:.2f}; rejected {a['rejected']} ({reasons})"
        )


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0].replace("\n", " "))
    ap.add_argument(
        "--candidate",
        action="append",
        default=None,
        metavar="NAME:KEY=V,KEY=V",
        help="a VO parameter set (repeatable; default: the built-in list, see --list)",
    )
    ap.add_argument("--list", action="store_true", help="print the built-in candidates and end")
    ap.add_argument("--pairs", type=int, default=200, help="frame pairs per camera (accuracy)")
    ap.add_argument("--cost-pairs", type=int, default=40, help="of them, per timing block")
    ap.add_argument("--blocks", type=int, default=7, help="interleaved timing blocks per set")
    ap.add_argument("--cameras", nargs="+", choices=["ideal", "field"], default=["ideal", "field"])
    ap.add_argument("--seed", type=int, default=0, help="sim seed of the field camera's errors")
    ap.add_argument("--cachegrind", action="store_true", help="instructions per pair too")
    ap.add_argument("--cg-pairs", type=int, default=20, help="pairs per cachegrind child")
    ap.add_argument("--no-offline", action="store_true", help="skip the offline comparison")
    ap.add_argument(
        "--closed-loop",
        nargs="+",
        default=[],
        metavar="NAME",
        help=f"candidates to drive beside the defaults ({NO_VO}: VO left out, the ceiling)",
    )
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--duration", type=float, default=None, help="rover s (default: path end)")
    ap.add_argument(
        "--budget", nargs="+", default=[], metavar="NAME", help="as --closed-loop, real time"
    )
    ap.add_argument("--budget-s", type=float, default=15.0, help="real-time drive seconds")
    ap.add_argument("--budget-rounds", type=int, default=2)
    ap.add_argument("--json", type=Path, default=None, help="write the figures here too")
    ap.add_argument("--_child", type=Path, help=argparse.SUPPRESS)
    ap.add_argument("--_index", type=int, default=0, help=argparse.SUPPRESS)
    ap.add_argument("--_passes", type=int, default=0, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    specs = list(BUILTIN) if args.candidate is None else args.candidate
    if args._child is not None:
        _child_count(args._child, specs, args._index, args._passes)
        return 0
    try:
        cands = candidates(specs)
        looped, budgeted = pick(cands, args.closed_loop), pick(cands, args.budget)
    except ValueError as e:
        ap.error(str(e))
    if args.list:
        for c in cands:
            print(f"{c.name:20s} {' '.join(c.set_args()) or '(config/sensors.yaml as it is)'}")
        return 0
    import cv2

    pool = cv2.getNumThreads()
    print(
        f"vo_tradeoff: OpenCV {cv2.__version__}, {len(cands)} sets, load "
        f"{' '.join(f'{x:.1f}' for x in os.getloadavg())} at the start"
    )
    for c in cands:
        print(f"  {c.name:20s} {' '.join(c.overrides) or '(config/sensors.yaml as it is)'}")
    tmp = Path(tempfile.mkdtemp(prefix="vo_tradeoff-"))
    result: dict = {"sets": {c.name: list(c.overrides) for c in cands}, "offline": {}}
    if not args.no_offline:
        # OpenCV's pool off: the calling thread does all of the work, its CPU is the cost
        # (the drives below run with the pool as the bridge has it)
        cv2.setNumThreads(0)
        for camera in args.cameras:
            frames = render_frames(camera, args.pairs, args.seed)
            ests = {c.name: estimate_all(frames, c.params) for c in cands}
            acc = {c.name: accuracy(frames, ests[c.name], ests[DEFAULTS]) for c in cands}
            cost = cost_blocks(frames, cands, args.blocks, args.cost_pairs)
            instr = None
            if args.cachegrind:
                instr = instructions(frames, cands, specs, args.cg_pairs, tmp)
            _print_offline(frames, cands, acc, cost, instr, args.cost_pairs, args.cg_pairs)
            result["offline"][camera] = {"accuracy": acc, "cost_ms": cost, "instructions": instr}
            print(f"  (load {' '.join(f'{x:.1f}' for x in os.getloadavg())} at the end)")
        cv2.setNumThreads(pool)
    if args.closed_loop:
        print(
            f"\n== closed loop: rover-hil drive --path straight (field, lockstep), seeds "
            f"{' '.join(map(str, args.seeds))}, {'to the path end' if args.duration is None else f'{args.duration:g} s'}"
        )
        rows = closed_loop(looped, args.seeds, args.duration)
        _print_loop_summary(rows, looped)
        result["closed_loop"] = rows
    if args.budget:
        print(f"\n== real-time budget: tools/bench_budget.py's measure, {args.budget_s:g} s drives")
        result["budget"] = budget(budgeted, args.budget_rounds, args.budget_s)
    if args.json:
        import json

        args.json.write_text(json.dumps(result, indent=1))
    return 0


def _print_loop_summary(rows: list, cands: Sequence[Candidate]) -> None:
    """Per set: wall and CPU per rover second as ratios to the defaults' run of the same seed
    (the runs end at the path's end, by the estimate: their lengths differ), medians."""
    base = {r["seed"]: r for r in rows if r["set"] == DEFAULTS}
    per = lambda r, k: r[k] / r["rover_s"]  # noqa: E731
    print("  per set, medians over the seeds (ratios to the defaults' run of the same seed):")
    for c in cands:
        rs = [r for r in rows if r["set"] == c.name]
        med = lambda f, rs=rs: statistics.median(f(r) for r in rs)  # noqa: E731
        print(
            f"  {c.name:20s} per rover s: wall "
            f"{med(lambda r: per(r, 'wall_s') / per(base[r['seed']], 'wall_s')):4.2f}, CPU "
            f"{med(lambda r: per(r, 'cpu_s') / per(base[r['seed']], 'cpu_s')):4.2f} "
            f"({med(lambda r: per(r, 'cpu_s')) * 1e3:.0f} ms), pace p50 "
            f"{med(lambda r: r['pace_p50'] / base[r['seed']]['pace_p50']):4.2f}; run wall "
            f"{med(lambda r: r['wall_s'] / base[r['seed']]['wall_s']):4.2f}; rover "
            f"{med(lambda r: r['rover_s']):.1f} s; |orientation final| "
            f"{med(lambda r: abs(r['orient_final'])):.3f} deg, |distance final| "
            f"{med(lambda r: abs(r['dist_final_mm'])):.2f} mm; drift "
            f"{med(lambda r: r['drift_mm']):.1f} mm {med(lambda r: abs(r['drift_yaw_deg'])):.3f} "
            f"deg; rejected "
            f"{med(lambda r: r['vo_rejected'] / r['vo_frames']):.1%}; exits "
            f"{dict(Counter(r['exit'] for r in rs))}"
        )


if __name__ == "__main__":
    raise SystemExit(main())
