"""Rendering: rgb_array frames drawn in Rust, human mode through pygame, RecordVideo, vector envs, the demo."""

from __future__ import annotations

import math
import pickle
import warnings

import gymnasium as gym
import numpy as np
import pytest

import oasmc_gym
from oasmc_gym import cli

ROD = np.array([204, 120, 60])


def rod_pixels(frame: np.ndarray) -> np.ndarray:
    """(row, col) of the pixels drawn in the rod colour."""
    close = np.all(np.abs(frame.astype(int) - ROD) < 10, axis=2)
    return np.argwhere(close)


def rod_angle(frame: np.ndarray, pivot: tuple[float, float]) -> float:
    """The drawn rod's angle from the pivot (screen coordinates: x right, y down), from its far end."""
    pts = rod_pixels(frame)
    d = np.hypot(pts[:, 1] - pivot[0], pts[:, 0] - pivot[1])
    far = pts[d > np.percentile(d, 90)]
    dx, dy = far[:, 1].mean() - pivot[0], far[:, 0].mean() - pivot[1]
    return math.atan2(dx, dy)  # angle from "straight down" on screen, positive toward +x


@pytest.mark.parametrize("env_id", ["OasmcPendulum-v0", "OasmcCartPole-v0"])
def test_rgb_array_frames(env_id):
    """render() returns (400, 600, 3) uint8 frames; different states give different frames; None mode warns."""
    env = gym.make(env_id, render_mode="rgb_array")
    env.reset(seed=0)
    f0 = env.render()
    assert f0.shape == (400, 600, 3) and f0.dtype == np.uint8
    for _ in range(30):
        env.step(np.array([0.7], dtype=np.float32))
    f1 = env.render()
    assert not np.array_equal(f0, f1)
    quiet = gym.make(env_id)
    quiet.reset(seed=0)
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        assert quiet.render() is None
    assert any("render_mode" in str(x.message) for x in w)


@pytest.mark.parametrize("theta", [-1.2, -0.4, 0.0, 0.5, 1.3, 2.5])
def test_pendulum_drawn_angle_follows_theta(theta):
    """The rod is drawn at θ from the downward vertical (θ > 0 to the right of the pivot)."""
    env = oasmc_gym.OasmcPendulumEnv(render_mode="rgb_array")
    env.reset(options={"state": [theta, 0.0]})
    pivot = (600 * 0.5, 400 * 0.4)
    assert rod_angle(env.render(), pivot) == pytest.approx(theta, abs=0.06)


@pytest.mark.parametrize("theta", [-1.0, -0.3, 0.0, 0.4, 1.2])
def test_cartpole_drawn_pole_follows_theta_and_cart_follows_x(theta):
    """The pole leans by θ from upright (θ > 0 toward +x) and the cart moves with x on the track."""
    env = oasmc_gym.OasmcCartPoleEnv(render_mode="rgb_array")
    for x in (-4.0, 0.0, 3.0):
        env.reset(options={"state": [x, 0.0, theta, 0.0]})
        frame = env.render()
        margin, w = 600 * 0.05, 600
        cx = w * 0.5 + x * (w - 2 * margin) / 20.0
        cart_w = w * 0.08
        top = 400 * 0.7 - cart_w * 0.55
        # Upright is "up" on screen: the angle from straight down is π − θ.
        drawn = rod_angle(frame, (cx, top))
        assert math.remainder(math.pi - drawn - theta, 2 * math.pi) == pytest.approx(0.0, abs=0.06)


def test_human_mode_draws_in_a_window(monkeypatch):
    """render_mode='human' opens a pygame window (headless SDL here) and steps at render_fps."""
    monkeypatch.setenv("SDL_VIDEODRIVER", "dummy")
    env = gym.make("OasmcPendulum-v0", render_mode="human")
    env.unwrapped.metadata["render_fps"] = 1000
    env.reset(seed=0)
    for _ in range(5):
        env.step(np.zeros(1, dtype=np.float32))
    assert env.unwrapped._window is not None
    env.close()
    assert env.unwrapped._window is None


