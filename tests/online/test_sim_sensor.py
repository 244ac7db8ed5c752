"""sim-sensor end to end into a replay file: what a receiver decodes matches what the simulator says it did."""

from __future__ import annotations

import json

import pytest

from firmware_protocol import AccelBlock, Status, StreamDecoder
from offline_tools.online import sim_sensor


def _run(capsys, *argv) -> tuple[int, list[dict]]:
    code = sim_sensor.main(list(argv))
    lines = [json.loads(x) for x in capsys.readouterr().out.splitlines() if x.strip()]
    return code, lines


def test_faults_scenario_into_a_replay_file(tmp_path, capsys):
    out, truth = tmp_path / "wire.bin", tmp_path / "truth.jsonl"
    code, lines = _run(capsys, "faults", "--out", f"replay:{out}", "--truth", str(truth), "--duration", "45")
    assert code == 0 and lines[0]["event"] == "ready" and lines[-1]["event"] == "summary"
    summary = lines[-1]
    faults = summary["faults"]
    dec = StreamDecoder()
    items = dec.feed(out.read_bytes())
    frames = [x for x in items if isinstance(x, AccelBlock | Status)]
    n = lambda kind: sum(faults.get(kind, {}).values())  # noqa: E731
    assert {k.value: v for k, v in dec.stats.errors.items() if v} == {
        k: v for k, v in {"bad_crc": n("bitflip"), "truncated": n("truncate")}.items() if v}
    sent = summary["sent"]["block"] + summary["sent"]["status"]
    assert len(frames) == sent - n("bitflip") - n("truncate")
    assert n("bitflip") and n("truncate") and n("drop") and n("duplicate") and n("stall_lost")
    records = [json.loads(x) for x in truth.read_text().splitlines()]
    assert sum(r["fault"] == "bitflip" for r in records) == n("bitflip")
    assert sum(r["fault"] == "stalled_lost" for r in records) == n("stall_lost")
    # health windows: FAULT from 40 s for 4 s
    health = {r["t_emit_s"]: r["health"] for r in records if r["type"] == "status"}
    assert health[41.0] == "FAULT" and health[30.0] == "DEGRADED" and health[45.0] == "OK"


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["nonexistent_scenario"], "cannot read scenario file nonexistent_scenario"),
        (["constant", "--out", "tcp:x"], "--out 'tcp:x': expected pty"),
        (["constant", "--out", "can:virtual:x"], "classic CAN carries no raw blocks"),
        (["faults", "--out", "slcan-pty"], "classic CAN carries no raw blocks"),
        (["constant", "--speed-factor", "0"], "--speed-factor=0.0 must be > 0"),
    ],
)
def test_bad_arguments_are_named(capsys, argv, message):
    code = sim_sensor.main(argv)
    assert code == 2 and message in capsys.readouterr().err


def test_reopen_on_a_pty_needs_a_link(tmp_path, capsys):
    sc = tmp_path / "r.toml"
    sc.write_text((sim_sensor.scenario_dir() / "constant.toml").read_text()
                  + "\n[faults]\n[[faults.reopen]]\nat_s = 5\nduration_s = 1\n")
    assert sim_sensor.main([str(sc), "--out", "pty"]) == 2
    assert "give --link PATH" in capsys.readouterr().err


def test_existing_replay_file_is_not_overwritten(tmp_path, capsys):
    f = tmp_path / "x.bin"
    f.write_bytes(b"keep")
    assert sim_sensor.main(["constant", "--out", f"replay:{f}"]) == 2
    assert f.read_bytes() == b"keep" and "exists" in capsys.readouterr().err


def test_summaries_on_python_can_virtual(capsys):
    """can:virtual:CH in one process: the classic-CAN trains reassemble into the frames the node sent."""
    can = pytest.importorskip("can")
    from firmware_protocol import ClassicCanAssembler, Summary1X

    reader = can.Bus(interface="virtual", channel="sim-sensor-test")
    try:
        code, lines = _run(capsys, "can_constant", "--out", "can:virtual:sim-sensor-test", "--fast",
                           "--duration", "6")
        asm, frames = ClassicCanAssembler(), []
        while (msg := reader.recv(timeout=0.1)) is not None:
            frames += asm.feed(msg.arbitration_id, bytes(msg.data))
    finally:
        reader.shutdown()
    assert code == 0
    sent = lines[-1]["sent"]
    summaries = [f.frame for f in frames if isinstance(f.frame, Summary1X)]
    assert len(summaries) == sent["summary"] == 7 and len(frames) == sent["summary"] + sent["status"]
    assert [s.seq for s in summaries] == list(range(7)) and all(s.speed_rad_s > 2800 for s in summaries)
