"""The receive loop: a reader thread fills a bounded queue, the main thread diagnoses.

Reader thread: ``link.read`` -> receiver -> items into a queue of ``queue_size``; when the
queue is full the **oldest** item is dropped and counted, so the runtime stays with the sensor
instead of falling behind it. A replay read as fast as possible (not ``realtime``) is not a
live sensor: it has no reader thread; the main thread reads, decodes and diagnoses it chunk by
chunk (nothing dropped; two busy threads would only take the GIL from each other). On ``LinkLost`` it closes
the link, waits with exponential backoff (0.1 s doubling to 5 s), reopens it and counts a
reconnect; the filters are kept. A replay can be paced to the frames' sensor time (``realtime``).

Main thread: ``pipeline.handle`` per item, each record to the sink (and a live line on
stderr). It stops on ``stop()`` (the CLI's SIGINT/SIGTERM handler), at the end of a replay,
after ``max_frames`` frames, or after ``idle_exit_s`` without data; then writes the summary.
"""

from __future__ import annotations

import logging
import queue
import sys
import threading
import time
from collections import deque
from collections.abc import Callable
from typing import Any

from .errors import LinkLost, PortNotFound, TransportError
from .pipeline import Pipeline
from .protocol import Received
from .sink import JsonLinesSink, live_line
from .transport import Link, ReplayLink

__all__ = ["Runner", "BACKOFF_S"]

log = logging.getLogger("edge_runtime")
BACKOFF_S = (0.1, 5.0)
"""First and largest wait between reconnection attempts, s."""


