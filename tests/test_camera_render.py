"""The simulated camera: sand texture, view geometry, noise, blur, low texture, frame timing."""

from __future__ import annotations

import dataclasses
import math

import cv2
import numpy as np
import pytest

from firmware_sim.camera import CameraRenderer, CameraSim, SandTexture
from rover_hil.config import load


@pytest.fixture(scope="module")
def cfg():  # type: ignore[no-untyped-def]
    return load()


@pytest.fixture(scope="module")
def renderer(cfg):  # type: ignore[no-untyped-def]
    return CameraRenderer(cfg.sensors.camera, cfg.sim.camera)


def _ncc(a: np.ndarray, b: np.ndarray) -> float:
    a = a.astype(np.float64) - a.mean()
    b = b.astype(np.float64) - b.mean()
    return float((a * b).sum() / math.sqrt((a * a).sum() * (b * b).sum()))


def test_same_seed_same_sand_other_seed_other_sand(cfg) -> None:  # type: ignore[no-untyped-def]
    cam = cfg.sensors.camera
    r1 = CameraRenderer(cam, cfg.sim.camera)
    r2 = CameraRenderer(cam, cfg.sim.camera)
    pose = (0.37, -1.2, 0.4)
    a, b = r1.render(*pose, seq=3), r2.render(*pose, seq=3)
    assert a.shape == (cam.height_px, cam.width_px) and a.dtype == np.uint8
    assert np.array_equal(a, b)
    other = dataclasses.replace(cfg.sim.camera, texture_seed=cfg.sim.camera.texture_seed + 1)
    c = CameraRenderer(cam, other).render(*pose, seq=3)
    assert abs(_ncc(a, c)) < 0.1


