"""`flexjoint report BAG --animate` (issue 14): a video of the run, decoded back."""

from __future__ import annotations

from pathlib import Path

import imageio_ffmpeg
import numpy as np
import pytest
from PIL import Image

from flexjoint_tools.animate import SIZE_PX, animate_bag, frame_indices
from flexjoint_tools.cli import main


@pytest.fixture(scope="module")
def bag(tmp_path_factory) -> Path:
    bag = tmp_path_factory.mktemp("anim") / "run"
    assert main(["run", "--duration", "0.6", "--bag", str(bag), "--quiet"]) == 0
    return bag


def test_report_animate_writes_a_decodable_mp4(bag, tmp_path, capsys):
    out = tmp_path / "report"
    assert main(["report", str(bag), "--out", str(out), "--animate", "--fps", "5",
                 "--speed", "0.5"]) == 0  # fmt: skip
    video = out / "animation.mp4"
    assert f"animation: {video} (7 frames at 5 fps, speed 0.5x" in capsys.readouterr().out
    reader = imageio_ffmpeg.read_frames(str(video))
    meta = next(reader)
    assert tuple(meta["size"]) == SIZE_PX and meta["fps"] == 5
    frames = [np.frombuffer(f, np.uint8).reshape(SIZE_PX[1], SIZE_PX[0], 3) for f in reader]
    assert len(frames) == 7  # 0.6 s of run at half speed, 5 frames a second: 0 .. 1.2 s
    # the arm moves: the frames differ, and each shows more than a blank background
    assert np.abs(frames[0].astype(int) - frames[-1]).sum() > 0
    assert all(f.std() > 10 for f in frames)


def test_gif_has_one_frame_per_step_of_the_chosen_speed(bag, tmp_path):
    res = animate_bag(bag, tmp_path / "a.gif", speed=2.0, fps=5)
    with Image.open(res.path) as gif:
        assert gif.format == "GIF" and gif.size == SIZE_PX
        assert gif.n_frames == res.frames == 2  # 0.6 s at 2x: video 0.3 s, frames at 0, 0.2 s


def test_frame_indices_pick_the_sample_at_or_before_each_frame_time():
    t = np.arange(0.0, 1.0005, 0.001)
    idx = frame_indices(t, speed=1.0, fps=4)
    assert idx.tolist() == [0, 250, 500, 750, 1000]
    assert frame_indices(t, speed=2.0, fps=2).tolist() == [0, 1000]
    assert frame_indices(t, speed=4.0, fps=2).tolist() == [0]


@pytest.mark.parametrize(("option", "value"), [("--speed", "0"), ("--fps", "nan")])
def test_bad_animation_options_are_refused_before_any_work(bag, tmp_path, capsys, option,
                                                           value):  # fmt: skip
    out = tmp_path / "report"
    assert main(["report", str(bag), "--out", str(out), "--animate", option, value]) == 2
    assert f"{option}: must be" in capsys.readouterr().err
    assert not out.exists()
