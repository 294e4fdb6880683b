"""The fake EKF learns its x/y gyro bias and levels its tilt on the ground as ArduCopter SITL's EKF3 did
(flight f1: the daemon's own estimates replayed open loop through the fake, SITL's XKV1 variances beside;
``tools/fit_ekf.py``). Reads ../shared/data/sitl; skipped without it."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
DATA = ROOT.parent / "shared" / "data" / "sitl"
F1 = DATA / "f1-shipped"

pytestmark = pytest.mark.skipif(not (F1 / "dataflash.BIN.gz").is_file() or not (F1 / "mavlink.tlog.gz").is_file(),
                                reason=f"ArduCopter SITL flight f1 not found under {F1}")


@pytest.fixture(scope="module")
def fit_ekf():
    sys.path.insert(0, str(ROOT / "tools"))
    try:
        import fit_ekf
    finally:
        sys.path.pop(0)
    return fit_ekf


def test_the_gyro_bias_and_tilt_are_learnt_on_the_ground_as_ekf3_learns_them(fit_ekf):
    from streetnavd.sim.autopilot_ekf import EkfConfig

    sitl = fit_ekf.sitl_alignment(F1 / "dataflash.BIN.gz")
    fake = fit_ekf.fake_alignment(fit_ekf.load_tlog_flight(F1 / "mavlink.tlog.gz"), EkfConfig())
    assert sitl is not None and sitl["arm_after_ext_s"] == pytest.approx(18.4, abs=0.2)
    # Measured: gyro bias sd 2.50 / 1.35 / 0.17 / 0.06 / 0.04 deg/s against SITL's 2.47 / 1.43 / 0.23 / 0.07
    # / 0.04 at +0.2 / 4 / 9 / 14 / 18 s; in flight 0.033 against 0.035. Within 35 % at each time.
    for f, s in zip(fake["gyro_bias_sd"], sitl["gyro_bias_sd"], strict=True):
        assert f == pytest.approx(s, rel=0.35), (fake["gyro_bias_sd"], sitl["gyro_bias_sd"])
    assert fake["flight"][0] == pytest.approx(sitl["flight"][0], rel=0.2)
    # The tilt sd once the bias is learnt (from +9 s; at the start the fake's is EKF3's 0.1 rad of
    # CovarianceInit, SITL's already smaller): 0.85 / 0.40 / 0.32, flight 0.30 deg; SITL 1.02 / 0.44 / 0.33, 0.31.
    for f, s in zip(fake["tilt_sd"][2:], sitl["tilt_sd"][2:], strict=True):
        assert f == pytest.approx(s, rel=0.25), (fake["tilt_sd"], sitl["tilt_sd"])
    assert fake["flight"][1] == pytest.approx(sitl["flight"][1], rel=0.2)
