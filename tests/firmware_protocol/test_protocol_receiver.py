"""Receiver helpers: the phase convention, group-delay compensation, conversion to displacement.

The 1X of a block is computed here with numpy (a Hann-windowed synchronous DFT referred to
the first keyphasor edge), independently of the helpers under test.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from firmware_protocol import (
    AccelBlock,
    Flag,
    Quantity,
    Summary1X,
    block_displacement,
    canonical_phase_lag,
    decode_frame,
    encode_frame,
    one_x_to_displacement,
    seq_step,
    signed_speed_rad_s,
    summary_displacement,
    summary_phase_lag,
)

OMEGA = 4000.0  # rad/s
FS = 5120.0  # Hz
N = 4096
TAU = 38.0 / FS  # s: a sigma-delta ADC's group delay of 38 samples (Omega tau = 29.7 rad, several turns)


def _block(phi_true: float, tau: float, quantity: Quantity, amp: float, seed: int) -> AccelBlock:
    """A block whose channel sees x(t) = amp cos(Omega (t - t_k) - phi_true), delayed by tau."""
    rng = np.random.default_rng(seed)
    period_ns = 2e9 * math.pi / OMEGA
    t_k0 = 0.321e-3  # s after the first sample: the first keyphasor edge
    edges = np.round((t_k0 + np.arange(0, 0.8 / (period_ns * 1e-9)) * period_ns * 1e-9) * 1e9)
    edges = edges[edges < N / FS * 1e9].astype(np.uint32)
    t = np.arange(N) / FS
    x = amp * np.cos(OMEGA * (t - tau - t_k0) - phi_true)  # the ADC output lags the signal by tau
    scale = amp / 20000.0
    counts = np.round(x / scale + rng.normal(0, 50, N)).astype(np.int16)  # ~ -52 dB of noise
    return AccelBlock(
        1, 0, FS, [scale], counts[:, None], OMEGA, edges, boot_id=1, quantity=[quantity], group_delay_s=[tau]
    )


def _one_x(block: AccelBlock) -> tuple[float, float]:
    """(peak amplitude, lag rad) of channel 0's 1X relative to the first edge, from numpy alone."""
    edges_s = block.keyphasor_ns.astype(np.float64) * 1e-9
    omega = 2 * math.pi / np.mean(np.diff(edges_s))  # the speed the edges say
    t = np.arange(block.samples_per_channel) / block.sample_rate_hz
    y = block.values()[:, 0].astype(np.float64)
    w = np.hanning(t.size)
    c = 2 * np.sum(w * y * np.exp(-1j * omega * (t - edges_s[0]))) / np.sum(w)  # = amp e^{-j lag}
    return float(abs(c)), float(np.mod(-np.angle(c), 2 * math.pi))


def _angle_err_deg(a: float, b: float) -> float:
    return abs(math.degrees((a - b + math.pi) % (2 * math.pi) - math.pi))


@pytest.mark.parametrize("phi_true", [0.0, 0.7, 2.5, 4.0, 6.1])
def test_phase_recovered_to_half_a_degree_at_4000_rad_s_with_a_known_delay(phi_true: float) -> None:
    block = decode_frame(encode_frame(_block(phi_true, TAU, Quantity.ACCELERATION, 3.0, seed=int(phi_true * 10))))
    amp, lag_measured = _one_x(block)
    assert amp == pytest.approx(3.0, rel=0.01)
    assert _angle_err_deg(lag_measured, phi_true) > 5  # the raw phase is far off: the delay matters
    lag = canonical_phase_lag([lag_measured], block.speed_rad_s, block.group_delay_s)[0]
    assert _angle_err_deg(lag, phi_true) < 0.5
    # the same phase sent in a summary, in the lead convention, comes back as the same lag
    s = Summary1X(
        0, 0, [amp], [-lag_measured], block.speed_rad_s, int(Flag.PHASE_LEAD), boot_id=1,
        group_delay_s=block.group_delay_s, window_s=block.duration_s, revolutions=509,
    )  # fmt: skip
    assert _angle_err_deg(summary_phase_lag(decode_frame(encode_frame(s)))[0], phi_true) < 0.5


