"""`unixsock`: a python-can interface for a CAN bus between the processes of one machine,
over Unix datagram sockets, registered through python-can's `can.interface` entry point
(pyproject.toml). For two-process runs (firmware-sim and the bridge, `--bus unix`) where the
kernel has no vcan (this CI machine kind; docs/vcan.md): python-can's `udp_multicast` needs a
multicast route off the loopback interface, `socketcand` is a client only, and
python-can-remote's periodic sends are broken in its last release.

The channel is a directory. Every bus on it binds one datagram socket there; a frame sent is
one datagram to every other socket in the directory (the peers are listed again whenever
the directory changes, one stat() per send). Semantics as SocketCAN's, for what the project
uses: every other bus receives each frame, in send order per sender, with `is_rx` True and the
time of reception as its timestamp; with `receive_own_messages` the sender receives its own
copy (`is_rx` False) through its own socket, before any answer to it can arrive. Classic and
FD data frames; the remote, error, BRS and ESI flags are carried. No arbitration, no bitrate,
no bus-off.

A peer that does not read (its socket's queue full for longer than `send_timeout`) loses
the frame, as a CAN controller whose receive FIFO overflows does: logged once per peer. A
socket left by a process that died (connection refused) is removed by the next sender.
"""

from __future__ import annotations

import contextlib
import errno
import logging
import os
import select
import socket
import struct
import time
from pathlib import Path
from typing import Any

import can

log = logging.getLogger(__name__)

_HEADER = struct.Struct("<QIBB")  # sender, arbitration id, flags, dlc; then the data bytes
_EXT, _RTR, _ERR, _FD, _BRS, _ESI = 1, 2, 4, 8, 16, 32
_SUFFIX = ".can"
_UNIX_PATH_MAX = 107  # sun_path holds 108 bytes with its terminating NUL


class UnixSocketBus(can.BusABC):
    """One process's connection to the bus in directory `channel`."""

    def __init__(
        self,
        channel: str = "/tmp/rover-hil-can",
        receive_own_messages: bool = False,
        send_timeout: float = 0.2,
        **kwargs: Any,
    ) -> None:
        kwargs.pop("bitrate", None)  # no wire: nothing to set
        super().__init__(channel=channel, receive_own_messages=receive_own_messages, **kwargs)
        self.channel = channel
        self.directory = Path(channel)
        self.channel_info = f"unix datagram bus {channel}"
        self.receive_own_messages = receive_own_messages
        self._can_protocol = can.CanProtocol.CAN_FD
        self._token = int.from_bytes(os.urandom(8), "little")
        self._path = self.directory / f"{os.getpid()}-{self._token:016x}{_SUFFIX}"
        if len(os.fsencode(self._path)) > _UNIX_PATH_MAX:
            raise ValueError(f"channel {channel!r} is too long for a Unix socket path")
        self.directory.mkdir(parents=True, exist_ok=True)
        self._rx = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self._tx = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        try:
            self._rx.bind(str(self._path))
            self._rx.setblocking(False)
            self._tx.settimeout(send_timeout)
        except OSError:
            self._rx.close()
            self._tx.close()
            raise
        self._peers: list[str] = []
        self._listed_ns = -1  # the directory's mtime when _peers was listed
        self._overrun: set[str] = set()  # peers already reported as not reading
        self._open = True

    def fileno(self) -> int:
        return self._rx.fileno()

    # ------------------------------------------------------------------ receive
    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        if not self._open:
            raise can.CanOperationError("Cannot operate on a closed bus")
        try:
            datagram = self._rx.recv(_HEADER.size + 64)
        except BlockingIOError:
            if timeout is not None and timeout <= 0:
                return None, False
            ready, _, _ = select.select([self._rx], [], [], timeout)
            if not ready:
                return None, False
            try:
                datagram = self._rx.recv(_HEADER.size + 64)
            except BlockingIOError:  # another reader took it
                return None, False
        except OSError as e:
            if not self._open:
                raise can.CanOperationError("Cannot operate on a closed bus") from None
            raise can.CanOperationError(f"unix datagram bus {self.channel_info}: {e}") from e
        return self._decode(datagram), False

    def _decode(self, datagram: bytes) -> can.Message:
        sender, arb_id, flags, dlc = _HEADER.unpack_from(datagram)
        return can.Message(
            timestamp=time.time(),
            arbitration_id=arb_id,
            is_extended_id=bool(flags & _EXT),
            is_remote_frame=bool(flags & _RTR),
            is_error_frame=bool(flags & _ERR),
            is_fd=bool(flags & _FD),
            bitrate_switch=bool(flags & _BRS),
            error_state_indicator=bool(flags & _ESI),
            dlc=dlc,
            data=datagram[_HEADER.size :],
            channel=self.channel,
            is_rx=sender != self._token,
            check=False,
        )

    # ------------------------------------------------------------------ send
    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if not self._open:
            raise can.CanOperationError("Cannot operate on a closed bus")
        flags = (
            (_EXT if msg.is_extended_id else 0)
            | (_RTR if msg.is_remote_frame else 0)
            | (_ERR if msg.is_error_frame else 0)
            | (_FD if msg.is_fd else 0)
            | (_BRS if msg.bitrate_switch else 0)
            | (_ESI if msg.error_state_indicator else 0)
        )
        datagram = _HEADER.pack(self._token, msg.arbitration_id, flags, msg.dlc) + bytes(msg.data)
        if self.receive_own_messages:
            self._tx.sendto(datagram, str(self._path))
        for peer in self._current_peers():
            self._send_to(peer, datagram)

    def _current_peers(self) -> list[str]:
        try:
            mtime = os.stat(self.directory).st_mtime_ns
        except FileNotFoundError:
            return []
        if mtime != self._listed_ns:
            own = self._path.name
            with os.scandir(self.directory) as entries:
                self._peers = [
                    e.path for e in entries if e.name.endswith(_SUFFIX) and e.name != own
                ]
            self._listed_ns = mtime
        return self._peers

    def _send_to(self, peer: str, datagram: bytes) -> None:
        try:
            self._tx.sendto(datagram, peer)
        except TimeoutError:
            if peer not in self._overrun:
                self._overrun.add(peer)
                log.warning("unix datagram bus: %s does not read its frames: frames lost", peer)
        except OSError as e:
            if e.errno == errno.ECONNREFUSED:  # a socket its process left behind
                with contextlib.suppress(OSError):
                    os.unlink(peer)
            elif e.errno != errno.ENOENT:  # ENOENT: that peer has just closed
                raise can.CanOperationError(f"unix datagram bus: send to {peer}: {e}") from e
            self._listed_ns = -1

    def shutdown(self) -> None:
        if not self._open:
            return
        self._open = False
        super().shutdown()
        with contextlib.suppress(OSError):
            os.unlink(self._path)
        self._rx.close()
        self._tx.close()