@pytest.mark.slow
def test_record_video_writes_a_file(tmp_path):
    """gymnasium.wrappers.RecordVideo records an episode to MP4."""
    env = gym.wrappers.RecordVideo(
        gym.make("OasmcCartPole-v0", render_mode="rgb_array", max_episode_steps=40),
        str(tmp_path),
        episode_trigger=lambda e: True,
        disable_logger=True,
    )
    env.reset(seed=0)
    done = False
    while not done:
        _, _, term, trunc, _ = env.step(np.zeros(1, dtype=np.float32))
        done = term or trunc
    env.close()
    videos = list(tmp_path.glob("*.mp4"))
    assert videos and videos[0].stat().st_size > 1000


def test_vector_env_renders_each_sub_env_like_the_single_env():
    """A vector env renders one frame per sub-env, identical to the single env in the same state after the same step."""
    vec = gym.make_vec("OasmcCartPole-v0", num_envs=3, render_mode="rgb_array")
    vec.reset(seed=5)
    single = gym.make("OasmcCartPole-v0", render_mode="rgb_array")
    single.reset(seed=6)  # sub-env 1
    a = np.array([[0.1], [0.4], [-0.3]], dtype=np.float32)
    vec.step(a)
    single.step(a[1])
    frames = vec.render()
    assert len(frames) == 3 and all(f.shape == (400, 600, 3) for f in frames)
    assert np.array_equal(frames[1], single.render())
    assert not np.array_equal(frames[0], frames[1])


def test_vector_env_keeps_render_rows_only_with_a_render_mode():
    """Without a render mode the batch keeps no rows for frames (its core refuses to draw); the steps are the same,
    and a pickled copy keeps the setting."""
    plain = gym.make_vec("OasmcCartPole-v0", num_envs=3)
    drawn = gym.make_vec("OasmcCartPole-v0", num_envs=3, render_mode="rgb_array")
    assert plain.unwrapped._batch.render_rows is False and drawn.unwrapped._batch.render_rows is True
    assert plain.render() is None
    a = np.array([[0.1], [0.4], [-0.3]], dtype=np.float32)
    for env in (plain, drawn):
        env.reset(seed=5)
    for _ in range(30):
        got, want = plain.step(a), drawn.step(a)
        for x, y in zip(got[:4], want[:4], strict=True):
            assert np.array_equal(x, y)
        for key in ("t", "u", "d"):
            assert np.array_equal(got[4][key], want[4][key])
    with pytest.raises(ValueError, match="render_rows=True"):
        plain.unwrapped._batch.render(0, 60, 40, 1.0)
    for env, keep in ((plain, False), (drawn, True)):
        assert pickle.loads(pickle.dumps(env.unwrapped._batch)).render_rows is keep
    assert len(pickle.loads(pickle.dumps(drawn)).render()) == 3


def test_bad_render_modes_are_refused():
    """An unknown render mode is a ValueError naming the supported ones."""
    with pytest.raises(ValueError, match="rgb_array"):
        oasmc_gym.OasmcPendulumEnv(render_mode="ascii")
    with pytest.raises(ValueError, match="rgb_array"):
        gym.make_vec("OasmcPendulum-v0", num_envs=2, render_mode="human")


@pytest.mark.slow
def test_demo_command_writes_a_gif(tmp_path, monkeypatch):
    """`oasmc-gym demo --out x.gif` writes an animation; with a display it plays the same frames in a window."""
    out = tmp_path / "sub" / "demo.gif"
    assert (
        cli.main(["demo", "--env", "OasmcPendulum-v0", "--controller", "oasmc", "--out", str(out), "--seconds", "1"])
        == 0
    )
    data = out.read_bytes()
    assert data[:6] in (b"GIF87a", b"GIF89a") and len(data) > 1000
    shown = []
    monkeypatch.setattr(cli, "display_available", lambda environ=None: True)
    monkeypatch.setattr(cli, "show", lambda frames, fps=30, title="": shown.append(len(frames)))
    assert cli.main(["demo", "--env", "OasmcCartPole-v0", "--controller", "lqr", "--seconds", "0.2"]) == 0
    assert shown == [7]  # 0.2 s at 30 frames per second: the initial state and every 3rd of 20 steps
    with pytest.raises(SystemExit, match=r"gif or \.mp4"):
        cli.main(["demo", "--out", str(tmp_path / "demo.png"), "--seconds", "0.1"])