def test_compensated_and_version_1_phases_are_taken_as_they_are() -> None:
    s = Summary1X(0, 0, [1.0], [1.0], 4000.0, window_s=1.0, delay_compensated=[True])
    assert summary_phase_lag(s)[0] == pytest.approx(s.phase_rad[0])
    v1 = Summary1X(0, 0, [1.0], [1.0], 4000.0, int(Flag.PHASE_LEAD), version=1)  # bit 4 has no meaning in v1
    assert summary_phase_lag(v1)[0] == pytest.approx(v1.phase_rad[0])
    assert summary_phase_lag(Summary1X(0, 0, [1.0], window_s=1.0)) is None
    with pytest.raises(ValueError):
        canonical_phase_lag([1.0], None, [1e-3])  # a delay cannot be removed without the speed


def test_reverse_rotation_gives_a_negative_signed_speed() -> None:
    s = Summary1X(0, 0, [1.0], None, 300.0, int(Flag.REVERSE_ROTATION), window_s=1.0)
    assert signed_speed_rad_s(s) == -300.0
    assert signed_speed_rad_s(Summary1X(0, 0, [1.0], None, 300.0, window_s=1.0)) == 300.0


@pytest.mark.parametrize("quantity", [Quantity.ACCELERATION, Quantity.VELOCITY, Quantity.DISPLACEMENT])
def test_a_1x_phasor_converts_to_the_displacement_that_caused_it(quantity: Quantity) -> None:
    d0, phi_d = 25e-6, 1.2  # 25 um 0-peak displacement, lag 1.2 rad
    power = {Quantity.ACCELERATION: 2, Quantity.VELOCITY: 1, Quantity.DISPLACEMENT: 0}[quantity]
    # derivative k of D cos(theta - phi) is Omega^k D cos(theta - phi + k pi/2): the lag drops by k pi/2
    block = _block(phi_d - power * math.pi / 2, 0.0, quantity, d0 * OMEGA**power, seed=power)
    amp, lag = _one_x(block)
    d, lag_d = one_x_to_displacement([amp], [lag], [quantity], OMEGA)
    assert d[0] == pytest.approx(d0, rel=0.01)
    assert _angle_err_deg(lag_d[0], phi_d) < 0.5
    s = Summary1X(0, 0, [amp], [lag], OMEGA, boot_id=1, quantity=[quantity], window_s=0.8)
    d2, lag2 = summary_displacement(s)
    assert d2[0] == pytest.approx(d0, rel=0.01) and _angle_err_deg(lag2[0], phi_d) < 0.5


def test_block_displacement_integrates_acceleration_and_velocity() -> None:
    fs, n = 5120.0, 5120
    t = np.arange(n) / fs
    f0 = 50.0  # a whole number of cycles in the block: no leakage
    d_true = 40e-6 * np.sin(2 * math.pi * f0 * t)
    w = 2 * math.pi * f0
    for quantity, signal in ((Quantity.ACCELERATION, -(w**2) * d_true), (Quantity.VELOCITY, np.gradient(d_true, t))):
        scale = float(np.max(np.abs(signal))) / 30000
        counts = np.round(signal / scale).astype(np.int16)[:, None]
        b = AccelBlock(0, 0, fs, [scale], counts, quantity=[quantity])
        d = block_displacement(b, 0, f_low_hz=5.0)
        assert np.max(np.abs(d - d_true)) < 0.01 * 40e-6, quantity
    with pytest.raises(ValueError):
        block_displacement(b, 1, 5.0)
    with pytest.raises(ValueError):
        one_x_to_displacement([1.0], [0.0], [Quantity.ACCELERATION], 0.0)


def test_a_reboot_is_a_reset_of_seq_not_a_loss() -> None:
    assert seq_step(None, 7, 100) == (0, False, False)
    assert seq_step((7, 100), 7, 101) == (0, False, False)
    assert seq_step((7, 100), 7, 105) == (4, False, False)  # four frames lost
    assert seq_step((7, 2**32 - 1), 7, 1) == (1, False, False)  # across the u32 wrap
    assert seq_step((7, 100), 9, 0) == (0, True, False)  # new boot id: seq starts again, nothing lost
    assert seq_step((7, 100), 7, 100) == (0, False, True)  # a repeat
    assert seq_step((7, 100), 7, 90) == (0, False, True)  # out of order
    assert seq_step((0, 5000), 0, 0) == (0, False, True)  # version 1 (boot id 0): a reboot is a repeat
