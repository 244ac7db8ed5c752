"""The simulated accelerometer signal: its 1X is the exact solver's displacement times -omega^2."""

from __future__ import annotations

import math

import numpy as np
import pytest
from online_fixtures import doc

from firmware_protocol import Flag, Health, decode_frame, encode_frame
from offline_tools.online.faults import FaultInjector
from offline_tools.online.node import node_frames
from offline_tools.online.scenario import parse_scenario
from offline_tools.online.synthesis import BlockSynthesizer, node_one_x


def one_x_by_least_squares(block):
    """(complex 1X acceleration (C,) m/s^2, speed rad/s): fit a cos + b sin of the edge-interpolated angle.

    Independent of synthesis.node_one_x (a linear least-squares fit, not a per-revolution sum).
    """
    te = block.keyphasor_ns.astype(float) * 1e-9
    t = np.arange(block.samples_per_channel) / block.sample_rate_hz
    keep = (t >= te[0]) & (t <= te[-1])
    theta = np.interp(t[keep], te, 2 * math.pi * np.arange(te.size))
    A = np.stack([np.cos(theta), np.sin(theta), np.ones_like(theta)], axis=1)
    coef, *_ = np.linalg.lstsq(A, block.acceleration().astype(float)[keep], rcond=None)
    # a cos(theta) + b sin(theta) = Re[(a - j b) e^{j theta}]
    return coef[0] - 1j * coef[1], 2 * math.pi * (te.size - 1) / (te[-1] - te[0])


def _expected(solver, sc, speed):
    """Complex 1X displacement (C,) m from the solver at the scenario's constant truth."""
    seg = sc.imbalance[0]
    p = np.array([[seg.magnitude[0], seg.location, *sc.clearances]])
    return solver.response(p, np.array([speed])).complex_m[0, 0] * np.exp(1j * seg.angle_rad)


@pytest.mark.parametrize(("speed", "angle"), [(3000.0, 0.0), (1500.0, 120.0), (3900.0, -45.0)])
def test_1x_is_solver_displacement_times_minus_omega_squared(spec, solver, speed, angle):
    sc = parse_scenario(doc(speed=[{"duration_s": 8.0, "rad_s": speed}],
                            imbalance=[{"duration_s": 8.0, "magnitude": 6e-4, "location": 0.9,
                                        "angle_deg": angle}]), spec)
    syn = BlockSynthesizer(sc, solver, np.random.default_rng(1))
    q = _expected(solver, sc, speed)
    for k in range(3):
        block, truth = syn.accel_block(k, k, 0)
        x, w = one_x_by_least_squares(block)
        assert w == pytest.approx(speed, rel=1e-6) and block.speed_rad_s == pytest.approx(speed, rel=1e-6)
        expected = -(speed**2) * q
        np.testing.assert_allclose(np.abs(x), np.abs(expected), rtol=2e-3)
        np.testing.assert_allclose(np.angle(x / expected), 0.0, atol=math.radians(0.2))
        np.testing.assert_allclose(truth.displacement_um, q * 1e6, rtol=1e-9)


def test_node_one_x_with_drift_harmonics_and_noise(spec, solver):
    """The node's 1X (summaries) within 1 % and 1 degree at 30 dB, 2X/3X and +-0.5 % drift."""
    sc = parse_scenario(doc(signal={"harmonics": [0.5, 0.3], "snr_db": 30.0, "speed_drift": 0.005}), spec)
    syn = BlockSynthesizer(sc, solver, np.random.default_rng(2))
    q = _expected(solver, sc, 3000.0)
    for k in range(5):
        block, truth = syn.accel_block(k, k, 0)
        r = node_one_x(block)
        w = r.speed_rad_s
        d = r.amplitude * np.exp(1j * r.phase_rad) / -(w**2)
        assert r.revolutions in (block.keyphasor_ns.size - 1, block.keyphasor_ns.size - 2) and 0.8 > r.window_s > 0.79
        assert np.all(r.quality_pct >= 90)  # a steady 1X at 30 dB repeats from revolution to revolution
        np.testing.assert_allclose(np.abs(d), np.abs(q), rtol=1e-2)
        np.testing.assert_allclose(np.angle(d / q), 0.0, atol=math.radians(1.0))
        assert abs(truth.speed_rad_s / 3000.0 - 1) < 1e-3


