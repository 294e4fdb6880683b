"""The SIM_STATE camera stamps its truth with the instant it describes (streetnavd.onboard.camera.truth_delay)."""

from __future__ import annotations

import numpy as np
import pytest

from streetnavd.onboard.camera.truth_delay import TruthClock


def test_truth_is_stamped_with_its_batchs_attitude_time_not_its_arrival():
    rng = np.random.default_rng(0)
    clock = TruthClock()
    boot0 = 1000.0  # our clock is not the autopilot's boot clock
    errors, ages = [], []
    for k in range(3000):  # 60 s of 50 Hz batches, read by a loop 3-40 ms late (SITL: median 15)
        t_boot = 0.02 * k
        late = 0.003 + rng.exponential(0.012)
        recv_att = boot0 + t_boot + late
        clock.observe_attitude(recv_att, t_boot)
        recv_truth = recv_att + rng.uniform(0.0, 0.001)  # the same batch, the next message
        valid = clock.valid_time(recv_truth)
        errors.append(valid - (boot0 + t_boot + 0.003))  # the least-delayed message defines the mapping
        ages.append(recv_truth - valid)
    err = np.abs(np.array(errors[500:]))  # once the minimum filter has seen a fast message
    assert err.max() < 1e-3
    # its age beyond the fastest message's (the link's constant 3 ms no clock can see), not 0
    assert np.median(ages) == pytest.approx(0.012 * np.log(2) + 0.0005, abs=0.001)
    assert clock.stamped == 3000 and clock.unstamped == 0


def test_truth_without_an_attitude_of_its_batch_keeps_its_arrival_time():
    clock = TruthClock()
    assert clock.valid_time(5.0) == 5.0  # nothing heard yet
    clock.observe_attitude(10.0, 1.0)
    assert clock.valid_time(10.5) == 10.5  # half a second later: not the same batch
    assert clock.unstamped == 2
