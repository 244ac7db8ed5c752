"""Links, behind one small interface: ``open()``, ``read(timeout)``, ``close()`` (safe twice).

- ``SerialLink``: pyserial ``serial_for_url``, so a device path (/dev/ttyUSB0, /dev/pts/N),
  ``socket://host:port`` and ``loop://`` all work; ``read`` returns the bytes that arrived.
- ``ReplayLink``: a file of recorded wire bytes (the serial stream: COBS frames and 0x00
  delimiters); ``read`` returns the next chunk, ``at_eof`` says when it is used up.
- ``CanLink``: python-can (``interface`` = socketcan, slcan, virtual, ...). Classic-CAN
  messages are returned as ("can", arbitration_id, data); with ``fd`` one ISO-TP stack per node
  (firmware_protocol.isotp_link) returns whole frames as ("isotp", node, payload).

``read`` owns its timeout (seconds; it returns early when data arrive). A link that goes away
raises ``LinkLost``; a device or channel that does not exist at ``open`` raises ``PortNotFound``.
Decoding is not done here (receive.py).
"""

from __future__ import annotations

import errno
import logging
import os
import time
from abc import ABC, abstractmethod
from pathlib import Path
from typing import Any

from .errors import LinkLost, PortNotFound, TransportError

__all__ = ["Link", "SerialLink", "ReplayLink", "CanLink"]

READ_CHUNK = 1 << 16
log = logging.getLogger("edge_runtime")


class Link(ABC):
    """One source of sensor data."""

    name: str

    @abstractmethod
    def open(self) -> None:
        """Open the link (a no-op when open); PortNotFound / TransportError naming it when it cannot be."""

    @abstractmethod
    def read(self, timeout: float) -> Any:
        """What arrived within ``timeout`` s (empty when nothing did); LinkLost when the link went away."""

    @abstractmethod
    def close(self) -> None:
        """Close; safe to call twice and on a link that never opened."""

    def __enter__(self) -> Link:
        self.open()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _is_url(port: str) -> bool:
    return "://" in port


class SerialLink(Link):
    """A serial port or pyserial URL; ``write`` exists for loop:// tests and simulators."""

    def __init__(self, port: str, baud: int = 921600) -> None:
        if baud <= 0:
            raise ValueError(f"baud={baud} must be > 0")
        self.name = port
        self.port, self.baud = port, baud
        self._ser = None

    def open(self) -> None:
        import serial

        if self._ser is not None:
            return
        if not _is_url(self.port) and not os.path.exists(self.port):
            raise PortNotFound(f"serial port {self.port} does not exist")
        try:
            self._ser = serial.serial_for_url(self.port, baudrate=self.baud, timeout=0.1)
        except serial.SerialException as err:
            if isinstance(err.__context__, OSError) and err.__context__.errno == errno.ENOENT:
                raise PortNotFound(f"serial port {self.port} does not exist") from err
            raise TransportError(f"cannot open serial port {self.port}: {err}") from err

    def read(self, timeout: float) -> bytes:
        import serial

        if self._ser is None:
            raise TransportError(f"serial port {self.port} is not open")
        try:
            # wait up to `timeout` for the first byte, then take whatever else is there without
            # waiting (in_waiting is not a byte count on every URL handler: socket:// says 0 or 1)
            self._ser.timeout = timeout
            data = self._ser.read(1)
            if data:
                self._ser.timeout = 0
                data += self._ser.read(READ_CHUNK)
        except (serial.SerialException, OSError, TypeError) as err:
            # pyserial raises TypeError from a closed fd on some platforms when the device vanishes
            raise LinkLost(f"serial port {self.port}: {err}") from err
        return data

    def write(self, data: bytes) -> None:
        if self._ser is None:
            raise TransportError(f"serial port {self.port} is not open")
        self._ser.write(data)

    def close(self) -> None:
        ser, self._ser = self._ser, None
        if ser is not None:
            try:
                ser.close()
            except OSError:
                pass  # the device is already gone; nothing left to release


