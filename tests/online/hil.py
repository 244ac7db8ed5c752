"""Two processes over a real pseudo-terminal: sim-sensor (the node) and edge-diag (the runtime).

Helpers for the hardware-in-the-loop tests and for measuring the bounds they assert.
"""

from __future__ import annotations

import json
import os
import select
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def _env() -> dict:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    return env


@dataclass
class Run:
    """Output of one sim-sensor -> edge-diag run."""

    sim_summary: dict
    truth: list[dict]
    lines: list[dict]
    edge_code: int
    edge_stderr: str

    @property
    def estimates(self) -> list[dict]:
        return [r for r in self.lines if r["type"] == "estimate"]

    @property
    def summary(self) -> dict:
        assert self.lines and self.lines[-1]["type"] == "summary", self.edge_stderr[-2000:]
        return self.lines[-1]

    def truth_of(self, kind: str = "block") -> dict[int, dict]:
        return {t["seq"]: t for t in self.truth if t["type"] == kind}


def start_sim(tmp: Path, scenario: str, *args: str, out: str = "pty") -> tuple[subprocess.Popen, dict, Path]:
    """Start sim-sensor on a new pty kept at tmp/link; returns (process, its ready line, truth file)."""
    link, truth = tmp / "link", tmp / "truth.jsonl"
    cmd = [sys.executable, "-m", "offline_tools.online.sim_sensor", scenario, "--out", out, "--link", str(link),
           "--truth", str(truth), "--wait-reader", "60", *args]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=_env(), cwd=ROOT)
    ready, _, _ = select.select([proc.stdout], [], [], 60)
    if not ready:
        proc.kill()
        raise TimeoutError("sim-sensor printed no ready line within 60 s")
    line = proc.stdout.readline()
    if not line:
        raise RuntimeError(f"sim-sensor exited: {proc.stderr.read()}")
    return proc, json.loads(line), truth


def start_edge(port_args: list[str], output: Path, *args: str) -> subprocess.Popen:
    cmd = [sys.executable, "-m", "edge_runtime.cli", *port_args, "--output", str(output), *args]
    return subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, env=_env(), cwd=ROOT)


def read_lines(path: Path) -> list[dict]:
    return [json.loads(x) for x in path.read_text().splitlines()] if path.exists() else []


def run_pair(tmp: Path, scenario: str, *sim_args: str, edge_args: tuple[str, ...] = (), out: str = "pty",
             can: bool = False, timeout: float = 120.0) -> Run:
    """sim-sensor on a pty and edge-diag reading it, to the end of the scenario; both must finish.

    edge-diag starts first and waits for the port (--wait-for-port), so both start up at once.
    """
    link = str(tmp / "link")
    port = ["--can-interface", "slcan", "--can-channel", f"{link}@115200"] if can else ["--port", link]
    output = tmp / "edge.jsonl"
    edge = start_edge(port, output, "--idle-exit", "1.5", "--wait-for-port", *edge_args)
    sim, ready, truth = start_sim(tmp, scenario, *sim_args, out=out)
    try:
        sim_out, sim_err = sim.communicate(timeout=timeout)
        _, edge_err = edge.communicate(timeout=30)
    finally:
        for p in (sim, edge):
            if p.poll() is None:
                p.kill()
                p.wait()
    assert sim.returncode == 0, sim_err
    summary = json.loads(sim_out.strip().splitlines()[-1])
    return Run(summary, read_lines(truth), read_lines(output), edge.returncode, edge_err)


def wait_for_lines(path: Path, n: int, timeout: float = 60.0) -> int:
    """Wait until ``path`` holds at least n lines; return the count."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if path.exists():
            count = path.read_bytes().count(b"\n")
            if count >= n:
                return count
        time.sleep(0.05)
    raise TimeoutError(f"{path} did not reach {n} lines in {timeout} s")