def test_texture_statistics_and_no_seams(cfg) -> None:  # type: ignore[no-untyped-def]
    sim = cfg.sim.camera
    tex = SandTexture(sim)
    T = sim.tile_px
    reg = tex.region(-T // 2, -T // 2, T, T).astype(np.float64)  # spans four tiles
    assert reg.mean() == pytest.approx(sim.mean_dn, abs=0.1 * sim.contrast_dn)
    assert reg.std() == pytest.approx(sim.contrast_dn, rel=0.15)
    # A seam would show as a jump between the two columns (rows) either side of a tile edge.
    dcol = np.abs(np.diff(reg, axis=1)).mean(axis=0)
    drow = np.abs(np.diff(reg, axis=0)).mean(axis=1)
    edge = T // 2 - 1  # difference between column T/2-1 and T/2 = tile index -1 | 0
    assert dcol[edge] < 1.3 * np.median(dcol)
    assert drow[edge] < 1.3 * np.median(drow)
    # Random access agrees with the assembled region (tiles are a pure function of index).
    assert np.array_equal(tex.tile_image(-1, -1)[T // 2 :, T // 2 :], reg[: T // 2, : T // 2])


def test_tile_is_the_filtered_centre_of_its_nine_noise_tiles(cfg) -> None:  # type: ignore[no-untyped-def]
    """A tile is its own noise and its neighbours' within the filters' reach, filtered with
    reflection at that region's edge: bit for bit the centre of the 3x3 noise block filtered
    as a view (how tiles were made before only the region was copied), also for a grain wider
    than a small tile's half."""
    for sim in (
        cfg.sim.camera,
        dataclasses.replace(cfg.sim.camera, tile_px=64, coarse_sigma_px=21.0, texture_seed=4),
    ):
        tex = SandTexture(sim)
        T, P = tex.tile, tex.pad
        for ix, iy in ((0, 0), (-3, 2), (5, -1)):
            block = np.block(
                [[tex._noise_tile(ix + i, iy + j) for i in (-1, 0, 1)] for j in (-1, 0, 1)]
            )
            view = block[T - P : 2 * T + P, T - P : 2 * T + P]
            acc = np.zeros_like(view)
            for k, w in tex._kernels:
                acc += w * cv2.sepFilter2D(view, cv2.CV_32F, k, k, borderType=cv2.BORDER_REFLECT)
            core = acc[P : P + T, P : P + T] * tex._scale + sim.mean_dn
            expected = np.clip(core + 0.5, 0, 255).astype(np.uint8)
            assert np.array_equal(tex.tile_image(ix, iy), expected)


def test_run_of_two_metres_never_repeats(renderer, cfg) -> None:  # type: ignore[no-untyped-def]
    """Views along a 2 m straight run, incl. shifts of whole tiles, are mutually uncorrelated."""
    px = cfg.sensors.camera.mm_per_px * 1e-3
    tile_m = cfg.sim.camera.tile_px * px
    xs = [k * tile_m for k in range(int(2.0 / tile_m) + 1)] + [
        0.5 * tile_m + 0.37 * k for k in range(5)
    ]
    views = [renderer.render_clean(x, 0.0, 0.0) for x in xs]
    worst = max(abs(_ncc(views[i], views[j])) for i in range(len(xs)) for j in range(i))
    assert worst < 0.1, worst
    # and a view at 1 m does not reappear anywhere in a strip around the start
    strip = renderer.texture.region(-1500, -400, 3000, 800)
    patch = renderer.render_clean(1.0, 0.0, 0.0)
    best = cv2.matchTemplate(strip, patch, cv2.TM_CCOEFF_NORMED).max()
    assert best < 0.2, best


def test_view_geometry(renderer, cfg) -> None:  # type: ignore[no-untyped-def]
    """Image columns = body +x, rows = body -y, image centre = body origin, CCW yaw."""
    px = cfg.sensors.camera.mm_per_px * 1e-3
    a = renderer.render_clean(0.0, 0.0, math.pi / 2)
    # Heading +90 deg: body +x is slope +y. Move forward 10 px: content moves 10 columns left.
    b = renderer.render_clean(0.0, 10 * px, math.pi / 2)
    assert np.array_equal(b[:, :-10], a[:, 10:])
    # Move to the rover's left (slope -x at this heading) by 6 px: content moves 6 rows down.
    c = renderer.render_clean(-6 * px, 0.0, math.pi / 2)
    assert np.array_equal(c[6:, :], a[:-6, :])
    # The texture is a map seen from above: at yaw 0 the view is the texture itself.
    w, h = cfg.sensors.camera.width_px, cfg.sensors.camera.height_px
    x0, y0 = ((w - 1) / 2) * px, -((h - 1) / 2) * px  # centre of texture pixels [0,w) x [0,h)
    assert np.array_equal(renderer.render_clean(x0, y0, 0.0), renderer.texture.region(0, 0, w, h))


def test_noise_is_seeded_per_frame(renderer, cfg) -> None:  # type: ignore[no-untyped-def]
    clean = renderer.render_clean(0.1, 0.1, 0.0).astype(np.float64)
    n1 = renderer.render(0.1, 0.1, 0.0, seq=1).astype(np.float64) - clean
    n1b = renderer.render(0.1, 0.1, 0.0, seq=1).astype(np.float64) - clean
    n2 = renderer.render(0.1, 0.1, 0.0, seq=2).astype(np.float64) - clean
    assert np.array_equal(n1, n1b)
    assert n1.std() == pytest.approx(cfg.sim.camera.noise_dn, rel=0.15)
    assert abs(_ncc(n1, n2)) < 0.05


def test_motion_blur_along_motion(renderer, cfg) -> None:  # type: ignore[no-untyped-def]
    sim = cfg.sim.camera
    px = cfg.sensors.camera.mm_per_px * 1e-3
    v = 6 * px / sim.exposure_s  # 6 px smear
    still = renderer.render(0.0, 0.0, 0.0, seq=5).astype(np.float64)
    fwd = renderer.render(0.0, 0.0, 0.0, vbx_m_s=v, seq=5).astype(np.float64)
    side = renderer.render(0.0, 0.0, 0.0, vby_m_s=v, seq=5).astype(np.float64)

    def grad(img: np.ndarray, axis: int) -> float:
        return float(np.abs(np.diff(img, axis=axis)).mean())

    # Forward motion smears along image rows: differences between neighbouring columns drop
    # much more than between neighbouring rows; sideways motion the other way round.
    fx, fy = grad(fwd, 1) / grad(still, 1), grad(fwd, 0) / grad(still, 0)
    sx, sy = grad(side, 1) / grad(still, 1), grad(side, 0) / grad(still, 0)
    assert fx < 0.75 * fy, (fx, fy)
    assert sy < 0.75 * sx, (sx, sy)
    slow = renderer.render(0.0, 0.0, 0.0, vbx_m_s=0.1 * px / sim.exposure_s, seq=5)
    assert np.array_equal(slow, still.astype(np.uint8))  # sub-half-pixel smear: none


def test_low_texture_patch(renderer, cfg) -> None:  # type: ignore[no-untyped-def]
    normal = renderer.render(0.2, 0.0, 0.0, seq=9)
    low = renderer.render(0.2, 0.0, 0.0, seq=9, low_texture=True)
    assert normal.std() > 30
    assert low.std() < 2 * cfg.sim.camera.noise_dn + 1
    assert abs(float(low.mean()) - cfg.sim.camera.mean_dn) < 3


def test_camera_sim_frame_times_and_sinks(cfg) -> None:  # type: ignore[no-untyped-def]
    got: list[tuple[float, int]] = []
    cam = CameraSim(
        cfg.sensors.camera, cfg.sim.camera, sinks=[lambda img, t, s: got.append((t, s))]
    )
    step = cfg.sim.plant.step_s
    t, x = 0.0, 0.0
    v = 0.02
    frames = []
    for _ in range(int(round(1.0 / step)) + 1):
        frames += cam.step(t, x, 0.0, 0.0, vx_m_s=v)
        t += step
        x += v * step
    fps = cfg.sensors.camera.fps
    assert [s for _, s in got] == list(range(1, int(fps) + 2))
    assert [ts for ts, _ in got] == pytest.approx([k / fps for k in range(int(fps) + 1)])
    # Each frame shows the pose at its own timestamp, not at the plant step that rendered it.
    img, ts, seq = frames[7]
    ref = cam.renderer.render(v * ts, 0.0, 0.0, v, 0.0, seq)
    assert np.array_equal(img, ref)
    cam.set_low_texture(True)
    img2, _, _ = cam.step(t + 0.05, x, 0.0, 0.0)[0]
    assert img2.std() < 2 * cfg.sim.camera.noise_dn + 1


def test_camera_sim_warm_up_in_a_thread_gives_the_same_frames(cfg) -> None:  # type: ignore[no-untyped-def]
    """The start's sand made in a thread (SimRig's start-up) changes no frame: the first
    step waits for it, and a camera closed while it runs closes cleanly."""
    args = (cfg.sensors.camera, cfg.sim.camera)
    plain, warmed = CameraSim(*args), CameraSim(*args)
    warmed.warm_up(0.01, -0.02, 0.3)
    assert warmed._warming is not None
    for i in range(1, 40):
        t = i * 0.02
        a = plain.step(t, 0.05 * t, 0.0, 0.3, 0.05)
        b = warmed.step(t, 0.05 * t, 0.0, 0.3, 0.05)
        assert warmed._warming is None  # joined by the first step
        assert [(ts, s) for _, ts, s in a] == [(ts, s) for _, ts, s in b]
        assert all(np.array_equal(x[0], y[0]) for x, y in zip(a, b, strict=True))
    plain.close()
    warmed.close()
    early = CameraSim(*args)
    early.warm_up(0.0, 0.0, 0.0)
    early.close()  # waits for the warm-up, then stops the threads it started
    assert early._warming is None


def test_tiles_are_made_ahead_only_towards_where_the_view_moves(cfg) -> None:  # type: ignore[no-untyped-def]
    """The view's first steps along +x have the tiles beyond the mosaic's +x side made in the
    background, and none beyond the sides it does not move to; the rebuild at that side then
    finds every tile it needs made. The frames do not depend on it (the ideal reference)."""
    r = CameraRenderer(cfg.sensors.camera, cfg.sim.camera)
    tex, px = r.texture, r.m_per_px

    def settled() -> set[tuple[int, int]]:
        if tex._pool is not None:
            tex._pool.submit(lambda: None).result()  # one worker, in order: all before are made
        return set(tex._tiles)

    r.render_clean(0.0, 0.0, 0.0)
    T = tex.tile
    (oc, orow), (mh, mw) = r._origin, r._mosaic.shape
    inside = {
        (ix, iy)
        for ix in range(oc // T, (oc + mw) // T)
        for iy in range(orow // T, (orow + mh) // T)
    }
    assert settled() == inside  # nothing ahead before the view moves
    r.render_clean(10 * px, 0.0, 0.0)
    assert settled() == inside  # not yet: 10 px
    r.render_clean(20 * px, 0.0, 0.0)
    ahead = settled() - inside
    assert ahead and {ix for ix, _ in ahead} == {(oc + mw) // T}  # the +x side only
    # On to the +x edge and past it: the rebuild's tiles are all made already.
    edge_col = oc + mw - 1 - r._reach
    r.render_clean((edge_col + 1) * px, 0.0, 0.0)
    (oc2, orow2), (mh2, mw2) = r._origin, r._mosaic.shape
    assert (oc2, orow2, mh2, mw2) != (oc, orow, mh, mw)  # rebuilt
    needed = {
        (ix, iy)
        for ix in range(oc2 // T, (oc2 + mw2) // T)
        for iy in range(orow2 // T, (orow2 + mh2) // T)
    }
    assert needed <= inside | ahead
    r.close()
