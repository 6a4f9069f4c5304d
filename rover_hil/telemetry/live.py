"""The run, live, for Foxglove: `rover-hil drive --live [PORT]` and `bench --live [PORT]`.

The Foxglove SDK's WebSocket server (foxglove-sdk `start_server`, the Foxglove WebSocket
protocol, subprotocol foxglove.sdk.v1) on its own foxglove.Context, so that it sees the same
channels and bytes as the MCAP but through a path of its own:

    loops --put_nowait--> [live queue, bounded] --live thread--> SDK channels --> server
                                                                  --> [per-client outbox,
                                                                       bounded, in the SDK]

- The loops never wait for it: the recorder offers each message with a non-blocking put;
  a full live queue drops the message and counts it (`dropped`, summary.json
  telemetry.live). The file writer has its own queue: a stalled disk does not freeze the
  live view, a slow viewer does not slow the file.
- A slow viewer: the SDK keeps at most `client_backlog` messages per client and drops the
  oldest beyond that (the SDK does not count those drops: foxglove-sdk 0.30 has no
  counter, it logs "outbox for client ... full" at most once per 30 s, which reaches
  run.log). Measured in tests/test_live.py: a client that stops reading loses messages,
  the loops keep their rate and the run's file is complete.
- Messages logged once (the path, the faults) are sent again when a viewer subscribes to
  their topic, so a viewer that connects mid-run still sees the path.
- The server advertises the `time` capability and broadcasts the run's log time, so
  Foxglove's clock follows the run (in simulated time: the recorded start plus simulated
  time, docs/telemetry.md "Clocks").

Security: the stream is unauthenticated and unencrypted. It binds 127.0.0.1 unless the user
names another address (`--live-host`), and then says so (docs/safety.md, Security).
"""

from __future__ import annotations

import ipaddress
import logging
import queue
import threading
from typing import Any

import foxglove
from foxglove.websocket import Capability

from rover_hil.errors import UsageError
from rover_hil.telemetry import encoding, topics

_WAKE = ("wake",)  # queued by close(): the thread ends without waiting out its poll
_POLL_S = 0.05  # the thread's wait for an item, then it checks for close()

log = logging.getLogger(__name__)

LATCHED = (topics.PATH.name, topics.FAULTS.name)  # logged once: re-sent to new subscribers
TIME_EVERY_NS = 50_000_000  # broadcast the run's time at most every 50 ms of log time


def is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False  # a host name: whatever it resolves to, not promised to be local


class _Listener:
    """The SDK's ServerListener: counts viewers, asks for the latched messages again."""

    def __init__(self, live: LiveServer) -> None:
        self.live = live

    def on_subscribe(self, client: Any, channel: Any) -> None:
        self.live._subscribed(client.id, channel.topic)

    def on_unsubscribe(self, client: Any, channel: Any) -> None:
        return None


