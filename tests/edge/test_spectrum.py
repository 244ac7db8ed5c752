"""1X extraction accuracy on synthetic blocks with 2X/3X, 30 dB noise and +-0.5 % speed drift."""

from __future__ import annotations

import math

import numpy as np
import pytest
from edge_signals import synthetic_block
from hypothesis import given, settings
from hypothesis import strategies as st

from edge_runtime.protocol import block_one_x_to_displacement_um
from edge_runtime.spectrum import one_x
from firmware_protocol import AccelBlock, Quantity, canonical_phase_lag, one_x_to_displacement


def _errors(keyphasor: bool, trials: int = 40):
    rng = np.random.default_rng(7)
    amp, phase, speed = [], [], []
    for _ in range(trials):
        w = rng.uniform(400.0, 3800.0)
        d = rng.uniform(0.2, 5.0, 2) * np.exp(1j * rng.uniform(-math.pi, math.pi, 2))
        block, true_w = synthetic_block(rng, w, d, keyphasor=keyphasor, reported_speed=w * rng.uniform(0.99, 1.01))
        r = one_x(block)
        amp += list(np.abs(r.displacement_um) / np.abs(d) - 1.0)
        phase += list(np.angle(r.displacement_um / d))
        speed.append(r.speed_rad_s / true_w - 1.0)
        assert r.flags == ()
    rms = lambda v: float(np.sqrt(np.mean(np.square(v))))  # noqa: E731
    return rms(amp), math.degrees(rms(phase)), rms(speed)


def test_synchronous_1x_meets_the_accuracy_targets():
    amp, phase, speed = _errors(keyphasor=True)
    assert amp <= 0.005 and phase <= 0.5 and speed <= 0.001, (amp, phase, speed)


def test_fft_1x_meets_the_amplitude_and_speed_targets_without_keyphasor():
    amp, _, speed = _errors(keyphasor=False)
    assert amp <= 0.005 and speed <= 0.001, (amp, speed)


def test_fft_never_takes_2x_for_1x():
    # a speed sensor counting two pulses per revolution reports twice the speed: the peak found
    # near it is 2X, and the strong line at half of it must flag the frame
    rng = np.random.default_rng(3)
    block, w = synthetic_block(rng, 1500.0, np.array([2.0, 1.0]), keyphasor=False, harmonics=(0.5, 0.1))
    block2, _ = synthetic_block(rng, 1500.0, np.array([2.0, 1.0]), keyphasor=False, reported_speed=3000.0)
    assert one_x(block).flags == ()
    assert "harmonic_ambiguous" in one_x(block2).flags


def test_no_1x_without_edges_or_speed():
    rng = np.random.default_rng(1)
    block, _ = synthetic_block(rng, 1000.0, np.array([1.0]), keyphasor=False)
    from firmware_protocol import AccelBlock

    bare = AccelBlock(0, 0, block.sample_rate_hz, block.scale, block.samples)
    with pytest.raises(ValueError, match="neither"):
        one_x(bare)


@settings(max_examples=200, deadline=None)
@given(
    quantities=st.lists(st.sampled_from(list(Quantity)), min_size=1, max_size=4),
    data=st.data(),
    speed=st.floats(1.0, 6000.0),
    referenced=st.booleans(),
)
def test_block_conversion_to_displacement_equals_the_protocol_receivers(quantities, data, speed, referenced):
    # protocol.py's complex form must be firmware_protocol.receiver's canonical_phase_lag + one_x_to_displacement
    c = len(quantities)
    delays = np.array(data.draw(st.lists(st.floats(0.0, 1e-3), min_size=c, max_size=c)), dtype=np.float32)
    re = np.array(data.draw(st.lists(st.floats(-1e3, 1e3), min_size=c, max_size=c)))
    im = np.array(data.draw(st.lists(st.floats(-1e3, 1e3), min_size=c, max_size=c)))
    x = re + 1j * im
    block = AccelBlock(0, 0, 5120.0, np.full(c, 1e-3, np.float32), np.zeros((64, c), np.int16), speed,
                       quantity=np.array(quantities, np.uint8), group_delay_s=delays)
    got = block_one_x_to_displacement_um(block, x, speed, referenced)
    if referenced:
        lag = canonical_phase_lag(np.mod(-np.angle(x), 2 * np.pi), speed, block.group_delay_s)
    else:
        lag = np.zeros(c)
    amp_m, lag_d = one_x_to_displacement(np.abs(x), lag, block.quantity, speed)
    want = amp_m * 1e6 * (np.exp(-1j * lag_d) if referenced else 1.0)
    np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-9 * float(np.max(np.abs(want), initial=0.0)) + 1e-300)


def test_block_conversion_refuses_a_speed_that_is_not_positive():
    block = AccelBlock(0, 0, 5120.0, np.full(2, 1e-3, np.float32), np.zeros((64, 2), np.int16), 100.0)
    for bad in (0.0, math.nan, math.inf):
        with pytest.raises(ValueError, match="speed"):
            block_one_x_to_displacement_um(block, np.ones(2, complex), bad, True)