def test_demo_window_opens_with_a_video_driver(monkeypatch):
    """The window path runs through pygame (SDL's dummy driver stands in for a screen here)."""
    monkeypatch.setenv("SDL_VIDEODRIVER", "dummy")
    monkeypatch.setattr(cli, "display_available", lambda environ=None: True)
    assert cli.main(["demo", "--env", "OasmcCartPole-v0", "--controller", "lqr", "--seconds", "0.2"]) == 0


@pytest.mark.parametrize("env_id, controller", [("OasmcPendulum-v0", "smc"), ("OasmcCartPole-v0", "oasmc")])
def test_demo_frames_are_those_of_stepping_the_env(env_id, controller):
    """The demo draws the Rust rollout's trajectory: frame for frame what env.render() gives while
    stepping the env from Python with the same controller."""
    from oasmc_gym.control import CONTROLLERS

    frames = cli.demo_frames(env_id, controller, seconds=0.5, fps=20)
    env = gym.make(env_id, dt=0.01, render_mode="rgb_array", max_episode_steps=50)
    ctrl = CONTROLLERS[controller].from_env(env)
    obs, _ = env.reset(seed=0, options={"state": list(cli.SCENARIOS[env_id][0])})
    expected = [env.render()]
    for k in range(1, 51):
        obs, *_ = env.step(ctrl.predict(obs)[0])
        if k % 5 == 0:
            expected.append(env.render())
    assert len(frames) == len(expected) == 11
    for k, (a, b) in enumerate(zip(frames, expected, strict=True)):
        assert np.array_equal(a, b), f"frame {k} differs"


@pytest.mark.parametrize(
    "environ, expected",
    [
        ({}, False),
        ({"DISPLAY": ":0"}, True),
        ({"WAYLAND_DISPLAY": "wayland-0"}, True),
        ({"DISPLAY": ":0", "SDL_VIDEODRIVER": "dummy"}, False),
        ({"SDL_VIDEODRIVER": "offscreen"}, False),
        ({"SDL_VIDEODRIVER": "kmsdrm"}, True),
    ],
)
def test_display_available(environ, expected, monkeypatch):
    monkeypatch.setattr(cli.sys, "platform", "linux")
    assert cli.display_available(environ) is expected


@pytest.mark.slow
def test_demo_without_a_display_says_so_and_writes_a_file(tmp_path):
    """No DISPLAY, WAYLAND_DISPLAY or SDL_VIDEODRIVER: one line saying where the animation goes, the file
    there, exit 0, and no SDL `error:` line (pygame's window is never tried)."""
    import os
    import subprocess
    import sys

    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY", "SDL_VIDEODRIVER")}
    proc = subprocess.run(
        [sys.executable, "-m", "oasmc_gym.cli", "demo", "--env", "OasmcPendulum-v0", "--seconds", "0.5"],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert proc.returncode == 0, proc.stderr
    path = tmp_path / "figures" / "demo-OasmcPendulum-v0-oasmc.gif"
    assert path.read_bytes()[:6] in (b"GIF87a", b"GIF89a")
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "no display" in lines[0] and "figures/demo-OasmcPendulum-v0-oasmc.gif" in lines[0], lines
    assert "error" not in (proc.stdout + proc.stderr).lower()
    assert proc.stdout.strip() == "figures/demo-OasmcPendulum-v0-oasmc.gif"


def test_missing_pygame_names_the_extra(monkeypatch):
    """Without pygame, human rendering raises an ImportError that names the `render` extra."""
    import sys

    monkeypatch.setitem(sys.modules, "pygame", None)  # makes `import pygame` fail
    env = oasmc_gym.OasmcPendulumEnv(render_mode="human")
    with pytest.raises(ImportError, match=r"oasmc-gym\[render\]"):
        env.reset(seed=0)
