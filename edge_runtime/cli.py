"""``edge-diag``: read sensor frames from serial, CAN or a replay file and diagnose imbalance online.

Run as ``edge-diag ...`` or ``python -m edge_runtime.cli ...``; ``--help`` lists the exit codes.
"""

from __future__ import annotations

import argparse
import json
import logging
import signal
import sys

from .bundle import BundleError, load_bundle
from .errors import PortNotFound, TransportError
from .pipeline import Pipeline, Settings
from .receive import CanReceiver, StreamReceiver
from .runner import Runner
from .sink import JsonLinesSink
from .transport import CanLink, ReplayLink, SerialLink

__all__ = ["main", "build_parser", "EXIT_CODES"]

EXIT_CODES = {
    0: "stopped normally: SIGINT/SIGTERM, end of the replay file, --max-frames or --idle-exit reached",
    1: "internal error (a bug: please report the traceback)",
    2: "bad command line or setting",
    3: "the serial port, CAN channel or replay file does not exist (without --wait-for-port)",
    4: "the bundle was refused (message names the file and the problem)",
    5: "the link could not be opened for another reason, or the output file cannot be written",
}

log = logging.getLogger("edge_runtime")


def build_parser() -> argparse.ArgumentParser:
    codes = "\n".join(f"  {k}  {v}" for k, v in EXIT_CODES.items())
    p = argparse.ArgumentParser(
        prog="edge-diag",
        description="Online imbalance diagnosis: sensor frames -> 1X -> adaptive EKF -> one JSON line per frame.",
        epilog=f"exit codes:\n{codes}",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--port", help="serial device or pyserial URL (/dev/ttyUSB0, /dev/pts/3, socket://host:port, "
                                    "loop://)")
    src.add_argument("--can-interface", help="python-can interface: socketcan, slcan, virtual, ...")
    src.add_argument("--replay", metavar="FILE", help="file of recorded serial wire bytes (COBS frames)")
    p.add_argument("--baud", type=int, default=921600, help="serial baud rate (default 921600)")
    p.add_argument("--can-channel", default="can0", help="CAN channel: can0, /dev/ttyACM0@115200 for slcan, "
                                                         "any name for virtual (default can0)")
    p.add_argument("--can-bitrate", type=int, default=None, help="CAN bit rate, bit/s (interface default if absent)")
    p.add_argument("--can-fd", action="store_true", help="CAN FD: also receive whole frames (blocks) over ISO-TP")
    p.add_argument("--can-nodes", default="0", help="comma-separated node ids whose ISO-TP frames to receive "
                                                    "(default 0)")
    p.add_argument("--realtime", action="store_true", help="pace --replay to the frames' sensor time")
    p.add_argument("--bundle", default=None, help="bundle directory (default: $EDGE_DIAG_BUNDLE, else the "
                                                  "default bundle)")
    p.add_argument("--output", default=None, help="append JSON lines to FILE (default: stdout)")
    p.add_argument("--fsync-interval", type=float, default=1.0, help="seconds between fsyncs of --output "
                                                                     "(0: every line; default 1)")
    p.add_argument("--budget-ms", type=float, default=None, help="per-frame time budget, ms (default: the "
                                                                 "bundle's)")
    p.add_argument("--min-speed", type=float, default=None, help="frames below this speed are not diagnosed, "
                                                                 "rad/s (default: 10%% of the bundle's top speed)")
    p.add_argument("--no-consider", action="store_true", help="hold the consider parameters at their mean instead of "
                                                              "carrying their posterior (for comparison)")
    p.add_argument("--alarm-on", type=float, default=0.95, help="raise the alarm at P(exceed) >= this "
                                                                "(default 0.95)")
    p.add_argument("--alarm-off", type=float, default=0.5, help="clear it at P(exceed) <= this (default 0.5)")
    p.add_argument("--live", action="store_true", help="a compact human line per frame on stderr")
    p.add_argument("--wait-for-port", action="store_true", help="wait (with backoff) for a port that does not "
                                                                "exist yet instead of exiting with code 3")
    p.add_argument("--queue-size", type=int, default=64, help="frames held between the reader and the filter; "
                                                              "the oldest is dropped when full (default 64)")
    p.add_argument("--max-frames", type=int, default=None, help="stop after this many frames")
    p.add_argument("--idle-exit", type=float, default=None, metavar="S", help="stop after S seconds without data")
    p.add_argument("--log-level", default="INFO", choices=["DEBUG", "INFO", "WARNING", "ERROR"])
    return p


def _link(args: argparse.Namespace):
    if args.port:
        return SerialLink(args.port, args.baud), StreamReceiver()
    if args.replay:
        return ReplayLink(args.replay), StreamReceiver()
    nodes = tuple(int(n) for n in args.can_nodes.split(",") if n.strip())
    return CanLink(args.can_interface, args.can_channel, bitrate=args.can_bitrate, fd=args.can_fd,
                   nodes=nodes), CanReceiver()


def main(argv: list[str] | None = None, *, link=None, receiver=None, runner_hook=None) -> int:
    """Entry point; ``link``/``receiver`` replace the ones the arguments name (tests pass an open loop://)."""
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=args.log_level, stream=sys.stderr, format="edge-diag %(levelname)s %(message)s")
    try:
        bundle = load_bundle(args.bundle)
    except BundleError as err:
        log.error("%s", err)
        return 4
    try:
        settings = Settings(budget_s=None if args.budget_ms is None else args.budget_ms / 1e3,
                            min_speed_rad_s=args.min_speed, consider=not args.no_consider,
                            p_on=args.alarm_on, p_off=args.alarm_off)
        pipeline = Pipeline(bundle, settings)
        if link is None:
            link, receiver = _link(args)
        elif receiver is None:
            receiver = CanReceiver() if isinstance(link, CanLink) else StreamReceiver()
        sink = JsonLinesSink(args.output, fsync_interval_s=args.fsync_interval)
    except ValueError as err:
        log.error("%s", err)
        return 2
    except OSError as err:
        log.error("%s", err)
        return 5
    runner = Runner(link, receiver, pipeline, sink, queue_size=args.queue_size, live=args.live,
                    realtime=args.realtime, max_frames=args.max_frames, idle_exit_s=args.idle_exit,
                    wait_for_port=args.wait_for_port)
    if runner_hook is not None:
        runner_hook(runner)
    old = {}
    try:
        for sig in (signal.SIGINT, signal.SIGTERM):
            old[sig] = signal.signal(sig, lambda s, f: runner.stop(signal.Signals(s).name))
    except ValueError:
        pass  # not the main thread (tests): stop() is called directly
    try:
        summary = runner.run()
    except PortNotFound as err:
        log.error("%s", err)
        return 3
    except TransportError as err:
        log.error("%s", err)
        return 5
    finally:
        sink.close()
        for sig, handler in old.items():
            signal.signal(sig, handler)
    # the summary always reaches stderr, whatever --log-level says
    print(f"edge-diag summary {json.dumps(summary, separators=(',', ':'))}", file=sys.stderr, flush=True)
    return 1 if summary["exit_reason"] == "reader_error" else 0


if __name__ == "__main__":
    sys.exit(main())
