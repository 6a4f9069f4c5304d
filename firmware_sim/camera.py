"""The simulated downward telecentric camera: sand texture, rendering, and its frame server.

Sand: an unbounded ground texture generated per tile from (texture_seed, tile index), so a run
of any length never repeats. White noise is seeded per tile; each tile's texture is that noise
(with a border borrowed from its neighbours' noise) filtered at three grain scales and
normalised by the filters' known gain, so tiles join without seams and the same seed always
gives the same sand. Tiles are cached.

Axes (docs/protocol.md, Camera socket): texture column = slope-frame x / pixel size, texture
row = -y / pixel size (a map seen from above); image column u = body +x, image row v = body
-y, image centre = body reference point. Frames are timestamped at mid-exposure.

The frame server speaks the "Camera socket" format of docs/protocol.md. It is written here
from that document, independently of the decoder in drivers/camera_frames.py, so a test of one
against the other checks the document, not one piece of code against itself.
"""

from __future__ import annotations

import contextlib
import math
import os
import socket
import stat
import struct
import threading
import zlib
from collections import OrderedDict
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path
from typing import TYPE_CHECKING

import cv2
import numpy as np

from rover_hil.sections import Camera
from rover_hil.sim_sections import SimCamera

if TYPE_CHECKING:
    from firmware_sim.field import CameraErrors

# ----------------------------------------------------------------------------- sand texture
_CACHE_TILES = 64  # ~16 MiB of 512^2 uint8 tiles plus their noise; enough for a 640x480 view
# The view's travel [texture px] from where its mosaic was built before the tiles beyond the
# side it moves towards are made ahead: it rebuilds after >= T/2 (256 px at T = 512), ~5 s
# at the paper's 0.02 m/s and 0.2 mm/px, so the tiles get nearly all of that time.
PREFETCH_AFTER_PX = 16.0


def _zigzag(i: int) -> int:
    """Map any integer tile index to a distinct non-negative one (SeedSequence needs >= 0)."""
    return 2 * i if i >= 0 else -2 * i - 1


