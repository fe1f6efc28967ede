"""``render_mode="rgb_array"``: what a frame shows, measured in its pixels."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

from nsmooth import controllers
from nsmooth_envs.plants import get_plant
from nsmooth_envs.render import COLORS, HEIGHT, PLANT_WIDTH, WIDTH, draw_frame
from nsmooth_envs.task import INFO, INFO_SLICES


def _pixels(frame: np.ndarray, color, region=np.s_[:, :]) -> int:
    return int(np.all(frame[region] == np.array(color, dtype=np.uint8), axis=-1).sum())


def _info_row(e, upper, lower) -> np.ndarray:
    row = np.zeros(INFO.size)
    row[INFO_SLICES["tracking_error"]] = e
    row[INFO_SLICES["funnel_upper"]], row[INFO_SLICES["funnel_lower"]] = upper, lower
    row[INFO_SLICES["xi"]] = np.where(np.asarray(e) >= 0, np.asarray(e) / upper, np.asarray(e) / lower)
    return row


def _funnel_rows(frame: np.ndarray, joint: int) -> int:
    """Rows of the funnel's colour in the middle column of joint ``joint``'s bar."""
    x = PLANT_WIDTH + 45 + 90 * joint
    return _pixels(frame, COLORS["funnel"], np.s_[:, x])


def test_frames_are_rgb_uint8_from_both_envs(env_id):
    env = gym.make(env_id, render_mode="rgb_array")
    env.reset(seed=0)
    venv = gym.make_vec(env_id, 3, render_mode="rgb_array")
    venv.reset(seed=0)
    frames = venv.render()
    assert isinstance(frames, tuple) and len(frames) == 3  # Gymnasium 1.x: one frame per env
    for frame in (env.render(), *frames):
        assert frame.shape == (HEIGHT, WIDTH, 3) and frame.dtype == np.uint8
    assert np.array_equal(env.render(), frames[0])  # env 0 of the vector env is seeded 0, as env is


def test_the_funnel_bar_shrinks_over_the_episode_on_a_fixed_scale():
    """BLF-CESN-WO holds the funnel; at t = 9 s the funnel is ~1/60 of its initial span, and so
    is its bar (a scale fitted to each frame would draw both about as high)."""
    env = gym.make("BLFPendulum-v0", dt=0.002, render_mode="rgb_array")
    ctrl = controllers.make("BLF-CESN-WO", env)
    obs, _ = env.reset(seed=0)
    first, state = env.render(), None
    for k in range(4500):
        action, state = ctrl.predict(obs, state=state, episode_start=k == 0)
        obs, *_ = env.step(action)
    late = env.render()
    for joint in range(2):
        start, end = _funnel_rows(first, joint), _funnel_rows(late, joint)
        assert start > 100 and 1 <= end <= start / 20, (joint, start, end)


def test_the_reference_pose_is_a_ghost_that_shows_only_when_the_error_is_not_zero():
    plant = get_plant("pendulum")
    params, q = plant.params_cls(), np.array([0.4, -0.3])
    link, background = COLORS["link"], COLORS["background"]
    ghost = tuple(int(round(0.3 * c + 0.7 * b)) for c, b in zip(link, background, strict=True))  # 30 % opaque
    on_target = draw_frame(plant, params, q, _info_row([0.0, 0.0], [0.5, 0.5], [-0.1, -0.1]), 1.0)
    off_target = draw_frame(plant, params, q, _info_row([0.3, -0.2], [0.5, 0.5], [-0.3, -0.3]), 1.0)
    assert _pixels(on_target, ghost, np.s_[:, :PLANT_WIDTH]) == 0  # under the links
    assert _pixels(off_target, ghost, np.s_[:, :PLANT_WIDTH]) > 300


def test_the_time_bar_fills_as_the_episode_goes_not_as_ten_seconds_go():
    plant = get_plant("scorbot")
    for t, seconds in ((2.0, 5.0), (0.75, 3.0), (5.0, 5.0)):
        frame = draw_frame(plant, plant.params_cls(), np.zeros(2), None, t, episode_seconds=seconds)
        filled = _pixels(frame, COLORS["time"], np.s_[HEIGHT - 3, :])
        assert abs(filled - t / seconds * WIDTH) <= 1, (t, seconds, filled)
    env = gym.make("BLFScorbot-v0", dt=0.01, episode_seconds=2.5, render_mode="rgb_array")
    pid = controllers.make("PID", env)
    obs, _ = env.reset(seed=0)
    for _ in range(50):
        obs, *_ = env.step(pid.predict(obs)[0])
    assert abs(_pixels(env.render(), COLORS["time"], np.s_[HEIGHT - 3, :]) - 0.2 * WIDTH) <= 1


def test_video_frames_come_at_the_video_rate_and_record_with_record_video(tmp_path):
    """VideoFrames: a frame at each reset and every 1 / fps s of episode time (the last step's
    too), handed out once each; RecordVideo writes them as a video of that rate."""
    from nsmooth_envs.wrappers import VideoFrames

    env = VideoFrames(gym.make("BLFScorbot-v0", render_mode="rgb_array", episode_seconds=0.41), fps=50)
    assert env.metadata["render_fps"] == 50 and env.stride == 20 and env.render_mode == "rgb_array_list"
    env.reset(seed=0)
    counts = [len(env.render())]
    done = False
    while not done:
        _, _, terminated, truncated, _ = env.step(np.zeros(2))
        counts.append(len(env.render()))
        done = terminated or truncated
    assert counts[0] == 1 and sum(counts) == 1 + 20 + 1  # the reset, steps 20, 40, ..., 400, step 410
    assert [k for k, c in enumerate(counts) if c] == [0, *range(20, 401, 20), 410]
    with pytest.raises(ValueError, match="render_mode='rgb_array'"):
        VideoFrames(gym.make("BLFScorbot-v0"), fps=50)
    with pytest.raises(ValueError, match="fps"):
        VideoFrames(gym.make("BLFScorbot-v0", render_mode="rgb_array"), fps=0)
    moviepy = pytest.importorskip("moviepy")
    recorder = gym.wrappers.RecordVideo(
        VideoFrames(gym.make("BLFScorbot-v0", render_mode="rgb_array", episode_seconds=0.4), fps=25),
        str(tmp_path),
    )
    recorder.reset(seed=0)
    for _ in range(400):
        recorder.step(np.zeros(2))
    assert len(recorder.recorded_frames) == 11  # the reset and every 40 steps
    recorder.close()
    clip = moviepy.VideoFileClip(str(next(tmp_path.glob("*.mp4"))))
    assert clip.fps == 25 and 0.4 <= clip.duration <= 0.44  # (moviepy reads the last frame's end as 0.4)