def test_harmonics_noise_and_drift_are_in_the_signal(spec, solver):
    sc = parse_scenario(doc(signal={"harmonics": [0.5, 0.3], "snr_db": 20.0, "speed_drift": 0.01}), spec)
    syn = BlockSynthesizer(sc, solver, np.random.default_rng(3))
    blocks = [syn.accel_block(k, k, 0)[0] for k in range(6)]
    block = blocks[0]
    a = block.acceleration()[:, 1].astype(float)
    spec_ = np.abs(np.fft.rfft(a * np.hanning(a.size)))
    f = np.fft.rfftfreq(a.size, 1 / block.sample_rate_hz)
    f1 = 3000.0 / (2 * math.pi)
    band = lambda h: spec_[np.abs(f - h * f1) < 0.03 * h * f1].max()  # noqa: E731
    assert 0.3 < band(2) / band(1) < 0.7 and 0.15 < band(3) / band(1) < 0.45
    # the speed changes within each block by a drawn fraction in +-1 %: revolution periods spread by up to 2 %
    spread = [np.ptp(p) / p.mean() for p in (np.diff(b.keyphasor_ns.astype(float)) for b in blocks)]
    assert 0.01 < max(spread) < 0.021


def test_adc_quantisation_and_clipping(spec, solver):
    sc = parse_scenario(doc(adc={"full_scale_m_s2": 5.0, "bits": 12}), spec)
    block, truth = BlockSynthesizer(sc, solver, np.random.default_rng(4)).accel_block(0, 0, 0)
    assert truth.clipped and block.flags & Flag.CLIPPED and block.clipped.tolist() == [True, True]
    s = block.samples.astype(int)
    assert np.all(s % 16 == 0)  # 12-bit steps on the 16-bit wire
    assert s.max() == 2047 * 16 and s.min() == -2048 * 16
    assert block.scale[0] == pytest.approx(5.0 / 2047 / 16)
    sc = parse_scenario(doc(), spec)
    block, truth = BlockSynthesizer(sc, solver, np.random.default_rng(4)).accel_block(0, 0, 0)
    assert not truth.clipped and not block.flags & Flag.CLIPPED


def test_step_inside_a_block_and_keyphasor_continuity(spec, solver):
    sc = parse_scenario(doc(imbalance=[{"duration_s": 1.0, "magnitude": 1e-4, "location": 0.8},
                                       {"duration_s": 7.0, "magnitude": 5e-4, "location": 0.8}]), spec)
    syn = BlockSynthesizer(sc, solver, np.random.default_rng(5))
    b0, t0 = syn.accel_block(0, 0, 0)
    b1, t1 = syn.accel_block(1, 1, 800_000)
    assert t0.magnitude_range == (1e-4, 1e-4)
    assert t1.magnitude_range == (1e-4, 5e-4)  # the step at 1.0 s falls in the block 0.8 .. 1.6 s
    a = np.abs(b1.acceleration()[:, 1].astype(float))
    split = int(0.2 * b1.sample_rate_hz)
    assert a[split + 200:].max() / a[:split - 200].max() == pytest.approx(5.0, rel=0.1)
    # edges continue across blocks: the gap from the last edge of block 0 to the first of block 1 is one period
    gap = 0.8e9 + float(b1.keyphasor_ns[0]) - float(b0.keyphasor_ns[-1])
    assert gap == pytest.approx(2 * math.pi / 3000 * 1e9, rel=1e-3)


def test_node_timeline_status_and_health(spec, solver):
    sc = parse_scenario(doc(faults={"health": [{"at_s": 2.5, "duration_s": 2.0, "health": "FAULT",
                                                "error_bits": 0x40}]}), spec)
    faults = FaultInjector(sc.faults, np.random.default_rng(0))
    frames = list(node_frames(sc, solver, np.random.default_rng(0), faults))
    assert [f.index for f in frames] == list(range(len(frames)))
    assert all(a.t_emit_s <= b.t_emit_s for a, b in zip(frames, frames[1:], strict=False))
    status = [f for f in frames if f.frame_type == "status"]
    blocks = [f for f in frames if f.frame_type == "block"]
    assert len(blocks) == 10 and [b.frame.seq for b in blocks] == list(range(10))
    assert {round(s.t_emit_s, 6) for s in status} == {float(t) for t in range(9)} | {2.5, 4.5}
    faulty = {round(s.t_emit_s, 1) for s in status if s.frame.health == Health.FAULT}
    assert faulty == {2.5, 3.0, 4.0} and all(s.frame.error_bits == 0x40 for s in status if s.t_emit_s in faulty)
    for f in frames[:4]:  # frames survive the encoder and decoder unchanged
        assert decode_frame(encode_frame(f.frame)) == f.frame
