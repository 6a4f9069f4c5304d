"""Visual odometry of the downward telecentric camera: two frames in, planar motion out.

Method: pyramidal Lucas-Kanade on a regular grid of windows (sand is textured everywhere,
so a grid costs no detector time), LK's minimum-eigenvalue gate to drop flat windows, then
a 4-DOF similarity fit (cv2.estimateAffinePartial2D, RANSAC + Levenberg-Marquardt refine).
The telecentric lens gives a constant scale (mm_per_px), so the fitted scale must be ~1 and
serves only as a quality check. Plain cv2.phaseCorrelate is biased by up to 0.17 px
(docs/facts) and is used only as the benchmark baseline (tools/bench_vo.py).

Image axes (docs/protocol.md, Camera socket): image column u (rightwards) = body +x
(forward), image row v (downwards) = body -y (so image "up" is body left); the image centre
((W-1)/2, (H-1)/2) looks at the body reference point. Yaw is counter-clockwise positive seen
from above, i.e. in body (x, y).

Motion convention: a ground point with body coordinates b1 in the previous frame has
b2 = R(-dyaw) (b1 - d) in the current one, where d = (dx_m, dy_m) is the displacement of the
body expressed in the PREVIOUS body frame and dyaw the heading increment.

Pure: no I/O, no clock; same inputs, same answer. Its only state is a memo of the tracking
grid per image size and parameters (read-only arrays), which changes no answer.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from rover_hil.estimation.estimator import VOIncrement
from rover_hil.sections import VOConfig

VOParams = VOConfig  # the parameters are the config dataclass (config/sensors.yaml vo:)

__all__ = ["VOEstimate", "VOParams", "estimate_motion", "grid_points"]


@dataclass(frozen=True)
class VOEstimate:
    """One frame-to-frame motion measurement.

    dx_m, dy_m: body displacement in the previous frame's body axes; dyaw_rad: CCW heading
    increment. When ok is False they hold the rejected fit (for logs; 0.0 if there was none)
    and confidence is 0. vbx_m_s, vby_m_s, yaw_rate_rad_s are NaN unless dt_s was given.
    """

    dx_m: float
    dy_m: float
    dyaw_rad: float
    confidence: float
    ok: bool
    reason: str
    inliers: int  # RANSAC inliers of the similarity fit
    tracked: int  # windows LK tracked (texture gate passed, inside the image)
    windows: int  # windows tried
    scale: float  # fitted scale; 1 for a telecentric lens
    residual_px: float  # RMS residual of the inliers [px]
    shift_px: float  # translation magnitude in the image [px]
    vbx_m_s: float = math.nan
    vby_m_s: float = math.nan
    yaw_rate_rad_s: float = math.nan


def grid_points(width: int, height: int, params: VOParams) -> np.ndarray:
    """(N, 1, 2) float32 window centres of the LK grid, in image pixels."""
    m = params.grid_margin_frac
    xs = np.linspace(m * (width - 1), (1 - m) * (width - 1), params.grid_cols)
    ys = np.linspace(m * (height - 1), (1 - m) * (height - 1), params.grid_rows)
    gx, gy = np.meshgrid(xs, ys)
    return np.stack([gx.ravel(), gy.ravel()], axis=-1).astype(np.float32).reshape(-1, 1, 2)


@dataclass(frozen=True)
class _Grid:
    """What every frame pair of one image size and parameters shares (read-only arrays)."""

    pts: np.ndarray  # (N, 1, 2) float32: grid_points
    q1: np.ndarray  # (N, 2) float32: the points centred, y up (the fit's first point set)
    centre: np.ndarray  # (2,) float32: the image centre ((W-1)/2, (H-1)/2), exact in float32
    flip: np.ndarray  # (2,) float32: (1, -1), image rows down to body y up
    hi: np.ndarray  # (N, 2) float32: (W-1, H-1) per point, the last pixel a point may be on


@functools.lru_cache(maxsize=8)
def _grid(width: int, height: int, params: VOParams) -> _Grid:
    """The grid and what follows from it alone, made once per image size and parameters
    (grid_points was ~5 % of a frame pair's time; the centred points as many calls again):
    read-only, as every call shares them."""
    pts = grid_points(width, height, params)
    centre = np.array([(width - 1) / 2.0, (height - 1) / 2.0])
    q1 = ((pts.reshape(-1, 2) - centre) * np.array([1.0, -1.0])).astype(np.float32)
    hi = np.tile(np.array([width - 1, height - 1], np.float32), (len(pts), 1))
    grid = _Grid(pts, q1, centre.astype(np.float32), np.array([1.0, -1.0], np.float32), hi)
    for a in (grid.pts, grid.q1, grid.centre, grid.flip, grid.hi):
        a.setflags(write=False)
    return grid


def _check_image(name: str, img: np.ndarray) -> None:
    if not isinstance(img, np.ndarray) or img.dtype != np.uint8 or img.ndim != 2:
        got = (
            f"{img.dtype} array of shape {img.shape}" if isinstance(img, np.ndarray) else type(img)
        )
        raise ValueError(f"estimate_motion: {name} must be a 2-D uint8 grey image (got {got})")


def _reject(
    reason: str, windows: int, tracked: int = 0, inliers: int = 0, **fit: float
) -> VOEstimate:
    return VOEstimate(
        dx_m=fit.get("dx_m", 0.0),
        dy_m=fit.get("dy_m", 0.0),
        dyaw_rad=fit.get("dyaw_rad", 0.0),
        confidence=0.0,
        ok=False,
        reason=reason,
        inliers=inliers,
        tracked=tracked,
        windows=windows,
        scale=fit.get("scale", math.nan),
        residual_px=fit.get("residual_px", math.nan),
        shift_px=fit.get("shift_px", math.nan),
    )


def estimate_motion(
    prev: np.ndarray,
    curr: np.ndarray,
    mm_per_px: float,
    params: VOParams | None = None,
    gyro_dyaw_rad: float | None = None,
    dt_s: float | None = None,
) -> VOEstimate:
    """Body motion from frame `prev` to frame `curr` (see the module docstring for axes).

    gyro_dyaw_rad: the gyro's yaw increment over the same interval, if known: it gates the
    result (gyro_tolerance_deg) and, with params.gyro_seed, also seeds the LK search and
    weights the confidence by the agreement. dt_s: the frame interval, if known: it enables
    the speed and yaw-rate gates and the velocity fields.
    """
    import cv2  # here: the bridge imports this module without a camera too (30 ms)

    p = params if params is not None else VOParams()
    _check_image("prev", prev)
    _check_image("curr", curr)
    if prev.shape != curr.shape:
        raise ValueError(
            f"estimate_motion: frame shapes differ: prev {prev.shape}, curr {curr.shape}"
        )
    if not mm_per_px > 0:
        raise ValueError(f"estimate_motion: mm_per_px must be > 0 (got {mm_per_px})")
    if dt_s is not None and not dt_s > 0:
        raise ValueError(f"estimate_motion: dt_s must be > 0 (got {dt_s})")
    h, w = prev.shape
    grid = _grid(w, h, p)
    pts = grid.pts
    n = len(pts)

    flags = cv2.OPTFLOW_LK_GET_MIN_EIGENVALS
    guess = None
    if gyro_dyaw_rad is not None and p.gyro_seed:
        # Seed LK with the gyro's rotation about the image centre (image rows point down, so
        # a CCW body yaw turns image content by +dyaw in (u, v)): p2 = c + R(dyaw)(p1 - c).
        c, s = math.cos(gyro_dyaw_rad), math.sin(gyro_dyaw_rad)
        rel = pts.reshape(-1, 2) - grid.centre
        rot = np.array([[c, -s], [s, c]], dtype=np.float32)
        guess = (rel @ rot.T + grid.centre).astype(np.float32).reshape(-1, 1, 2)
        flags |= cv2.OPTFLOW_USE_INITIAL_FLOW
    win = (p.lk_window_px, p.lk_window_px)
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, p.lk_max_iters, p.lk_epsilon_px)
    nxt, status, _ = cv2.calcOpticalFlowPyrLK(
        prev, curr, pts, guess, winSize=win, maxLevel=p.lk_levels, criteria=crit,
        flags=flags, minEigThreshold=p.min_eig,
    )  # fmt: skip
    # LK may report points that drifted outside the image as tracked; drop them (a NaN
    # fails both tests).
    q = nxt.reshape(-1, 2)
    inside = (q >= 0) & (q <= grid.hi)
    good = np.logical_and(inside[:, 0], inside[:, 1])
    good &= status.ravel() == 1
    tracked = int(np.count_nonzero(good))
    if tracked < p.min_inliers:
        return _reject(f"low texture: {tracked} of {n} windows trackable", n, tracked)

    # Fit in centred pixel coordinates with y up (body axes, in pixels). In float32 the
    # centring is the float64 difference rounded once (the exact difference of a float32 and
    # a half-integer fits a float64), and the flip is exact: the same values as in float64.
    q1 = grid.q1[good]
    q2 = q[good]
    q2 -= grid.centre
    q2 *= grid.flip
    m, inl = cv2.estimateAffinePartial2D(
        q1, q2, method=cv2.RANSAC, ransacReprojThreshold=p.ransac_threshold_px,
        maxIters=2000, confidence=0.995, refineIters=10,
    )  # fmt: skip
    if m is None or inl is None:
        return _reject("no consistent motion (fit failed)", n, tracked)
    mask = inl.ravel() == 1
    inliers = int(np.count_nonzero(mask))
    (a, _, t0), (b, _, t1) = m.tolist()
    scale = math.hypot(a, b)
    alpha = math.atan2(b, a)  # q2 = scale R(alpha) q1 + t, and alpha = -dyaw
    dyaw = -alpha
    cy, sy = math.cos(dyaw), math.sin(dyaw)
    # Python floats: the same IEEE operations, one by one, as numpy's float64 did here.
    dpx, dpy = -(cy * t0 - sy * t1) / scale, -(sy * t0 + cy * t1) / scale
    m_per_px = mm_per_px * 1e-3
    dx, dy = dpx * m_per_px, dpy * m_per_px
    resid = math.nan
    if inliers:
        # numpy's reductions, as np.sqrt(np.mean(np.sum(d ** 2, axis=1))) made them: each
        # row's two squares added, then the rows' pairwise sum over the inliers.
        d = q1[mask] @ m[:, :2].T + m[:, 2]
        d -= q2[mask]
        d *= d
        resid = math.sqrt(float(np.add.reduce(np.add.reduce(d, axis=1))) / inliers)
    shift = math.hypot(dpx, dpy)
    fit = dict(dx_m=dx, dy_m=dy, dyaw_rad=dyaw, scale=scale, residual_px=resid, shift_px=shift)

    if inliers < p.min_inliers:
        return _reject(f"too few inliers: {inliers} < {p.min_inliers}", n, tracked, inliers, **fit)
    ratio = inliers / tracked
    if ratio < p.min_inlier_ratio:
        return _reject(
            f"inlier ratio {ratio:.2f} < {p.min_inlier_ratio:g}", n, tracked, inliers, **fit
        )
    if abs(scale - 1.0) > p.max_scale_error:
        return _reject(f"scale {scale:.4f} is not 1 (telecentric)", n, tracked, inliers, **fit)
    if shift > p.max_shift_px:
        return _reject(f"shift {shift:.1f} px > {p.max_shift_px:g} px", n, tracked, inliers, **fit)
    if dt_s is not None:
        speed = math.hypot(dx, dy) / dt_s
        if speed > p.max_speed_m_s:
            return _reject(
                f"implausible speed {speed:.3f} m/s > {p.max_speed_m_s:g}",
                n,
                tracked,
                inliers,
                **fit,
            )
        rate = math.degrees(abs(dyaw)) / dt_s
        if rate > p.max_yaw_rate_deg_s:
            return _reject(
                f"implausible yaw rate {rate:.1f} deg/s > {p.max_yaw_rate_deg_s:g}",
                n, tracked, inliers, **fit,
            )  # fmt: skip
    confidence = min(1.0, inliers / p.confidence_inliers) * ratio
    if gyro_dyaw_rad is not None:
        diff = math.degrees(abs(dyaw - gyro_dyaw_rad))
        if diff > p.gyro_tolerance_deg:
            return _reject(
                f"yaw {math.degrees(dyaw):.3f} deg disagrees with gyro "
                f"{math.degrees(gyro_dyaw_rad):.3f} deg by {diff:.3f} > {p.gyro_tolerance_deg:g}",
                n, tracked, inliers, **fit,
            )  # fmt: skip
        if p.gyro_seed:
            confidence *= 1.0 - 0.5 * diff / p.gyro_tolerance_deg
    vel = {}
    if dt_s is not None:
        vel = dict(vbx_m_s=dx / dt_s, vby_m_s=dy / dt_s, yaw_rate_rad_s=dyaw / dt_s)
    return VOEstimate(
        dx_m=dx, dy_m=dy, dyaw_rad=dyaw, confidence=float(confidence), ok=True, reason="",
        inliers=inliers, tracked=tracked, windows=n, scale=scale, residual_px=resid,
        shift_px=shift, **vel,
    )  # fmt: skip


def compose_increments(items: list[tuple[float, float, VOEstimate]]) -> VOIncrement | None:
    """The VO results of one sensor cycle, (frame time, span, estimate) each, composed into
    the estimator's one increment (in the first frame's body frame); None when no frame pair
    was estimated. If any pair was rejected, a not-ok increment: the cycle's frames came, but
    their chain of motion is broken there, so the estimator restarts it at this cycle's pose
    (dead-reckoned) instead of adding the next increment to the pose before the gap."""
    if not items:
        return None
    if not all(e.ok for _, _, e in items):
        return VOIncrement(0.0, 0.0, 0.0, 0.0, False, span_s=sum(span for _, span, _ in items))
    dx = dy = yaw = span_s = 0.0
    conf = 1.0
    for _, span, e in items:
        c, s = math.cos(yaw), math.sin(yaw)
        dx += c * e.dx_m - s * e.dy_m
        dy += s * e.dx_m + c * e.dy_m
        yaw += e.dyaw_rad
        span_s += span
        conf = min(conf, e.confidence)
    return VOIncrement(dx, dy, yaw, conf, True, span_s=span_s)
