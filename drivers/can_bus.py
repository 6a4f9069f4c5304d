"""Open a python-can bus from a bus profile (config/bus/NAME.yaml), any python-can interface."""

from __future__ import annotations

import can

from rover_hil.config import BusConfig

# Interfaces whose bitrate is set outside the process (ip link for SocketCAN): passing one
# to python-can would be ignored or rejected, so it is left out.
_NO_BITRATE = frozenset({"socketcan", "virtual"})


class BusOpenError(Exception):
    """The bus of a profile cannot be opened; the message is one line naming the profile."""


def open_bus(bus_cfg: BusConfig, **extra: object) -> can.BusABC:
    """A python-can bus for `bus_cfg`; `extra` goes to can.Bus (e.g. receive_own_messages)."""
    kwargs: dict[str, object] = {"interface": bus_cfg.interface, "channel": bus_cfg.channel}
    if bus_cfg.interface not in _NO_BITRATE:
        kwargs["bitrate"] = bus_cfg.bitrate
    kwargs.update(extra)
    try:
        return can.Bus(**kwargs)  # type: ignore[arg-type]
    except (can.CanError, OSError, ImportError, ValueError) as e:
        detail = str(e).splitlines()[0] if str(e) else type(e).__name__
        raise BusOpenError(
            f"bus profile {bus_cfg.name!r}: cannot open {bus_cfg.interface} channel "
            f"{bus_cfg.channel!r}: {detail}"
        ) from None
