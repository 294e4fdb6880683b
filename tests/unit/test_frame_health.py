"""FrameHealth: black, saturated, wrong-sized and frozen frames against a noise-aware repeat test."""

from __future__ import annotations

import numpy as np
import pytest

from streetnavd.errors import InputError
from streetnavd.onboard.camera.health import FrameHealth, FrameHealthConfig
from streetnavd.onboard.camera.sources import Frame
from streetnavd.sim.camera_faults import CameraFault, FaultyCameraSource, parse_camera_fault

W, H = 120, 90


def scene(seed: int = 0, mean: float = 120.0, spread: float = 60.0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return np.clip(rng.normal(mean, spread, (H, W)), 0, 255).astype(np.float32)


def exposure(base: np.ndarray, rng: np.random.Generator, noise_dn: float) -> np.ndarray:
    return np.clip(base + rng.normal(0.0, noise_dn, base.shape), 0, 255).astype(np.uint8)


def test_a_static_scene_with_sensor_noise_is_not_frozen():
    """Hovering over the same ground: every frame differs by the noise (~2 DN), none is a repeat."""
    health = FrameHealth(W, H)
    base, rng = scene(), np.random.default_rng(1)
    verdicts = [health.check(exposure(base, rng, noise_dn=1.0)) for _ in range(200)]
    assert all(v.usable for v in verdicts)
    mads = [v.mad_dn for v in verdicts[1:]]
    assert min(mads) > 0.9 and max(mads) < 1.5  # E|N(0, 2 sigma^2)| = 1.13 sigma with sigma = 1


def test_a_static_rendered_city_frame_is_not_frozen(world0):
    """The simulator's own sensor model (read noise 2 DN + shot noise) at hover: far above the threshold."""
    from streetnavd.core.geometry import CameraModel, Pose
    from streetnavd.sim.render import Renderer

    camera = CameraModel.default(160, 120)
    renderer = Renderer(world0, camera, seed=5)
    pose = Pose(20.0, -10.0, -100.0, 0.0, 0.0, 0.3)
    health = FrameHealth(160, 120)
    verdicts = [health.check(renderer.render(pose, t_s=0.05 * k)) for k in range(10)]
    assert all(v.usable for v in verdicts), [v.status for v in verdicts]
    assert min(v.mad_dn for v in verdicts[1:]) > 4 * health.config.frozen_mad_dn


def test_identical_bytes_repeat_then_frozen_after_n_frames():
    health = FrameHealth(W, H, FrameHealthConfig(frozen_frames=4))
    img = exposure(scene(), np.random.default_rng(2), 2.0)
    statuses = [health.check(img.copy()).status for _ in range(7)]
    assert statuses == ["ok", "repeat", "repeat", "repeat", "frozen", "frozen", "frozen"]
    # A fresh exposure ends it at once.
    v = health.check(exposure(scene(), np.random.default_rng(3), 2.0))
    assert v.usable and v.repeats == 0


def test_nearly_identical_frames_are_repeats():
    """A stuck frame re-encoded: +-1 grey level on 10% of the pixels (MAD 0.07) is still the same frame."""
    health = FrameHealth(W, H)
    img = exposure(scene(), np.random.default_rng(4), 2.0)
    rng = np.random.default_rng(5)
    out = [health.check(img)]
    for _ in range(6):
        jitter = rng.integers(-1, 2, img.shape) * (rng.random(img.shape) < 0.1)
        out.append(health.check(np.clip(img.astype(int) + jitter, 0, 255).astype(np.uint8)))
    assert [v.status for v in out] == ["ok", "repeat", "repeat", "repeat", "repeat", "frozen", "frozen"]
    assert all(v.mad_dn < 0.2 for v in out[1:])


@pytest.mark.parametrize(("image", "status"), [
    (np.zeros((H, W), np.uint8), "black"),
    (np.random.default_rng(0).integers(0, 12, (H, W), dtype=np.uint8), "black"),  # lens cap + dark noise
    (np.full((H, W), 255, np.uint8), "saturated"),
    (np.random.default_rng(0).integers(252, 256, (H, W), dtype=np.uint8), "saturated"),
    (np.zeros((H // 2, W // 2), np.uint8) + 100, "wrong_size"),
    (np.zeros((H, W, 3), np.uint8), "bad_format"),
    (np.zeros((H, W), np.float32), "bad_format"),
])
def test_broken_frames(image, status):
    assert FrameHealth(W, H).check(image).status == status


def test_dark_or_bright_scenes_with_structure_are_fine():
    rng = np.random.default_rng(6)
    dusk = np.clip(scene(mean=25.0, spread=15.0) + rng.normal(0, 2, (H, W)), 0, 255).astype(np.uint8)
    snow = np.clip(scene(mean=235.0, spread=15.0) + rng.normal(0, 2, (H, W)), 0, 255).astype(np.uint8)
    health = FrameHealth(W, H)
    assert health.check(dusk).usable
    assert health.check(snow).usable
    # A sun glare over a third of the picture is not a saturated frame either.
    glare = dusk.copy()
    glare[:, : W // 3] = 255
    assert health.check(glare).usable
    assert health.counts == {"ok": 3}


def test_faulty_source_applies_its_windows():
    class Steady:
        def __init__(self):
            self.k = 0

        def latest(self):
            self.k += 1
            rng = np.random.default_rng(self.k)
            return Frame(rng.integers(30, 220, (H, W), dtype=np.uint8), 0.1 * self.k, self.k)

    src = FaultyCameraSource(Steady(), [CameraFault("freeze", 0.35, 0.65), CameraFault("stop", 0.85, 1.05),
                                        CameraFault("resize", 1.15)])
    frames = [src.latest() for _ in range(12)]
    good = frames[2]  # t=0.3, the last good frame before the freeze
    assert all(np.array_equal(f.image, good.image) for f in frames[3:6])  # t=0.4..0.6 frozen
    assert frames[6].t_s == pytest.approx(0.7) and not np.array_equal(frames[6].image, good.image)
    assert frames[8] is None and frames[9] is None  # t=0.9, 1.0 stopped
    assert frames[11].image.shape == (H // 2, W // 2)
    assert src.applied == {"freeze": 3, "stop": 2, "resize": 1}


def test_parse_camera_fault():
    assert parse_camera_fault("12-15:freeze") == CameraFault("freeze", 12.0, 15.0)
    assert parse_camera_fault("3:black").end_s == float("inf")
    for bad in ("12:explode", "x:black", "5-2:black", "black"):
        with pytest.raises(InputError, match="camera fault"):
            parse_camera_fault(bad)
