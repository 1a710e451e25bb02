"""keyframe_lfd.sim.video.save_video, read back with Pillow (an independent reader)."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_array_equal
from PIL import Image, ImageSequence

from keyframe_lfd.sim.video import save_video


@pytest.mark.parametrize("fps", [4.0, 20.0])
def test_a_gif_plays_at_its_frame_rate(tmp_path, fps):
    frames = [np.full((6, 8, 3), 40 * i, dtype=np.uint8) for i in range(5)]
    path = save_video(frames, tmp_path / "v.gif", fps=fps)
    with Image.open(path) as gif:
        read = list(ImageSequence.Iterator(gif))
        assert len(read) == 5 and gif.size == (8, 6)
        durations = []
        for frame in read:
            durations.append(frame.info["duration"])
        assert durations == [pytest.approx(1000.0 / fps, abs=1)] * 5  # GIF's unit: ms
        assert gif.info["loop"] == 0
    with Image.open(path) as gif:
        gif.seek(3)
        assert_array_equal(np.asarray(gif.convert("RGB")), frames[3])


def test_no_frames_or_another_format_is_refused(tmp_path):
    with pytest.raises(ValueError, match="at least one frame"):
        save_video([], tmp_path / "v.gif")
    with pytest.raises(ValueError, match=r"a \.gif or \.mp4 path"):
        save_video([np.zeros((2, 2, 3), np.uint8)], tmp_path / "v.png")
    assert not any(tmp_path.iterdir())
