"""Frame sources: a real video file through OpenCV, an image folder, the newest-frame slot."""

from __future__ import annotations

import time

import cv2
import numpy as np
import pytest

from streetnavd.errors import InputError
from streetnavd.onboard.camera.sources import FolderSource, Frame, LatestSlot, OpenCvSource


def _frames(n: int, w: int = 96, h: int = 64) -> list[np.ndarray]:
    out = []
    for k in range(n):
        img = np.zeros((h, w, 3), np.uint8)
        cv2.rectangle(img, (4 * k, 10), (4 * k + 12, 30), (255, 255, 255), -1)  # a moving bright box
        out.append(img)
    return out


def test_video_file_through_opencv_plays_every_frame_latest_wins(tmp_path):
    path = tmp_path / "clip.avi"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 50.0, (96, 64))
    assert writer.isOpened()
    for f in _frames(15):
        writer.write(f)
    writer.release()
    src = OpenCvSource(str(path))
    got = []
    deadline = time.monotonic() + 5.0
    while src.alive and time.monotonic() < deadline:
        f = src.latest()
        if f is not None:
            got.append(f)
        time.sleep(0.002)
    src.close()
    assert src.frames_read == 15
    assert got and got[-1].index == 14
    assert got[0].image.ndim == 2  # handed over as grey
    # The box moved 4 px per frame: the last frame's box starts at x = 56.
    cols = np.flatnonzero(got[-1].image[20] > 128)
    assert abs(int(cols.min()) - 56) <= 2


def test_missing_device_is_a_clear_error():
    with pytest.raises(InputError, match="cannot open"):
        OpenCvSource("/dev/does-not-exist-video9")


def test_folder_source_skips_truncated_images(tmp_path):
    for k, f in enumerate(_frames(4)):
        cv2.imwrite(str(tmp_path / f"{k:03d}.png"), f)
    (tmp_path / "002.png").write_bytes((tmp_path / "002.png").read_bytes()[:40])  # truncated
    src = FolderSource(tmp_path)
    frames = [src.latest() for _ in range(4)]
    assert [f.index if f else None for f in frames] == [0, 1, None, 3]
    assert src.errors == 1
    assert src.latest() is None and not src.alive


def test_latest_slot_drops_old_frames_and_counts_them():
    slot = LatestSlot()
    for k in range(5):
        slot.put(Frame(np.zeros((2, 2), np.uint8), float(k), k))
    f = slot.take()
    assert f.index == 4 and slot.dropped == 4
    assert slot.take() is None
