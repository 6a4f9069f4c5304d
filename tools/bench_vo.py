"""Benchmark: visual odometry speed, CPU share and accuracy beside cv2.phaseCorrelate.

Both methods run in the same process on the same rendered frames of known motion
(firmware_sim's camera renderer, config/ defaults), at 640x480 and 320x240. Printed per
resolution: render time per frame, VO time and frames/s, CPU share of one core when paced at
the camera rate (process CPU time / wall time), median and p95 translation error [px] and
rotation error [deg], the same for cv2.phaseCorrelate (with a Hanning window, translation
only, its input conversion included), and the ratios ours / baseline.

Targets (issue "Drivers"): VO >= 30 frames/s at 640x480 and <= 25 % of one core at 30
frames/s. The accelerated simulation renders and processes 1,500 frames per run at 320x240;
the projected render + VO wall time of such a run is printed too.

    .venv/bin/python tools/bench_vo.py [--pairs 60] [--paced-s 3]
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
import time
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from firmware_sim.camera import CameraRenderer  # noqa: E402
from rover_hil.config import load  # noqa: E402
from rover_hil.estimation.visual_odometry import estimate_motion  # noqa: E402


def _truth(p1: tuple[float, float, float], p2: tuple[float, float, float]) -> np.ndarray:
    c, s = math.cos(p1[2]), math.sin(p1[2])
    wx, wy = p2[0] - p1[0], p2[1] - p1[1]
    return np.array([c * wx + s * wy, -s * wx + c * wy, p2[2] - p1[2]])


def _pairs(renderer: CameraRenderer, n: int, rotate: bool, seed: int) -> tuple[list, float]:
    """n frame pairs of known motion (up to 8 px, 1.5 deg), and the mean render time [s]."""
    px = renderer.m_per_px
    rng = np.random.default_rng(seed)
    out = []
    renderer.render(0.0, 0.0, 0.0)  # warm the tile cache around the start
    t_render = 0.0
    for i in range(n):
        p1 = (rng.uniform(-0.05, 0.05), rng.uniform(-0.05, 0.05), rng.uniform(-math.pi, math.pi))
        step = rng.uniform(-8, 8, 2) * px
        dyaw = math.radians(rng.uniform(-1.5, 1.5)) if rotate else 0.0
        p2 = (p1[0] + step[0], p1[1] + step[1], p1[2] + dyaw)
        d = _truth(p1, p2)
        v = d[:2] * 30.0  # the velocity that joins them at 30 Hz: realistic motion blur
        t0 = time.perf_counter()
        a = renderer.render(*p1, v[0], v[1], seq=2 * i + 1)
        b = renderer.render(*p2, v[0], v[1], seq=2 * i + 2)
        t_render += time.perf_counter() - t0
        out.append((a, b, d))
    return out, t_render / (2 * n)


def _ours(pairs: list, mm: float, vo) -> tuple[float, np.ndarray, np.ndarray, int]:  # type: ignore[no-untyped-def]
    px = mm * 1e-3
    terr, rerr, rejected = [], [], 0
    t0 = time.perf_counter()
    ests = [estimate_motion(a, b, mm, vo) for a, b, _ in pairs]
    dt = (time.perf_counter() - t0) / len(pairs)
    for e, (_, _, d) in zip(ests, pairs, strict=True):
        if not e.ok:
            rejected += 1
            continue
        terr.append(math.hypot(e.dx_m - d[0], e.dy_m - d[1]) / px)
        rerr.append(abs(math.degrees(e.dyaw_rad - d[2])))
    return dt, np.array(terr), np.array(rerr), rejected


def _phase_correlate(pairs: list, mm: float) -> tuple[float, np.ndarray]:
    px = mm * 1e-3
    h, w = pairs[0][0].shape
    win = cv2.createHanningWindow((w, h), cv2.CV_32F)
    errs = []
    t0 = time.perf_counter()
    shifts = [
        cv2.phaseCorrelate(a.astype(np.float32), b.astype(np.float32), win)[0] for a, b, _ in pairs
    ]
    dt = (time.perf_counter() - t0) / len(pairs)
    for (su, sv), (_, _, d) in zip(shifts, pairs, strict=True):
        # Content moves by (-dx, +dy) px in (u, v) when the body moves by (dx, dy).
        errs.append(math.hypot(-su - d[0] / px, sv - d[1] / px))
    return dt, np.array(errs)


def _cpu_share(pairs: list, mm: float, vo, fps: float, seconds: float) -> float:  # type: ignore[no-untyped-def]
    """Process CPU time / wall time while running VO paced at `fps` on absolute deadlines."""
    period = 1.0 / fps
    n = max(1, int(seconds * fps))
    c0, w0 = time.process_time(), time.perf_counter()
    for k in range(n):
        a, b, _ = pairs[k % len(pairs)]
        estimate_motion(a, b, mm, vo)
        delay = w0 + (k + 1) * period - time.perf_counter()
        if delay > 0:
            time.sleep(delay)
    return (time.process_time() - c0) / (time.perf_counter() - w0)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--pairs", type=int, default=60, help="frame pairs per resolution")
    ap.add_argument("--paced-s", type=float, default=3.0, help="seconds of the paced CPU run")
    args = ap.parse_args(argv)
    cfg = load()
    cam0, vo = cfg.sensors.camera, cfg.sensors.vo
    fps = cam0.fps
    print(f"OpenCV {cv2.__version__}; {args.pairs} pairs per resolution; camera {fps:g} Hz")
    ok_all = True
    for w, h in ((640, 480), (320, 240)):
        cam = dataclasses.replace(cam0, width_px=w, height_px=h)
        r = CameraRenderer(cam, cfg.sim.camera)
        trans, t_render = _pairs(r, args.pairs, rotate=False, seed=1)
        mixed, _ = _pairs(r, args.pairs, rotate=True, seed=2)
        mm = cam.mm_per_px
        ours_t, ours_e, _, rej_t = _ours(trans, mm, vo)
        ours_tm, ours_em, ours_rm, rej_m = _ours(mixed, mm, vo)
        pc_t, pc_e = _phase_correlate(trans, mm)
        share = _cpu_share(mixed, mm, vo, fps, args.paced_s)
        ours_ms = 0.5 * (ours_t + ours_tm) * 1e3
        print(f"\n== {w}x{h}")
        print(f"render                      {t_render * 1e3:7.2f} ms/frame")
        print(
            f"cv2.phaseCorrelate (base)   {pc_t * 1e3:7.2f} ms  {1 / pc_t:7.0f} fr/s  "
            f"err median {np.median(pc_e):.4f} px  p95 {np.percentile(pc_e, 95):.4f} px "
            "(translation only)"
        )
        print(
            f"ours, translation only      {ours_t * 1e3:7.2f} ms  {1 / ours_t:7.0f} fr/s  "
            f"err median {np.median(ours_e):.4f} px  p95 {np.percentile(ours_e, 95):.4f} px  "
            f"rejected {rej_t}"
        )
        print(
            f"ours, translation+rotation  {ours_tm * 1e3:7.2f} ms  {1 / ours_tm:7.0f} fr/s  "
            f"err median {np.median(ours_em):.4f} px  p95 {np.percentile(ours_em, 95):.4f} px  "
            f"rot median {np.median(ours_rm):.5f} deg  max {ours_rm.max():.5f} deg  "
            f"rejected {rej_m}"
        )
        print(
            f"ratio ours/base: time {ours_t / pc_t:.2f}x, translation error "
            f"{np.median(ours_e) / np.median(pc_e):.3f}x"
        )
        print(
            f"CPU share at {fps:g} fr/s       {share * 100:6.1f} % of one core (process CPU / wall)"
        )
        if (w, h) == (640, 480):
            fr_s = 1e3 / ours_ms
            ok = fr_s >= 30 and share <= 0.25
            ok_all &= ok
            print(
                f"target >= 30 fr/s and <= 25 % of a core at 640x480: {fr_s:.0f} fr/s, "
                f"{share * 100:.1f} %: {'PASS' if ok else 'FAIL'}"
            )
        else:
            run = 1500 * (t_render + ours_ms * 1e-3)
            print(
                f"accelerated run, 1500 frames: render + VO {run:.2f} s wall "
                f"({(t_render * 1e3 + ours_ms):.2f} ms/frame; the run spans {1500 / fps:.0f} s "
                f"simulated, so camera work alone allows {1500 / fps / run:.0f}x real time)"
            )
        acc_ok = np.median(ours_em) <= 0.05 and np.median(ours_rm) <= 0.01
        ok_all &= bool(acc_ok)
        print(f"accuracy target (median <= 0.05 px, <= 0.01 deg): {'PASS' if acc_ok else 'FAIL'}")
    return 0 if ok_all else 1


if __name__ == "__main__":
    raise SystemExit(main())