class LiveServer:
    """A Foxglove WebSocket server for one run on host:port (port 0: any free one); binds
    in the constructor (UsageError, one line, if the address is taken), serves until
    close(). The CLI's defaults (127.0.0.1:8765) are in rover_hil/commands/live_args.py."""

    def __init__(
        self,
        host: str,
        port: int,
        *,
        queue_size: int = 4000,
        client_backlog: int = 1024,
        name: str = "rover-hil",
    ) -> None:
        if not 0 <= port <= 65535:
            raise UsageError(f"--live {port}: a port is 0..65535 (0: any free one)")
        if queue_size < 1 or client_backlog < 1:
            raise ValueError("queue_size >= 1, client_backlog >= 1")
        self.client_backlog = client_backlog
        self._context = foxglove.Context()
        try:
            self._server = foxglove.start_server(
                name=name,
                host=host,
                port=port,
                context=self._context,
                capabilities=[Capability.Time],
                server_listener=_Listener(self),
                message_backlog_size=client_backlog,
            )
        except RuntimeError as e:  # the SDK's bind error, e.g. "Address already in use"
            why = str(e).split(": ", 1)[-1]
            if "in use" in why:
                why = "the port is in use (another rover-hil --live, or a Foxglove bridge?)"
            raise UsageError(f"--live {port}: cannot serve on {host}:{port}: {why}") from None
        self.host = host
        self.port = int(self._server.port)
        self._channels = encoding.Channels(self._context)
        self._q: queue.Queue[tuple[Any, ...]] = queue.Queue(maxsize=queue_size)
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._closed = False
        self.offered = 0
        self.dropped = 0
        self.sent = 0
        self.subscriptions = 0
        self._clients: set[int] = set()
        self._latched: dict[str, list[tuple[Any, ...]]] = {}
        self._last_time_ns = 0
        self.error: str | None = None
        self._thread = threading.Thread(target=self._run, name="telemetry-live", daemon=True)
        self._thread.start()

    @property
    def address(self) -> str:
        """What to open in Foxglove (Open connection -> Foxglove WebSocket)."""
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"ws://{host}:{self.port}"

    def offer(self, item: tuple[Any, ...]) -> None:
        """A recorder item ("msg" or "img"); never blocks: a full queue drops it, counted."""
        if self._closed:
            return
        try:
            self._q.put_nowait(item)
            accepted = True
        except queue.Full:
            accepted = False
        with self._lock:
            self.offered += 1
            self.dropped += not accepted

    def stats(self) -> dict[str, Any]:
        """summary.json telemetry.live."""
        with self._lock:
            return {
                "address": self.address,
                "clients": len(self._clients),
                "subscriptions": self.subscriptions,
                "offered": self.offered,
                "sent": self.sent,
                "dropped": self.dropped,
                "client_backlog": self.client_backlog,
                "error": self.error,
            }

    def close(self, timeout_s: float = 5.0) -> None:
        """Send what is queued, then stop the server; idempotent."""
        if self._closed:
            return
        self._closed = True
        self._stop.set()
        try:  # wakes the thread once it has sent what is queued (a full queue: its poll)
            self._q.put_nowait(_WAKE)
        except queue.Full:
            pass
        if self._thread is not threading.current_thread():
            self._thread.join(timeout_s)
        try:
            self._server.stop()
        except Exception as e:  # noqa: BLE001 - stopping must not hide the run's outcome
            log.warning("live server stop: %s", e)

    # ------------------------------------------------------------------ SDK threads
    def _subscribed(self, client_id: int, topic: str) -> None:
        with self._lock:
            self._clients.add(client_id)
            self.subscriptions += 1
        if topic in LATCHED:
            try:
                self._q.put_nowait(("resend", topic))
            except queue.Full:
                pass  # the next viewer's subscription asks again

    # ------------------------------------------------------------------ the live thread
    def _run(self) -> None:
        try:
            while True:
                try:
                    item = self._q.get(timeout=_POLL_S)
                except queue.Empty:
                    item = _WAKE
                if item is _WAKE:
                    if self._stop.is_set() and self._q.empty():
                        return
                    continue
                self._handle(item)
        except Exception as e:  # a bug or an SDK failure: the run goes on without live
            self.error = str(e) or type(e).__name__
            log.error("live stream stopped: %s", self.error)

    def _handle(self, item: tuple[Any, ...]) -> None:
        kind = item[0]
        if kind == "resend":
            for again in self._latched.get(item[1], []):
                self._send(again)
            return
        if kind not in ("msg", "img"):
            return
        if item[1] in LATCHED:
            self._latched.setdefault(item[1], []).append(item)
        self._send(item)
        with self._lock:
            self.sent += 1

    def _send(self, item: tuple[Any, ...]) -> None:
        if item[0] == "img":
            _, topic, schema_name, t_ns, frame, frame_id = item
            data = encoding.image(t_ns, frame.data(), frame_id)
        else:
            _, topic, schema_name, t_ns, data = item
        self._channels.log(topic, schema_name, t_ns, data)
        if t_ns >= self._last_time_ns + TIME_EVERY_NS:
            self._last_time_ns = t_ns
            self._server.broadcast_time(t_ns)
