"""Top-down frames (render_mode="rgb_array") and the GIF of `gitsr render`."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from gitsr.envs import Departure
from gitsr.envs.rendering import VEHICLE_COLOURS


def colour_count(frame, colour):
    return int(np.all(frame == np.array(colour, np.uint8), axis=-1).sum())


def test_frame_shows_vehicles_in_their_colours_where_they_are(make_env):
    env = make_env(n_cavs=2, n_hdvs=1, cav_exits=(1, 2), render_mode="rgb_array")
    env.reset(seed=0, options={"departures": [Departure("cav", 0, lane=0, x=100.0), Departure("cav", 1, lane=2, x=300.0),
                                              Departure("hdv", 0, lane=1, x=50.0)]})
    frame = env.render()
    assert frame.ndim == 3 and frame.shape[2] == 3 and frame.dtype == np.uint8
    import sumolib

    net = sumolib.net.readNet(str(env.network.net_file))

    def y(lane):  # the lane's centre line, from the network file
        return net.getLane(f"main0_{lane}").getShape()[0][1]

    for x, lane, colour in ((100.0, 0, VEHICLE_COLOURS[1]), (300.0, 2, VEHICLE_COLOURS[2]),
                            (50.0, 1, VEHICLE_COLOURS["hdv"])):
        px, py = env.renderer.to_pixels(x - 2.5, y(lane))  # the middle of the car
        assert tuple(frame[int(py), int(px)]) == colour
    assert colour_count(frame, VEHICLE_COLOURS[1]) > 20 and colour_count(frame, VEHICLE_COLOURS[2]) > 20


def test_collisions_are_marked(make_env):
    env = make_env(n_cavs=2, n_hdvs=0, cav_exits=(1, 2), render_mode="rgb_array")
    env.reset(seed=0, options={"departures": [Departure("cav", 0, lane=0, x=50.0), Departure("cav", 1, lane=1, x=50.0)]})
    assert colour_count(env.render(), (220, 30, 30)) == 0
    env.step([1, 4])  # CAV 0 changes left into CAV 1
    assert colour_count(env.render(), (220, 30, 30)) > 10


def test_render_without_mode_returns_none(make_env):
    env = make_env()
    env.reset(seed=0)
    with pytest.warns(UserWarning, match="rgb_array"):
        assert env.render() is None


def test_gitsr_render_writes_one_frame_per_step(tmp_path):
    out = tmp_path / "ep.gif"
    proc = subprocess.run([sys.executable, "-m", "gitsr.cli", "render", "--policy", "random", "--seed", "2",
                           "--output", str(out)], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    result = json.loads(proc.stdout)
    with Image.open(out) as gif:
        assert gif.n_frames == result["frames"] == result["steps"] + 1 > 1
    assert out.stat().st_size > 1000
    bad = subprocess.run([sys.executable, "-m", "gitsr.cli", "render", "--policy", "random", "--output",
                          str(tmp_path / "ep.avi")], capture_output=True, text=True, timeout=300)
    assert bad.returncode == 2 and ".gif or .mp4" in bad.stderr


def test_gitsr_render_writes_an_mp4_with_one_frame_per_step(tmp_path):
    import imageio_ffmpeg

    out = tmp_path / "ep.mp4"
    proc = subprocess.run([sys.executable, "-m", "gitsr.cli", "render", "--policy", "random", "--seed", "2",
                           "--output", str(out)], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    result = json.loads(proc.stdout)
    reader = imageio_ffmpeg.read_frames(str(out))
    meta = reader.__next__()
    frames = [np.frombuffer(f, np.uint8) for f in reader]
    assert meta["codec"] == "h264" and meta["fps"] == 2.0
    assert len(frames) == result["frames"] == result["steps"] + 1 > 1
    w, h = meta["size"]
    assert w % 2 == 0 and h % 2 == 0 and frames[0].size == w * h * 3
    assert frames[0].reshape(h, w, 3).std() > 5  # a picture (road, vehicles), not a blank frame


def test_write_video_pads_odd_frames_and_keeps_their_content(tmp_path):
    import imageio_ffmpeg

    from gitsr.evaluation import write_video

    rng = np.random.default_rng(0)
    frames = [np.kron(rng.integers(0, 255, (5, 7, 3)), np.ones((10, 10, 1))).astype(np.uint8)[:49, :69]
              for _ in range(4)]
    write_video(str(tmp_path / "v.mp4"), frames, fps=2)
    reader = imageio_ffmpeg.read_frames(str(tmp_path / "v.mp4"))
    meta = reader.__next__()
    assert meta["size"] == (70, 50)
    got = [np.frombuffer(f, np.uint8).reshape(50, 70, 3) for f in reader]
    assert len(got) == 4
    err = np.abs(got[2][:49, :69].astype(int) - frames[2]).mean()
    assert err < 12  # lossy H.264 of 10-pixel blocks: close, and far from a wrong frame
    assert np.abs(got[2][:49, :69].astype(int) - frames[1]).mean() > 4 * err


def test_render_logs_the_video_to_an_offline_wandb_run(tmp_path):
    env = {k: v for k, v in os.environ.items() if k != "WANDB_MODE"}  # conftest disables W&B elsewhere
    proc = subprocess.run([sys.executable, "-m", "gitsr.cli", "render", "--policy", "sumo", "--seed", "1",
                           "--output", "ep.gif", "--wandb"], capture_output=True, text=True, timeout=300,
                          cwd=tmp_path, env=env)
    assert proc.returncode == 0, proc.stderr[-2000:]
    run = Path(json.loads(proc.stdout[proc.stdout.index("{"):])["wandb_run"])
    if not run.is_absolute():
        run = tmp_path / run
    videos = list(run.glob("files/media/videos/*.gif"))
    assert len(videos) == 1 and videos[0].stat().st_size == (tmp_path / "ep.gif").stat().st_size


def test_render_logs_an_mp4_to_wandb(tmp_path):
    env = {k: v for k, v in os.environ.items() if k != "WANDB_MODE"}
    proc = subprocess.run([sys.executable, "-m", "gitsr.cli", "render", "--policy", "sumo", "--seed", "1",
                           "--output", "ep.mp4", "--wandb"], capture_output=True, text=True, timeout=300,
                          cwd=tmp_path, env=env)
    assert proc.returncode == 0, proc.stderr[-2000:]
    run = Path(json.loads(proc.stdout[proc.stdout.index("{"):])["wandb_run"])
    run = run if run.is_absolute() else tmp_path / run
    videos = list(run.glob("files/media/videos/*.mp4"))
    assert len(videos) == 1 and videos[0].stat().st_size == (tmp_path / "ep.mp4").stat().st_size
