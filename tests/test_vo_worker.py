"""The bridge's VO worker: frames of the wrong size or type are counted and skipped, never
crash the worker; good frames around them still give motion (real OpenCV, rendered sand)."""

from __future__ import annotations

import asyncio

import numpy as np

from drivers.camera import InProcessCamera
from firmware_sim.camera import CameraRenderer
from rover_hil import config
from rover_hil.runtime.bridge import VOWorker


def test_bad_frames_are_counted_and_skipped() -> None:
    cfg = config.load()
    cam_cfg = cfg.sensors.camera
    render = CameraRenderer(cam_cfg, cfg.sim.camera)
    cam = InProcessCamera()
    cam.start()
    shape = (cam_cfg.height_px, cam_cfg.width_px)

    async def main() -> VOWorker:
        vo = VOWorker(cam, cam_cfg.mm_per_px, shape=shape)
        vo.start()
        x = 0.0
        for k in range(8):
            if k == 4:
                cam.push(np.zeros((shape[0] // 2, shape[1]), np.uint8), k / 30)  # wrong size
            else:
                cam.push(render.render_clean(x, 0.0, 0.0), k / 30)
                x += 0.0005
            await vo.caught_up(5.0)
        await vo.stop()
        return vo

    vo = asyncio.run(main())
    cam.close()
    assert vo.bad_frames == 1
    assert vo.bad_frame_reasons == {
        f"size {shape[1]}x{shape[0] // 2}, not {shape[1]}x{shape[0]}": 1
    }
    good = [e for _, _, e in vo.take() if e.ok]
    # 7 good frames: the chain restarts after the bad one, so 5 increments (3 + 2).
    assert len(good) == 5
    for e in good:
        assert abs(e.dx_m - 0.0005) < 2e-5 and abs(e.dy_m) < 2e-5


def test_check_names_type_and_channels() -> None:
    vo = VOWorker(None, 0.2, shape=(240, 320))
    assert vo._check(np.zeros((240, 320), np.float32)) == "pixel type float32, not uint8"
    assert vo._check(np.zeros((240, 320, 3), np.uint8)) == "3 dimensions, not a grey image"
    assert vo._check("frame") == "not an image (str)"
    assert vo._check(np.zeros((240, 320), np.uint8)) == ""
