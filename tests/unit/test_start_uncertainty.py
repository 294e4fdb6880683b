"""The navigator starts in the climb as uncertain as the drift before it (session 10, issue 17).

The daemon's static estimate grows by ``climb_drift_m_s`` from lift-off; the navigator takes that
variance over (``Navigator.start_uncertainty`` -> ``PositionEstimator.widen``) and a recording
carries it (``navigator.json``) so that replay starts alike."""

from __future__ import annotations

import numpy as np
import pytest

from streetnavd.core.estimator import PositionEstimator
from streetnavd.core.geometry import CameraModel
from streetnavd.errors import InputError
from streetnavd.logs.recording import NAVIGATOR_FILE, Recording, RecordingWriter, TelemetrySample


def test_widen_raises_the_variance_to_at_least_the_given_one_and_never_lowers_it():
    est = PositionEstimator(0.0, 0.0)
    assert np.allclose(est.cov_m2, np.eye(2) * 0.25)  # the 0.5 m start sigma
    est.widen(49.0)  # 7 m: 14 s of climb at 0.5 m/s
    assert np.allclose(est.cov_m2, np.eye(2) * 49.0)
    assert est.sigma_m == pytest.approx(7.0)
    est.widen(4.0)
    assert np.allclose(est.cov_m2, np.eye(2) * 49.0)
    for bad in (0.0, -1.0, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="positive"):
            est.widen(bad)


def _recording(tmp_path, variance=None):
    cam = CameraModel.default(64, 64)
    with RecordingWriter(tmp_path, cam, with_truth=False) as w:
        w.add_frame(1.0, np.zeros((64, 64), np.uint8))
        w.add_telemetry(TelemetrySample(1.0, 0.0, 0.0, 0.0, 30.0))
        if variance is not None:
            w.set_start_variance(variance)
    return tmp_path


def test_a_recording_carries_the_start_variance(tmp_path):
    assert Recording(_recording(tmp_path / "a")).start_variance_m2 is None  # optional: older recordings
    assert Recording(_recording(tmp_path / "b", 12.5)).start_variance_m2 == 12.5


@pytest.mark.parametrize("text", ['{"start_variance_m2": -1}', '{"variance": 3}', "not json"])
def test_a_bad_navigator_file_is_refused_with_its_name(tmp_path, text):
    d = _recording(tmp_path)
    (d / NAVIGATOR_FILE).write_text(text)
    with pytest.raises(InputError, match=NAVIGATOR_FILE):
        Recording(d)
