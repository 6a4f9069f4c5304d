"""The simulated camera's renderer in a process of its own (docs/simulator.md, "The camera's
render process").

In one process the render, its sensor-noise thread and its sand-tile thread share the GIL
with the CAN cycle, the plant and the bridge; here they run on the other core beside them.
The parent sends each frame's pose (and the field's conditions at it) as soon as the plant
knows it and picks the frame up later in the same SYNC; the child renders with the same
`CameraRenderer` code in the same order, so the frames are the same bytes.

Wire: a SOCK_SEQPACKET socket pair (one message per request or answer) and a memfd of
`SLOTS` frames that the child writes each image into (frame seq into slot seq % SLOTS).
The child ends when its socket reaches end of file: when the parent closes it, exits or is
killed (the kernel closes a dead process's descriptors), so it is never left behind. It
ignores SIGINT: a Ctrl-C on the terminal reaches the whole process group, and the parent's
own shut-down closes the socket.
"""

from __future__ import annotations

import contextlib
import dataclasses
import mmap
import os
import pickle
import signal
import socket
import struct
import subprocess
import sys
import weakref
from collections import deque
from pathlib import Path
from types import SimpleNamespace
from typing import Any

# numpy and OpenCV are imported in functions: the child ignores SIGINT before it loads them.

SLOTS = 4  # frames in flight at most: one or two per SYNC at 30 frames/s and 50 Hz
_FRAME = struct.Struct("<cq5d?2d")  # b"F", seq, x, y, yaw, vbx, vby, low_texture, contrast, dh
_DONE = struct.Struct("<cq")  # b"D", seq: the image is in its slot
_MAX_MSG = 1 << 16


class RendererProcess:
    """A child process rendering frames for CameraSim (the parent side).

    Spawned at once (its imports overlap the rest of the simulator's construction); then
    `configure()` hands it the camera, `ready()` waits for its first sand, and frames are
    `submit()`ed and taken back in order with `take()`."""

    def __init__(self) -> None:
        parent, child = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
        self._sock = parent
        self._mem: mmap.mmap | None = None
        self._memfd = -1
        self._pending: deque[int] = deque()
        self._shape = (0, 0)
        self._ready = False
        env = dict(os.environ)
        # The child imports this package from where the parent did (a checkout or a venv).
        root = str(Path(__file__).resolve().parent.parent)
        env["PYTHONPATH"] = os.pathsep.join(p for p in (root, env.get("PYTHONPATH")) if p)
        try:
            self._proc = subprocess.Popen(
                [sys.executable, "-m", "firmware_sim.camera_worker", str(child.fileno())],
                pass_fds=(child.fileno(),),
                env=env,
                stdin=subprocess.DEVNULL,
            )
        finally:
            child.close()
        self._finalizer = weakref.finalize(self, _shut_down, parent, self._proc)

    @property
    def pid(self) -> int:
        return self._proc.pid

    def configure(
        self,
        camera: Any,
        sim: Any,
        errors: Any = None,
        start_pose: tuple[float, float, float] | None = None,
    ) -> None:
        """The camera to render (CameraRenderer's arguments; the field's conditions come
        with each frame) and the pose whose sand the child makes first."""
        w, h = camera.width_px, camera.height_px
        self._shape = (h, w)
        self._memfd = os.memfd_create("rover-hil-camera-frames", os.MFD_CLOEXEC)
        os.ftruncate(self._memfd, SLOTS * w * h)
        self._mem = mmap.mmap(self._memfd, SLOTS * w * h)
        import numpy as np

        self._slots = np.frombuffer(self._mem, np.uint8).reshape(SLOTS, h, w)
        # Plain dicts: unpickling the config's dataclasses would import their modules (the
        # config's and the field's, about 0.2 s) into the child only for attribute access.
        parts = [None if p is None else dataclasses.asdict(p) for p in (camera, sim, errors)]
        msg = pickle.dumps((*parts, start_pose, SLOTS))
        with contextlib.suppress(OSError):  # a child that failed to start: ready() says why
            socket.send_fds(self._sock, [b"C" + msg], [self._memfd])

    def ready(self) -> None:
        """Wait until the child has made the start pose's sand (it reports any error)."""
        if not self._ready:
            self._expect(b"R")
            self._ready = True

    def submit(
        self,
        seq: int,
        pose: tuple[float, float, float, float, float],
        low_texture: bool,
        conditions: tuple[float, float],
    ) -> None:
        """Render frame `seq` at (x, y, yaw, vbx, vby); `conditions` as CameraRenderer's."""
        if len(self._pending) >= SLOTS:
            raise RuntimeError(f"camera renderer: more than {SLOTS} frames in flight")
        self._sock.send(_FRAME.pack(b"F", seq, *pose, low_texture, *conditions))
        self._pending.append(seq)

    def take(self) -> Any:
        """The oldest submitted frame's image (a copy: its slot is reused)."""
        self.ready()  # the first frame waits for the start's sand, if not yet made
        seq = self._pending.popleft()
        data = self._expect(b"D")
        got = _DONE.unpack(data)[1]
        if got != seq:
            raise RuntimeError(f"camera renderer: frame {got} answered, {seq} expected")
        return self._slots[seq % SLOTS].copy()

    def _expect(self, kind: bytes) -> bytes:
        data = self._sock.recv(_MAX_MSG)
        if not data:
            code = self._proc.poll()
            raise RuntimeError(f"camera renderer process ended (exit code {code})")
        if data[:1] == b"E":
            raise RuntimeError("camera renderer process failed:\n" + data[1:].decode())
        if data[:1] != kind:
            raise RuntimeError(f"camera renderer: {data[:1]!r} answered, {kind!r} expected")
        return data

    def close(self) -> None:
        """End the child (socket closed: it exits) and wait for it; then the shared frames."""
        self._finalizer()
        if self._mem is not None:
            self._slots = None  # type: ignore[assignment]
            with contextlib.suppress(BufferError):
                self._mem.close()
            self._mem = None
        if self._memfd >= 0:
            os.close(self._memfd)
            self._memfd = -1