class ReplayLink(Link):
    """A file of recorded serial wire bytes, read in chunks."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.name = str(path)
        self._f = None
        self.at_eof = False

    def open(self) -> None:
        if self._f is not None:
            return
        if not self.path.is_file():
            raise PortNotFound(f"replay file {self.path} does not exist")
        self._f = open(self.path, "rb")  # noqa: SIM115 - closed by close()
        self.at_eof = False

    def read(self, timeout: float) -> bytes:
        if self._f is None:
            raise TransportError(f"replay file {self.path} is not open")
        data = self._f.read(READ_CHUNK)
        if not data:
            self.at_eof = True
            time.sleep(min(timeout, 0.01))
        return data

    def close(self) -> None:
        f, self._f = self._f, None
        if f is not None:
            f.close()


class _ErrorPause:
    """A python-can listener that handles the notifier thread's receive errors by pausing.

    Handled, the error does not end the notifier thread with a traceback on stderr (an
    adapter pulled out is not a crash); the notifier still records it (``exception``), which
    ``CanLink.read`` turns into LinkLost, and the pause keeps its retries from spinning.
    """

    def __call__(self, msg: object) -> None:
        """Messages go to the BufferedReader; nothing to do here."""

    def on_error(self, exc: Exception) -> None:
        time.sleep(0.05)


class CanLink(Link):
    """A python-can bus; classic messages and, with ``fd``, ISO-TP frames of ``nodes``."""

    def __init__(self, interface: str, channel: str, *, bitrate: int | None = None, fd: bool = False,
                 nodes: tuple[int, ...] = (0,)) -> None:
        self.interface, self.channel, self.bitrate, self.fd, self.nodes = interface, channel, bitrate, fd, nodes
        self.name = f"{interface}:{channel}"
        self._bus = self._notifier = self._reader = None
        self._stacks: list[tuple[int, Any]] = []

    def open(self) -> None:
        import can

        if self._bus is not None:
            return
        kwargs: dict[str, Any] = {"interface": self.interface, "channel": self.channel}
        if self.bitrate:
            kwargs["bitrate"] = self.bitrate
        if self.fd:
            kwargs["fd"] = True
        if self.interface == "slcan":
            port = self.channel.split("@")[0]
            if not _is_url(port) and not os.path.exists(port):
                raise PortNotFound(f"slcan serial port {port} does not exist")
        try:
            self._bus = can.Bus(**kwargs)
        except (can.CanInitializationError, OSError, ValueError) as err:
            if isinstance(err, OSError) or "No such device" in str(err):
                raise PortNotFound(f"CAN channel {self.name} does not exist: {err}") from err
            raise TransportError(f"cannot open CAN bus {self.name}: {err}") from err
        except can.CanError as err:
            raise TransportError(f"cannot open CAN bus {self.name}: {err}") from err
        self._reader = can.BufferedReader()
        self._notifier = can.Notifier(self._bus, [self._reader, _ErrorPause()], timeout=0.05)
        if self.fd:
            from firmware_protocol.isotp_link import make_isotp_stack

            for node in self.nodes:
                stack = make_isotp_stack(self._bus, self._notifier, node, "host")
                stack.start()
                self._stacks.append((node, stack))

    def read(self, timeout: float) -> list[tuple[str, int, bytes]]:
        if self._reader is None:
            raise TransportError(f"CAN bus {self.name} is not open")
        if self._notifier is not None and getattr(self._notifier, "exception", None) is not None:
            raise LinkLost(f"CAN bus {self.name}: {self._notifier.exception}")
        out: list[tuple[str, int, bytes]] = []
        deadline = time.monotonic() + timeout
        while True:
            msg = self._reader.get_message(timeout=0.0 if out else max(0.0, min(0.01, deadline - time.monotonic())))
            if msg is not None:
                # classic-CAN trains only: ISO-TP's FD frames reach the stacks through the notifier
                if not (msg.is_error_frame or msg.is_remote_frame or msg.is_extended_id or msg.is_fd):
                    out.append(("can", msg.arbitration_id, bytes(msg.data)))
                continue
            for node, stack in self._stacks:
                while (payload := stack.recv()) is not None:
                    out.append(("isotp", node, bytes(payload)))
            if out or time.monotonic() >= deadline:
                return out

    def close(self) -> None:
        """Release the bus; never raises for an adapter that has vanished (nothing left to release).

        A pulled USB-CAN adapter (slcan's serial port gone) makes ``shutdown`` fail while it
        sends the adapter its close command, before python-can closes the port; the port is
        then closed here, so a link that flaps does not leak a descriptor per reconnect.
        """
        import can

        stacks, self._stacks = self._stacks, []
        notifier, self._notifier = self._notifier, None
        bus, self._bus = self._bus, None
        self._reader = None
        try:
            for _, stack in stacks:
                stack.stop()
            if notifier is not None:
                notifier.stop()
        except (can.CanError, OSError) as err:
            log.info("CAN bus %s: stopping its receivers failed (%s); the adapter is gone", self.name, err)
        if bus is None:
            return
        try:
            bus.shutdown()
        except (can.CanError, OSError) as err:
            log.info("CAN bus %s: shutdown failed (%s); the adapter is gone", self.name, err)
            port = getattr(bus, "serialPortOrig", None)  # python-can's slcan (and other serial adapters)
            if port is not None:
                try:
                    port.close()
                except OSError:
                    pass  # its descriptor is already invalid