class Runner:
    """Runs one link through one pipeline into one sink."""

    def __init__(
        self,
        link: Link,
        receiver: Any,
        pipeline: Pipeline,
        sink: JsonLinesSink,
        *,
        queue_size: int = 64,
        live: bool = False,
        realtime: bool = False,
        max_frames: int | None = None,
        idle_exit_s: float | None = None,
        wait_for_port: bool = False,
        live_stream: Any = None,
    ) -> None:
        if queue_size < 1:
            raise ValueError(f"queue_size={queue_size} must be >= 1")
        self.link, self.receiver, self.pipeline, self.sink = link, receiver, pipeline, sink
        # (item, decode wall time s, SeqTracker status, decode CPU time s)
        self.queue: queue.Queue[tuple[Received, float, str | None, float]] = queue.Queue(maxsize=queue_size)
        self.live, self.realtime = live, realtime
        self.max_frames, self.idle_exit_s, self.wait_for_port = max_frames, idle_exit_s, wait_for_port
        self.live_stream = live_stream if live_stream is not None else sys.stderr
        self._stop = threading.Event()
        self._reader_done = threading.Event()
        self.exit_reason = "stopped"

    def stop(self, reason: str = "stopped") -> None:
        """Ask the loop to finish (thread- and signal-safe)."""
        self.exit_reason = reason
        self._stop.set()

    def _open(self, wait: bool) -> None:
        delay = BACKOFF_S[0]
        while True:
            try:
                self.link.open()
                # said once the port is open and its input flushed: a simulator (or a person) waits for it
                log.info("listening on %s", self.link.name)
                return
            except PortNotFound:
                if not wait or self._stop.is_set():
                    raise
            except TransportError as err:
                if not wait or self._stop.is_set():
                    raise
                log.warning("%s", err)
            log.info("waiting for %s (retry in %.1f s)", self.link.name, delay)
            self._stop.wait(delay)
            if self._stop.is_set():
                raise PortNotFound(f"{self.link.name}: stopped while waiting for it")
            delay = min(2 * delay, BACKOFF_S[1])

    def _put(self, entry: tuple[Received, float, str | None, float]) -> None:
        while True:
            try:
                self.queue.put_nowait(entry)
                return
            except queue.Full:
                try:
                    self.queue.get_nowait()
                    self.pipeline.counters.dropped += 1
                except queue.Empty:
                    pass

    def _pace(self, item: Received, clock: list[float]) -> None:
        ts = getattr(item.item, "timestamp_us", None)
        if ts is None:
            return
        if not clock:
            clock += [time.monotonic(), ts]
            return
        wait = clock[0] + (ts - clock[1]) * 1e-6 - time.monotonic()
        if wait > 0:
            self._stop.wait(wait)

    def _decode(self, data: Any) -> list[tuple[Received, float, str | None, float]]:
        """Link output -> queue entries: each item, its share of the decode time (wall, CPU), its seq status."""
        t0, cpu0 = time.perf_counter(), time.thread_time()
        items = self.receiver.feed(data)
        n = max(len(items), 1)
        decode_s = (time.perf_counter() - t0) / n
        decode_cpu_s = (time.thread_time() - cpu0) / n
        return [(item, decode_s, self.pipeline.observe(item), decode_cpu_s) for item in items]

    def _reader(self) -> None:
        clock: list[float] = []
        try:
            while not self._stop.is_set():
                try:
                    data = self.link.read(0.1)
                except LinkLost as err:
                    self._reconnect(err)
                    continue
                for entry in self._decode(data):
                    if self.realtime:
                        self._pace(entry[0], clock)
                    self._put(entry)
                if isinstance(self.link, ReplayLink) and self.link.at_eof:
                    return
        except Exception:  # noqa: BLE001 - reported, then the main loop ends the run
            log.exception("reader thread failed")
            self.stop("reader_error")
        finally:
            self._reader_done.set()

    def _reconnect(self, err: Exception) -> None:
        log.warning("link lost: %s; reconnecting (filter state kept)", err)
        self.link.close()
        self.pipeline.counters.reconnects += 1
        delay = BACKOFF_S[0]
        while not self._stop.is_set():
            self._stop.wait(delay)
            try:
                self.link.open()
                self.receiver.reset()
                log.info("reconnected to %s", self.link.name)
                return
            except TransportError as e:
                log.info("%s still unavailable (%s); retry in %.1f s", self.link.name, e, delay)
                delay = min(2 * delay, BACKOFF_S[1])

    def run(self, on_record: Callable[[dict], None] | None = None) -> dict:
        """Run until stopped; returns the summary (also written as the sink's last line)."""
        try:
            self._open(self.wait_for_port)
        except PortNotFound:
            if not self._stop.is_set():
                raise
            # SIGINT/SIGTERM while waiting for the port: a normal stop, with its (empty) summary
            summary = {**self.pipeline.summary(), "exit_reason": self.exit_reason}
            self.sink.write(summary)
            return summary
        # a replay read as fast as possible has no sensor to keep up with: this thread reads and
        # decodes it in turn with the diagnosis (a reader thread would only compete for the GIL)
        inline = isinstance(self.link, ReplayLink) and not self.realtime
        pending: deque[tuple[Received, float, str | None, float]] = deque()
        reader = None
        if not inline:
            reader = threading.Thread(target=self._reader, name="edge-reader", daemon=True)
            reader.start()
        last_data = time.monotonic()
        try:
            while not self._stop.is_set():
                if inline:
                    if not pending:
                        if self.link.at_eof:
                            self.exit_reason = "end_of_replay"
                            break
                        try:
                            pending.extend(self._decode(self.link.read(0.1)))
                        except LinkLost as err:
                            self._reconnect(err)
                        continue
                    item, decode_s, status, decode_cpu_s = pending.popleft()
                else:
                    try:
                        item, decode_s, status, decode_cpu_s = self.queue.get(timeout=0.05)
                    except queue.Empty:
                        self.sink.sync_if_due()
                        if self._reader_done.is_set():
                            self.exit_reason = "end_of_replay" if self.exit_reason == "stopped" else self.exit_reason
                            break
                        if self.idle_exit_s is not None and time.monotonic() - last_data > self.idle_exit_s:
                            self.exit_reason = "idle"
                            break
                        continue
                last_data = time.monotonic()
                record = self.pipeline.handle(item, decode_s, seq_status=status, decode_cpu_s=decode_cpu_s)
                if record is not None:
                    self.sink.write(record)
                    if on_record is not None:
                        on_record(record)
                    if self.live:
                        print(live_line(record), file=self.live_stream, flush=True)
                if self.max_frames is not None and self.pipeline.counters.frames >= self.max_frames:
                    self.exit_reason = "max_frames"
                    break
        finally:
            self._stop.set()
            if reader is not None:
                reader.join(timeout=2.0)
            self.link.close()
        summary = {**self.pipeline.summary(), "exit_reason": self.exit_reason}
        self.sink.write(summary)
        return summary