def _shut_down(sock: socket.socket, proc: subprocess.Popen) -> None:
    sock.close()
    try:
        proc.wait(timeout=5)
    except subprocess.TimeoutExpired:  # stuck in a render: it cannot see the end of file
        proc.kill()
        proc.wait()


# ----------------------------------------------------------------------------- the child
def serve(sock: socket.socket) -> None:
    """The child's loop: configuration, then frames until the socket's end of file."""
    renderer = None
    try:
        # Imported while the parent builds the rest of the simulator, before its camera.
        import numpy as np

        from firmware_sim.camera import CameraRenderer

        msg, fds, _flags, _addr = socket.recv_fds(sock, _MAX_MSG, 1)
        if not msg:
            return
        *parts, start_pose, slots = pickle.loads(msg[1:])
        camera, sim, errors = (None if d is None else SimpleNamespace(**d) for d in parts)
        w, h = camera.width_px, camera.height_px
        mem = mmap.mmap(fds[0], slots * w * h)
        os.close(fds[0])
        out = np.frombuffer(mem, np.uint8).reshape(slots, h, w)
        cond = [(1.0, 0.0)]
        renderer = CameraRenderer(camera, sim, errors, lambda _x, _y: cond[0])
        if start_pose is not None:
            renderer.render_clean(*start_pose)
        sock.send(b"R")
        while True:
            data = sock.recv(_MAX_MSG)
            if not data:
                return
            _k, seq, x, y, yaw, vbx, vby, low, contrast, dh = _FRAME.unpack(data)
            cond[0] = (contrast, dh)
            out[seq % slots] = renderer.render(x, y, yaw, vbx, vby, seq, low)
            sock.send(_DONE.pack(b"D", seq))
            # As CameraSim does in one process: the next frame's noise, drawn ahead.
            renderer.prefetch_noise(seq + 1)
    except Exception:
        import traceback

        with contextlib.suppress(OSError):
            sock.send(b"E" + traceback.format_exc()[-(_MAX_MSG - 1) :].encode())
    finally:
        if renderer is not None:
            renderer.close()


def main() -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent's shut-down ends this process
    serve(socket.socket(fileno=int(sys.argv[1])))


if __name__ == "__main__":
    main()
