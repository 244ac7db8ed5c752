"""Link output -> received frames: the serial stream decoder and the CAN assemblers.

Pure over their input (bytes or CAN messages in, ``Received`` items out), never raising for
anything that arrives: bad bytes come out as ``firmware_protocol.DecodeError`` values.
"""

from __future__ import annotations

import time

from firmware_protocol import ClassicCanAssembler, DecodeError, StreamDecoder, decode_frame

from .protocol import Received

__all__ = ["StreamReceiver", "CanReceiver"]


class StreamReceiver:
    """COBS-framed serial bytes of one node (``node``) -> Received items."""

    def __init__(self, node: int = 0) -> None:
        self.node = node
        self.decoder = StreamDecoder()

    def feed(self, data: bytes) -> list[Received]:
        if not data:
            return []
        t = time.monotonic()
        # a version-2 frame names its node (serial multi-drop); version 1 and errors: the link's node
        return [Received(getattr(item, "node", self.node) or self.node, item, t) for item in self.decoder.feed(data)]

    def reset(self) -> None:
        """Forget a partial frame (after a reconnect)."""
        self.decoder.reset()


class CanReceiver:
    """Classic-CAN messages and ISO-TP payloads (CanLink.read's output) -> Received items."""

    def __init__(self) -> None:
        self.assembler = ClassicCanAssembler()

    def feed(self, msgs: list[tuple[str, int, bytes]]) -> list[Received]:
        out: list[Received] = []
        t = time.monotonic()
        for kind, key, data in msgs:
            if kind == "isotp":
                try:
                    out.append(Received(key, decode_frame(data), t))
                except DecodeError as err:
                    out.append(Received(key, err, t))
                continue
            for item in self.assembler.feed(key, data):
                if isinstance(item, DecodeError):
                    out.append(Received(-1, item, t))
                else:
                    out.append(Received(item.node_id, item.frame, t))
        return out

    def reset(self) -> None:
        self.assembler = ClassicCanAssembler()
