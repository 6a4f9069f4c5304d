"""`localbus`: a python-can interface for a CAN bus between the processes of one machine,
registered through python-can's `can.interface` entry point (pyproject.toml). For
two-process runs (firmware-sim and the bridge, `--bus local`) where the kernel has no vcan
(this CI machine kind; docs/vcan.md): python-can's `udp_multicast` needs a multicast route
off the loopback interface, `socketcand` is a client only, and python-can-remote's periodic
sends are broken in its last release.

The channel is a directory. Every bus on it binds a UDP socket on 127.0.0.1 and announces
its port there in an empty file `PID-PORT.can`; a frame sent is one datagram to every other
announced port (the peers are listed again whenever the directory changes: one stat() per
send; a file whose process is gone is removed by the next bus that lists it). Semantics as
SocketCAN's, for what the project uses: every other bus receives each frame, in send order
per sender, with `is_rx` True and the time of reception as its timestamp; with
`receive_own_messages` the sender receives its own copy (`is_rx` False) through its own
socket, before any answer to it can arrive. Classic and FD data frames; the remote, error,
BRS and ESI flags are carried. No arbitration, no bitrate, no bus-off.

Like a SocketCAN socket, each bus has its own receive queue (the socket's buffer at Linux's
default size, net.core.rmem_default, as SocketCAN's: a few hundred frames): a sender never waits for a receiver, and a bus that does not read
loses what overflows its queue, nobody else's frames. Why not Unix datagram sockets: there a
full receiver (10 datagrams by default, net.unix.max_dgram_qlen) blocks its senders, so one
bus opened and left unread stalls every sender on the channel.
"""

from __future__ import annotations

import contextlib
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
_HOST = "127.0.0.1"


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's process: alive
        return True
    return True


class LocalBus(can.BusABC):
    """One process's connection to the bus announced in directory `channel`."""

    def __init__(
        self, channel: str = "/tmp/rover-hil-can", receive_own_messages: bool = False, **kwargs: Any
    ) -> None:
        kwargs.pop("bitrate", None)  # no wire: nothing to set
        super().__init__(channel=channel, receive_own_messages=receive_own_messages, **kwargs)
        self.channel = channel
        self.directory = Path(channel)
        self.channel_info = f"local bus {channel}"
        self.receive_own_messages = receive_own_messages
        self._can_protocol = can.CanProtocol.CAN_FD
        self._token = int.from_bytes(os.urandom(8), "little")
        self.directory.mkdir(parents=True, exist_ok=True)
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self._sock.bind((_HOST, 0))
            self._sock.setblocking(False)
            self._addr = self._sock.getsockname()
            self._entry = self.directory / f"{os.getpid()}-{self._addr[1]}{_SUFFIX}"
            self._entry.touch()  # announced only once it can receive
        except OSError:
            self._sock.close()
            raise
        self._peers: list[tuple[str, int]] = []
        self._listed_ns = -1  # the directory's mtime when _peers was listed
        self._open = True

    def fileno(self) -> int:
        return self._sock.fileno()

    # ------------------------------------------------------------------ receive
    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        if not self._open:
            raise can.CanOperationError("Cannot operate on a closed bus")
        try:
            datagram = self._sock.recv(_HEADER.size + 64)
        except BlockingIOError:
            if timeout is not None and timeout <= 0:
                return None, False
            ready, _, _ = select.select([self._sock], [], [], timeout)
            if not ready:
                return None, False
            try:
                datagram = self._sock.recv(_HEADER.size + 64)
            except BlockingIOError:  # another reader took it
                return None, False
        except OSError as e:
            if not self._open:
                raise can.CanOperationError("Cannot operate on a closed bus") from None
            raise can.CanOperationError(f"{self.channel_info}: {e}") from e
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
        sendto = self._sock.sendto
        try:
            if self.receive_own_messages:
                sendto(datagram, self._addr)
            for peer in self._current_peers():
                sendto(datagram, peer)
        except BlockingIOError:  # this socket's send buffer is full: the frame is not sent
            raise can.CanOperationError(f"{self.channel_info}: transmit buffer full") from None

    def _current_peers(self) -> list[tuple[str, int]]:
        try:
            mtime = os.stat(self.directory).st_mtime_ns
        except FileNotFoundError:
            return []
        if mtime != self._listed_ns:
            self._listed_ns = mtime
            peers = []
            with os.scandir(self.directory) as entries:
                for e in entries:
                    pid, sep, rest = e.name.partition("-")
                    if not (sep and rest.endswith(_SUFFIX) and pid.isdigit()):
                        continue
                    port = rest[: -len(_SUFFIX)]
                    if not port.isdigit() or e.path == str(self._entry):
                        continue
                    if not _alive(int(pid)):  # left by a process that died
                        with contextlib.suppress(OSError):
                            os.unlink(e.path)
                        continue
                    peers.append((_HOST, int(port)))
            self._peers = peers
        return self._peers

    def shutdown(self) -> None:
        if not self._open:
            return
        self._open = False
        super().shutdown()
        with contextlib.suppress(OSError):
            os.unlink(self._entry)
        self._sock.close()