class SandTexture:
    """An unbounded, seeded, non-repeating sand texture in texture pixels (uint8)."""

    def __init__(self, cfg: SimCamera) -> None:
        self.cfg = cfg
        self.tile = cfg.tile_px
        scales = [
            (cfg.fine_sigma_px, cfg.fine_weight),
            (cfg.medium_sigma_px, cfg.medium_weight),
            (cfg.coarse_sigma_px, cfg.coarse_weight),
        ]
        self._kernels = []
        for sigma, weight in scales:
            if weight == 0:
                continue
            k = cv2.getGaussianKernel(2 * math.ceil(3 * sigma) + 1, sigma, cv2.CV_32F)
            # White noise of unit variance through a separable kernel k k^T has standard
            # deviation ||k||^2: dividing by it gives each scale unit variance everywhere,
            # with no per-tile statistics that would leave seams.
            gain = float(np.sum(k.astype(np.float64) ** 2))
            self._kernels.append((k, weight / gain))
        if not self._kernels:
            raise ValueError("sim.camera: at least one of fine/medium/coarse_weight must be > 0")
        # The scales filter the same noise, so they correlate: the texture's standard
        # deviation is the L2 norm of the summed 2-D kernel, computed exactly here.
        self.pad = max(len(k) // 2 for k, _ in self._kernels)
        size = 2 * self.pad + 1
        combined = np.zeros((size, size))
        for k, w in self._kernels:
            o = self.pad - len(k) // 2
            k64 = k.astype(np.float64).ravel()
            combined[o : o + len(k), o : o + len(k)] += w * np.outer(k64, k64)
        self._scale = cfg.contrast_dn / float(np.sqrt(np.sum(combined**2)))
        if self.pad > self.tile:
            raise ValueError(
                f"sim.camera: tile_px {self.tile} must be >= 3 x the largest grain sigma"
            )
        self._noise: OrderedDict[tuple[int, int], np.ndarray] = OrderedDict()
        self._tiles: OrderedDict[tuple[int, int], np.ndarray] = OrderedDict()
        # Tiles are also made ahead of the view in a worker thread (prefetch): made on demand
        # they stall the frame that first needs them (docs/simulator.md, "Camera texture
        # tiles"), and in lockstep that stall holds up the whole simulator.
        self._lock = threading.RLock()
        self._pool: ThreadPoolExecutor | None = None
        self._queued: set[tuple[int, int]] = set()

    def prefetch(self, keys: list[tuple[int, int]]) -> None:
        """Generate these tiles in the background if they are not cached yet."""
        with self._lock:
            todo = [k for k in keys if k not in self._tiles and k not in self._queued]
            if not todo:
                return
            if self._pool is None:
                self._pool = ThreadPoolExecutor(1, thread_name_prefix="sand-prefetch")
            self._queued.update(todo)
        for k in todo:
            self._pool.submit(self._prefetch_one, k)

    def _prefetch_one(self, key: tuple[int, int]) -> None:
        try:
            self.tile_image(*key)
        finally:
            with self._lock:
                self._queued.discard(key)

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=False, cancel_futures=True)

    def _cached(self, cache: OrderedDict, key: tuple[int, int]) -> np.ndarray | None:
        """A tile of one of the two LRU caches (the noise, the texture), freshly used."""
        with self._lock:
            v = cache.get(key)
            if v is not None:
                cache.move_to_end(key)
            return v

    def _cache(self, cache: OrderedDict, key: tuple[int, int], value: np.ndarray) -> None:
        with self._lock:
            cache[key] = value
            if len(cache) > _CACHE_TILES:
                cache.popitem(last=False)

    def _noise_tile(self, ix: int, iy: int) -> np.ndarray:
        key = (ix, iy)
        n = self._cached(self._noise, key)
        if n is not None:
            return n
        seq = np.random.SeedSequence([self.cfg.texture_seed, _zigzag(ix), _zigzag(iy)])
        rng = np.random.default_rng(seq)
        n = rng.standard_normal((self.tile, self.tile), dtype=np.float32)
        self._cache(self._noise, key, n)
        return n

    def tile_image(self, ix: int, iy: int) -> np.ndarray:
        """Texture tile (ix = column index, iy = row index), tile_px square, uint8."""
        key = (ix, iy)
        t = self._cached(self._tiles, key)
        if t is not None:
            return t
        T, P = self.tile, self.pad
        # The tile's noise with a border of P borrowed from its eight neighbours, copied as
        # just that (T + 2P square, not the 3T square of all nine tiles: 1.25 of 9.4 MB here).
        # The filters see the same pixels either way: OpenCV takes a numpy view for an array
        # of its own and reflects at its edges, never reading the memory around it.
        noise = np.empty((T + 2 * P, T + 2 * P), np.float32)
        spans = ((-1, T - P, T), (0, 0, T), (1, 0, P))  # neighbour, its rows/cols [start, stop)
        r = 0
        for j, r0, r1 in spans:
            c = 0
            for i, c0, c1 in spans:
                noise[r : r + r1 - r0, c : c + c1 - c0] = self._noise_tile(ix + i, iy + j)[
                    r0:r1, c0:c1
                ]
                c += c1 - c0
            r += r1 - r0
        acc = np.zeros_like(noise)
        for k, w in self._kernels:
            acc += w * cv2.sepFilter2D(noise, cv2.CV_32F, k, k, borderType=cv2.BORDER_REFLECT)
        core = acc[P : P + T, P : P + T] * self._scale + self.cfg.mean_dn
        t = np.clip(core + 0.5, 0, 255).astype(np.uint8)
        # Generated twice (prefetch and demand at once) is harmless: same seed, same tile.
        self._cache(self._tiles, key, t)
        return t

    def region(self, col0: int, row0: int, width: int, height: int) -> np.ndarray:
        """The texture over columns [col0, col0+width) and rows [row0, row0+height)."""
        T = self.tile
        out = np.empty((height, width), np.uint8)
        for iy in range(row0 // T, (row0 + height - 1) // T + 1):
            for ix in range(col0 // T, (col0 + width - 1) // T + 1):
                t = self.tile_image(ix, iy)
                c0, r0 = max(col0, ix * T), max(row0, iy * T)
                c1, r1 = min(col0 + width, (ix + 1) * T), min(row0 + height, (iy + 1) * T)
                out[r0 - row0 : r1 - row0, c0 - col0 : c1 - col0] = t[
                    r0 - iy * T : r1 - iy * T, c0 - ix * T : c1 - ix * T
                ]
        return out


# ----------------------------------------------------------------------------- rendering
class CameraRenderer:
    """Renders the downward view at a pose: texture warp, motion blur, low texture, noise.

    With `errors` (the field profile, firmware_sim.field.CameraErrors) the camera is not the
    configured one: its true pixel size is scale x the configured, its image axes are turned
    from the body's by the mount yaw, its optics blur (point spread plus defocus from the
    height error `conditions(x, y)` returns with the local texture contrast), its lighting
    falls off to the corners and flickers from frame to frame."""

    def __init__(
        self,
        camera: Camera,
        sim: SimCamera,
        errors: CameraErrors | None = None,
        conditions: Callable[[float, float], tuple[float, float]] | None = None,
    ) -> None:
        self.width = camera.width_px
        self.height = camera.height_px
        self.m_per_px = camera.mm_per_px * 1e-3 * (errors.scale if errors is not None else 1.0)
        self.sim = sim
        self.errors = errors
        self.conditions = conditions
        self._vignette: np.ndarray | None = None
        self.texture = SandTexture(sim)
        self._mosaic: np.ndarray | None = None
        self._origin = (0, 0)  # texture (col, row) of the mosaic's pixel (0, 0)
        self._built_at = (0.0, 0.0)  # the view's (col, row) when the mosaic was built
        self._ahead: set[tuple[int, bool]] = set()  # sides (axis, +) prefetched since then
        # Half-diagonal of the view, plus room for a blur kernel and interpolation.
        self._reach = 0.5 * math.hypot(self.width, self.height) + 4
        # The sensor noise of a frame depends on its seq alone, so the noise of the next frame
        # is drawn ahead in a worker thread (prefetch_noise; OpenCV and numpy release the GIL
        # while they draw) and off the render's critical path in lockstep. Same seed, same
        # draws, in whichever thread: the frames are the same.
        self._noise_pool: ThreadPoolExecutor | None = None
        self._noise_ahead: dict[int, Future] = {}
        self._noise_closed = False

    def _frame_noise(self, seq: int) -> object:
        """The random draws of frame `seq`: the ideal camera's int16 read noise (cv2's RNG is
        thread-local; seeding it per frame makes the noise reproducible), or the field
        camera's (lighting, scaled float32 read noise) from its per-frame numpy stream."""
        if self.errors is None:
            cv2.setRNGSeed((self.sim.texture_seed * 1_000_003 + seq) & 0x7FFFFFFF)
            n = np.empty((self.height, self.width), np.int16)
            cv2.randn(n, 0.0, self.sim.noise_dn)
            return n
        rng = np.random.default_rng([self.errors.seed, seq])
        # The lighting (flicker gain x vignetting) and the scaled read noise: two whole-image
        # products that depend on seq alone, so they are made here, ahead, too.
        gain = 1.0 + self.errors.gain_flicker_sd * float(rng.standard_normal())
        lighting = gain * self._vignetting()
        noise = None
        if self.sim.noise_dn > 0:
            noise = rng.standard_normal((self.height, self.width), dtype=np.float32)
            noise *= np.float32(self.sim.noise_dn)
        return lighting, noise

    def _noise(self, seq: int) -> object:
        ahead = self._noise_ahead.pop(seq, None)
        if ahead is not None and not ahead.cancelled():
            return ahead.result()
        return self._frame_noise(seq)

    def prefetch_noise(self, seq: int) -> None:
        """Start drawing frame `seq`'s noise in the background (CameraSim: the next frame)."""
        if self._noise_closed or (self.errors is None and self.sim.noise_dn <= 0):
            return
        for stale in [k for k in self._noise_ahead if k < seq]:
            self._noise_ahead.pop(stale).cancel()
        if seq not in self._noise_ahead:
            if self.errors is not None:
                self._vignetting()  # made once, here, not raced by the worker
            if self._noise_pool is None:
                self._noise_pool = ThreadPoolExecutor(1, thread_name_prefix="camera-noise")
            self._noise_ahead[seq] = self._noise_pool.submit(self._frame_noise, seq)

    def close(self) -> None:
        """Stop the background threads (tile prefetch, noise ahead)."""
        self.texture.close()
        self._noise_closed = True  # a render after close draws its own noise
        if self._noise_pool is not None:
            self._noise_pool.shutdown(wait=False, cancel_futures=True)

    def _ensure_mosaic(self, col: float, row: float, extra: float) -> None:
        """Keep a cached texture mosaic covering the view; rebuilt only when the view leaves it."""
        r = self._reach + extra
        if self._mosaic is not None:
            oc, orow = self._origin
            mh, mw = self._mosaic.shape
            if (
                col - r >= oc
                and row - r >= orow
                and col + r < oc + mw - 1
                and row + r < orow + mh - 1
            ):
                self._prefetch_ahead(col, row, r)
                return
        c0, r0, c1, r1 = self._mosaic_bounds(col, row, r)
        self._mosaic = self.texture.region(c0, r0, c1 - c0, r1 - r0)
        self._origin = (c0, r0)
        self._built_at = (col, row)
        self._ahead = set()

    def _mosaic_bounds(self, col: float, row: float, r: float) -> tuple[int, int, int, int]:
        """The texture span (col0, row0, col1, row1) of a mosaic built for a view of half-size
        r at (col, row): whole tiles, with half a tile of slack each side, so that the view
        travels >= T/2 before the next rebuild."""
        T = self.texture.tile
        m = T // 2
        return (
            math.floor((col - r - m) / T) * T,
            math.floor((row - r - m) / T) * T,
            (math.floor((col + r + m) / T) + 1) * T,
            (math.floor((row + r + m) / T) + 1) * T,
        )

    def _prefetch_ahead(self, col: float, row: float, r: float) -> None:
        """Once the view has moved PREFETCH_AFTER_PX towards a side of the mosaic since it was
        built, make in the background the tiles that a rebuild there will need: the mosaic of
        the view carried on to that edge (to both edges, moving towards a corner). The ring
        all round that was made before (12 tiles at the start, 8 of them never seen on a
        straight path) waits for the view to move that way; the frames are the same."""
        oc, orow = self._origin
        mh, mw = self._mosaic.shape  # type: ignore[union-attr]
        bc, br = self._built_at
        dc, dr = col - bc, row - br
        sides = {(axis, d > 0) for axis, d in ((0, dc), (1, dr)) if abs(d) >= PREFETCH_AFTER_PX}
        if sides <= self._ahead:
            return
        self._ahead |= sides
        ec = (oc + mw - 1 - r if dc > 0 else oc + r) if abs(dc) >= PREFETCH_AFTER_PX else col
        er = (orow + mh - 1 - r if dr > 0 else orow + r) if abs(dr) >= PREFETCH_AFTER_PX else row
        T = self.texture.tile
        keys: dict[tuple[int, int], None] = {}
        for pc, pr in ((ec, row), (col, er), (ec, er)):
            c0, r0, c1, r1 = self._mosaic_bounds(pc, pr, r)
            for iy in range(r0 // T, r1 // T):
                for ix in range(c0 // T, c1 // T):
                    if not (oc <= ix * T < oc + mw and orow <= iy * T < orow + mh):
                        keys[(ix, iy)] = None
        self.texture.prefetch(list(keys))

    def render_clean(self, x_m: float, y_m: float, yaw_rad: float) -> np.ndarray:
        """The noiseless, blur-free view at pose (x, y, yaw) in the slope frame."""
        return self._warp(x_m, y_m, yaw_rad, 0.0)

    def _warp(self, x_m: float, y_m: float, yaw_rad: float, extra: float) -> np.ndarray:
        col, row = x_m / self.m_per_px, -y_m / self.m_per_px
        self._ensure_mosaic(col, row, extra)
        assert self._mosaic is not None
        oc, orow = self._origin
        c, s = math.cos(yaw_rad), math.sin(yaw_rad)
        cu, cv = (self.width - 1) / 2.0, (self.height - 1) / 2.0
        # image (u, v) -> texture: col = X/px + c (u-cu) + s (v-cv); row = -Y/px - s (u-cu) + c (v-cv)
        m = np.array(
            [
                [c, s, col - oc - c * cu - s * cv],
                [-s, c, row - orow + s * cu - c * cv],
            ]
        )
        return cv2.warpAffine(
            self._mosaic, m, (self.width, self.height),
            flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP, borderMode=cv2.BORDER_REFLECT,
        )  # fmt: skip

    def render(
        self,
        x_m: float,
        y_m: float,
        yaw_rad: float,
        vbx_m_s: float = 0.0,
        vby_m_s: float = 0.0,
        seq: int = 0,
        low_texture: bool = False,
    ) -> np.ndarray:
        """One camera frame at mid-exposure pose (x, y, yaw) moving at body velocity (vbx, vby).

        Deterministic in (texture_seed, pose, velocity, seq): the sensor noise is seeded per
        frame from (texture_seed, seq). Rotation during the exposure is not blurred (at
        0.5 rad/s and 4 ms it smears the image corners by < 0.5 px).
        """
        if self.errors is not None:
            return self._render_field(x_m, y_m, yaw_rad, vbx_m_s, vby_m_s, seq, low_texture)
        blur_px = math.hypot(vbx_m_s, vby_m_s) * self.sim.exposure_s / self.m_per_px
        img = self._warp(x_m, y_m, yaw_rad, blur_px)
        if low_texture:
            sigma = self.sim.low_texture_blur_px
            f = img.astype(np.float32)
            if sigma > 0:
                f = cv2.GaussianBlur(f, (0, 0), sigma)
            mean = self.sim.mean_dn
            f = mean + self.sim.low_texture_contrast * (f - mean)
            img = np.clip(f + 0.5, 0, 255).astype(np.uint8)
        if blur_px > 0.5:  # below half a pixel the smear is invisible under interpolation
            # Ground points move in the image at (-vbx, +vby) / px per second.
            img = cv2.filter2D(img, -1, _line_kernel(-vbx_m_s, vby_m_s, blur_px))
        if self.sim.noise_dn > 0:
            img = cv2.add(img, self._noise(seq), dtype=cv2.CV_8U)
        return img

    def _render_field(
        self,
        x_m: float,
        y_m: float,
        yaw_rad: float,
        vbx_m_s: float,
        vby_m_s: float,
        seq: int,
        low_texture: bool,
    ) -> np.ndarray:
        """render() of the field camera (class docstring), in float until the last step."""
        e = self.errors
        assert e is not None
        sim = self.sim
        cm, sm = math.cos(e.mount_yaw_rad), math.sin(e.mount_yaw_rad)
        vcx, vcy = cm * vbx_m_s + sm * vby_m_s, -sm * vbx_m_s + cm * vby_m_s  # camera axes
        blur_px = math.hypot(vcx, vcy) * sim.exposure_s / self.m_per_px
        f = self._warp(x_m, y_m, yaw_rad + e.mount_yaw_rad, blur_px).astype(np.float32)
        contrast, dh = self.conditions(x_m, y_m) if self.conditions is not None else (1.0, 0.0)
        if low_texture:
            contrast *= sim.low_texture_contrast
            if sim.low_texture_blur_px > 0:
                f = cv2.GaussianBlur(f, (0, 0), sim.low_texture_blur_px)
        # In place, the same float32 operations as mean + contrast * (f - mean): a fresh
        # full-frame temporary per operation costs its page faults.
        f -= sim.mean_dn
        f *= contrast
        f += sim.mean_dn
        # Optics: the point spread and the defocus blur circle (diameter d, sd d / 4 for a
        # uniform disc), added as Gaussians.
        d = e.defocus_px_per_m * abs(dh)
        sigma = math.hypot(e.psf_sigma_px, d / 4.0)
        if sigma > 0.3:  # below that the interpolation already blurs as much
            f = cv2.GaussianBlur(f, (0, 0), sigma)
        if blur_px > 0.5:
            f = cv2.filter2D(f, -1, _line_kernel(-vcx, vcy, blur_px))
        lighting, noise = self._noise(seq)
        f *= lighting
        if noise is not None:
            f += noise
        f += 0.5
        return np.clip(f, 0, 255, out=f).astype(np.uint8)

    def _vignetting(self) -> np.ndarray:
        """Relative illumination, 1 at the centre, 1 - vignetting in the corners (r^2 law)."""
        if self._vignette is None:
            assert self.errors is not None
            v, u = np.mgrid[0 : self.height, 0 : self.width].astype(np.float32)
            r2 = (u - (self.width - 1) / 2) ** 2 + (v - (self.height - 1) / 2) ** 2
            self._vignette = 1.0 - np.float32(self.errors.vignetting) * r2 / r2.max()
        return self._vignette


def _line_kernel(du: float, dv: float, length_px: float) -> np.ndarray:
    """A normalised straight-line blur kernel of `length_px` along (du, dv), centred."""
    half = length_px / 2.0
    size = 2 * math.ceil(half) + 3
    k = np.zeros((size, size), np.float32)
    norm = math.hypot(du, dv)
    ux, uy = du / norm, dv / norm
    c = size // 2
    samples = max(2, math.ceil(4 * length_px))
    for t in np.linspace(-half, half, samples):
        x, y = c + t * ux, c + t * uy
        x0, y0 = math.floor(x), math.floor(y)
        fx, fy = x - x0, y - y0
        k[y0, x0] += (1 - fx) * (1 - fy)
        k[y0, x0 + 1] += fx * (1 - fy)
        k[y0 + 1, x0] += (1 - fx) * fy
        k[y0 + 1, x0 + 1] += fx * fy
    return k / k.sum()


# ----------------------------------------------------------------------------- lockstep sampling
FrameSink = Callable[[np.ndarray, float, int], object]


class CameraSim:
    """Samples the camera at its frame rate on the simulator's clock.

    Call step() after every plant step with the simulated time and the state; it renders each
    frame whose mid-exposure time fell in the elapsed interval (pose extrapolated linearly to
    that instant from the given state) and hands (image, timestamp_s, seq) to every sink.
    """

    def __init__(
        self,
        camera: Camera,
        sim: SimCamera,
        sinks: list[FrameSink] | None = None,
        errors: CameraErrors | None = None,
        conditions: Callable[[float, float], tuple[float, float]] | None = None,
    ) -> None:
        self.renderer = CameraRenderer(camera, sim, errors, conditions)
        self.period_s = 1.0 / camera.fps
        self.sinks: list[FrameSink] = list(sinks or [])
        self.seq = 0
        self.low_texture = False
        self._next_k = 0  # index of the next frame time k * period
        self._warming: threading.Thread | None = None

    def warm_up(self, x_m: float, y_m: float, yaw_rad: float) -> None:
        """Make the sand under this pose (the start's) in a thread, now: the first frame
        waits for it. Its tiles are noise draws and filters that release the GIL, so they
        overlap the rest of the simulator's and the bridge's start-up; made on the first
        SYNC, they would stall that SYNC, and made here inline, the start-up."""
        self._warming = threading.Thread(
            target=self.renderer.render_clean, args=(x_m, y_m, yaw_rad), name="camera-warm-up"
        )
        self._warming.start()

    def wait_warmed_up(self) -> None:
        """Until warm_up()'s sand is made (at once if none is being made)."""
        if self._warming is not None:
            self._warming.join()
            self._warming = None

    def close(self) -> None:
        """Stop the renderer's threads (the warm-up first: it queues tile prefetches)."""
        self.wait_warmed_up()
        self.renderer.close()

    def set_low_texture(self, active: bool) -> None:
        """The low-texture fault: the view turns to a smooth, nearly featureless crust."""
        self.low_texture = active

    def step(
        self,
        t_s: float,
        x_m: float,
        y_m: float,
        yaw_rad: float,
        vx_m_s: float = 0.0,
        vy_m_s: float = 0.0,
        yaw_rate_rad_s: float = 0.0,
    ) -> list[tuple[np.ndarray, float, int]]:
        """Frames due up to time t_s. Velocities (vx, vy) are in the slope frame.

        The pose arguments are render()'s, velocities in the slope frame here (step turns
        them into render's body frame per frame): alike signatures, two frames of reference."""
        out = []
        self.wait_warmed_up()
        while self._next_k * self.period_s <= t_s + 1e-12:  # 1e-12: float slack on exact ticks
            tf = self._next_k * self.period_s
            dt = tf - t_s
            yaw = yaw_rad + yaw_rate_rad_s * dt
            x, y = x_m + vx_m_s * dt, y_m + vy_m_s * dt
            c, s = math.cos(yaw), math.sin(yaw)
            vbx, vby = c * vx_m_s + s * vy_m_s, -s * vx_m_s + c * vy_m_s
            self.seq += 1
            img = self.renderer.render(x, y, yaw, vbx, vby, self.seq, self.low_texture)
            self.renderer.prefetch_noise(self.seq + 1)
            for sink in self.sinks:
                sink(img, tf, self.seq)
            out.append((img, tf, self.seq))
            self._next_k += 1
        return out


# ----------------------------------------------------------------------------- socket server
# docs/protocol.md, "Camera socket": 40-byte big-endian header, then width*height grey bytes.
MAGIC = b"RHCF"
VERSION = 1
FORMAT_GRAY8 = 1
_HEAD = struct.Struct(">4sBBHHHIQdI")  # header without its own CRC (36 bytes)


def encode_frame(image: np.ndarray, timestamp_s: float, seq: int) -> bytes:
    """One frame on the wire: header (with payload and header CRC-32) + pixels."""
    if image.dtype != np.uint8 or image.ndim != 2:
        raise ValueError(
            f"camera frame {seq}: must be a 2-D uint8 image (got {image.dtype} {image.shape})"
        )
    h, w = image.shape
    payload = np.ascontiguousarray(image).tobytes()
    head = _HEAD.pack(
        MAGIC, VERSION, FORMAT_GRAY8, w, h, 0, len(payload), seq, timestamp_s, zlib.crc32(payload)
    )
    return head + struct.pack(">I", zlib.crc32(head)) + payload


class _Client:
    """One connected bridge: a sender thread with a latest-frame slot (a slow reader skips
    frames instead of building a backlog of stale ones)."""

    def __init__(self, conn: socket.socket) -> None:
        self.conn = conn
        self.cond = threading.Condition()
        self.pending: bytes | None = None
        self.closed = False
        self.thread = threading.Thread(target=self._run, name="camera-client", daemon=True)
        self.thread.start()

    def offer(self, data: bytes) -> None:
        with self.cond:
            self.pending = data
            self.cond.notify()

    def close(self) -> None:
        with self.cond:
            self.closed = True
            self.cond.notify()
        with contextlib.suppress(OSError):
            self.conn.shutdown(socket.SHUT_RDWR)
        self.conn.close()

    def _run(self) -> None:
        while True:
            with self.cond:
                while self.pending is None and not self.closed:
                    self.cond.wait()
                if self.closed:
                    return
                data, self.pending = self.pending, None
            try:
                self.conn.sendall(data)
            except OSError:
                with self.cond:
                    self.closed = True
                return


class FrameServer:
    """Unix-socket frame server: every connected client receives each published frame."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self._sock: socket.socket | None = None
        self._clients: list[_Client] = []
        self._lock = threading.Lock()
        self._thread: threading.Thread | None = None
        self.frames_sent = 0

    def start(self) -> None:
        if self.path.exists() or self.path.is_symlink():
            if not stat.S_ISSOCK(self.path.lstat().st_mode):
                raise OSError(f"camera socket {self.path}: exists and is not a socket")
            self.path.unlink()  # a stale socket of an earlier run
        s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        s.bind(str(self.path))
        s.listen(4)
        self._sock = s
        self._thread = threading.Thread(target=self._accept, name="camera-accept", daemon=True)
        self._thread.start()

    @property
    def client_count(self) -> int:
        with self._lock:
            self._clients = [c for c in self._clients if not c.closed]
            return len(self._clients)

    def _accept(self) -> None:
        assert self._sock is not None
        while True:
            try:
                conn, _ = self._sock.accept()
            except OSError:
                return  # closed
            with self._lock:
                self._clients.append(_Client(conn))

    def publish(self, image: np.ndarray, timestamp_s: float, seq: int) -> None:
        """Send a frame to every client (a FrameSink for CameraSim)."""
        data = encode_frame(image, timestamp_s, seq)
        with self._lock:
            self._clients = [c for c in self._clients if not c.closed]
            clients = list(self._clients)
        for c in clients:
            c.offer(data)
        self.frames_sent += 1

    def close(self) -> None:
        if self._sock is not None:
            with contextlib.suppress(OSError):
                self._sock.shutdown(socket.SHUT_RDWR)
            self._sock.close()
            self._sock = None
        with self._lock:
            clients, self._clients = self._clients, []
        for c in clients:
            c.close()
        if self._thread is not None:
            self._thread.join(timeout=2)
        with contextlib.suppress(FileNotFoundError):
            os.unlink(self.path)
