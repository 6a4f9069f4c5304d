"""rover-hil's pyserial URL handlers: importing this package adds it to pyserial's
`serial.protocol_handler_packages`, so `serial.serial_for_url("inprocess://NAME")` opens a
port of drivers/serial_urls/protocol_inprocess.py (pyserial looks a scheme X up as the
module `protocol_X` of each listed package)."""

from __future__ import annotations

import serial

if __name__ not in serial.protocol_handler_packages:
    serial.protocol_handler_packages.append(__name__)
