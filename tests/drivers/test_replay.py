"""Take replay: the frames of a real take in order, pacing, looping, noise and dropout, and the CLI's errors."""

from __future__ import annotations

import subprocess
import time

import numpy as np
import pytest

from onmodel.drivers.replay import DEFAULT_FPS, ReplayDriver
from onmodel.errors import ConfigError, InputFormatError
from onmodel.paths import bundled_takes
from onmodel.schema import ARKIT_NAMES, INDEX
from onmodel.takes import Take, read_take, write_take
from tests.drivers.helpers import ONMODEL, host_env


@pytest.fixture(scope="module")
def take() -> Take:
    return read_take(bundled_takes()[0])


def _weights(frames) -> np.ndarray:
    return np.array([[f.values[n] for n in ARKIT_NAMES] for f in frames], np.float32)


def test_plays_a_real_take_frame_for_frame(take):
    with ReplayDriver(take.weights, take.fps, rate=0) as d:
        played = _weights(d)
    np.testing.assert_array_equal(played, take.weights)
    assert set(ReplayDriver.channels) == set(ARKIT_NAMES)


def test_loop_wraps_around(take):
    with ReplayDriver(take.weights[:10], rate=0, loop=True) as d:
        frames = [d.read() for _ in range(25)]
    np.testing.assert_array_equal(_weights(frames), np.concatenate([take.weights[:10]] * 3)[:25])


def test_paced_at_fps_times_rate_never_faster(take):
    d = ReplayDriver(take.weights[:31], fps=60, rate=5)  # 300 frames per second
    assert d.rate_hz == 300
    with d:
        t0 = time.monotonic()
        frames = list(d)
        elapsed = time.monotonic() - t0
    assert len(frames) == 31
    assert elapsed >= 30 / 300 * 0.95
    stamps = np.diff([f.t_capture_ns for f in frames]) / 1e9
    assert stamps.mean() >= 1 / 300 * 0.9


def test_read_timeout_returns_none_before_the_next_frame_is_due(take):
    with ReplayDriver(take.weights[:5], fps=2) as d:
        assert d.read(timeout=0) is not None  # frame 0 is due at once
        assert d.read(timeout=0.01) is None  # frame 1 in half a second
        assert d.poll() is None


def test_noise_is_gaussian_clipped_and_seeded(take):
    n = 2000
    flat = np.full((n, 52), 0.5, np.float32)
    with ReplayDriver(flat, rate=0, noise=0.05, seed=7) as d:
        noisy = _weights(d)
    with ReplayDriver(flat, rate=0, noise=0.05, seed=7) as d:
        again = _weights(d)
    np.testing.assert_array_equal(noisy, again)
    assert abs((noisy - 0.5).std() - 0.05) < 0.003 and abs((noisy - 0.5).mean()) < 0.003
    with ReplayDriver(take.weights, rate=0, noise=0.3, seed=1) as d:
        wild = _weights(d)
    assert wild.min() == 0.0 and wild.max() == 1.0  # clipped, not wrapped or dropped
    assert np.abs(wild - take.weights).mean() > 0.1


def test_dropout_loses_about_p_of_the_frames_in_order(take):
    n = len(take.weights)
    with ReplayDriver(take.weights, rate=0, dropout=0.25, seed=3) as d:
        kept = _weights(d)
    # binomial(4030, 0.75): mean 3022, sd 27; 6 sd either way
    assert abs(len(kept) - 0.75 * n) < 6 * np.sqrt(n * 0.25 * 0.75)
    # what survives is a subsequence of the take: each kept frame is a later take frame
    pos = -1
    for row in kept:
        pos = next((i for i in range(pos + 1, n) if np.array_equal(take.weights[i], row)), n)
        assert pos < n, "a kept frame is not a later frame of the take"


def test_bad_options_are_refused():
    w = np.zeros((3, 52))
    for kwargs in ({"rate": -1}, {"noise": -0.1}, {"dropout": 1.0}, {"fps": 0}):
        with pytest.raises(ValueError):
            ReplayDriver(w, **kwargs)
    with pytest.raises(ValueError, match="shape"):
        ReplayDriver(np.zeros((3, 51)))


def test_plain_arkit_take_without_time_uses_the_default_rate(tmp_path, take):
    path = tmp_path / "plain.csv"
    write_take(path, Take(weights=take.weights[:20], format="arkit"))
    import argparse

    parser = argparse.ArgumentParser()
    ReplayDriver.add_arguments(parser)
    d = ReplayDriver.from_args(parser.parse_args([str(path)]))
    assert d.fps == DEFAULT_FPS
    d = ReplayDriver.from_args(parser.parse_args([str(path), "--fps", "25", "--rate", "2"]))
    assert d.rate_hz == 50
    with d:
        assert d.poll().values["jawOpen"] == pytest.approx(float(take.weights[0, INDEX["jawOpen"]]))


def test_cli_errors_name_the_file(tmp_path):
    bad = tmp_path / "bad.csv"
    bad.write_text("jawOpen,eyeBlinkLeft\n0.1,zero\n")
    for args, needle in ((["nosuch.csv"], "nosuch.csv"), ([str(bad)], "bad.csv"),
                         ([str(bundled_takes()[0]), "--dropout", "2"], "dropout")):
        out = subprocess.run([ONMODEL, "drive", "replay", *args, "--control", ""], capture_output=True, text=True,
                             timeout=60, env=host_env())
        assert out.returncode == 2, out.stderr
        assert needle in out.stderr and "Traceback" not in out.stderr


def _replay_args(*args: str):
    import argparse

    parser = argparse.ArgumentParser()
    ReplayDriver.add_arguments(parser)
    return parser.parse_args(list(args))


def test_a_bundled_take_is_found_by_name_from_any_directory(tmp_path, monkeypatch, take):
    monkeypatch.chdir(tmp_path)
    first = bundled_takes()[0]
    for name in (first.stem, first.name):
        np.testing.assert_array_equal(ReplayDriver.from_args(_replay_args(name)).weights, take.weights)
    local = tmp_path / f"{first.stem}.csv"  # a file in the working directory wins over the bundled take
    write_take(local, Take(weights=take.weights[:7], format="arkit"))
    assert len(ReplayDriver.from_args(_replay_args(local.name)).weights) == 7
    with pytest.raises(InputFormatError, match=r"nosuch: no such file, nor a bundled take of that name "
                                               r"\(bundled: alex_rom_3, alex_rom_4\)"):
        ReplayDriver.from_args(_replay_args("nosuch"))
    with pytest.raises(ConfigError, match="name a take"):
        ReplayDriver.from_args(_replay_args())


def test_list_takes_prints_the_bundled_takes(tmp_path):
    out = subprocess.run([ONMODEL, "drive", "replay", "--list-takes"], capture_output=True, text=True, timeout=60,
                         env=host_env(), cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    assert out.stdout.splitlines() == [f"{p.stem}  {p}" for p in bundled_takes()]


def test_the_cli_says_what_it_publishes_where(tmp_path):
    endpoint = f"ipc://{tmp_path}/in.sock"
    out = subprocess.run([ONMODEL, "drive", "replay", bundled_takes()[0].stem, "--fps", "500", "--rate", "2",
                          "--max-rate", "100", "--input", endpoint, "--control", "", "--source-id", "cam"],
                         capture_output=True, text=True, timeout=120, env=host_env(), cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    assert out.stderr.splitlines()[0] == (f"onmodel drive replay: publishing 52 channels as 'cam' to {endpoint} "
                                          "(1000 Hz, at most 100 Hz)")


def test_a_live_link_take_plays_its_eye_angles_as_the_pose_and_zero_head_as_no_head_turn():
    take = read_take(bundled_takes()[0])
    assert take.angles is not None and not take.angles[:, :3].any() and take.angles[:, 3:].any()
    driver = ReplayDriver.from_args(_replay_args(str(bundled_takes()[0]), "--rate", "0"))
    with driver as d:
        frames = list(d)
    assert len(frames) == take.n_frames and all(f.pose is not None for f in frames)
    for f, angles in zip(frames[::50], take.angles[::50], strict=True):
        assert f.pose is not None
        assert f.pose.head_rotation == pytest.approx((0.0, 0.0, 0.0, 1.0))
        (ly, lp, lr), (ry, rp, rr) = f.pose.eye_euler()
        # onmodel's yaw and roll are the app's mirrored, pitch agrees (onmodel.livelink_pose)
        np.testing.assert_allclose([ly, lp, lr, ry, rp, rr], angles[3:] * [-1, 1, -1, -1, 1, -1], atol=1e-6)


def test_a_take_without_angle_columns_plays_without_a_pose(tmp_path, take):
    plain = tmp_path / "plain.csv"
    write_take(plain, Take(weights=take.weights[:20], format="arkit"))
    assert read_take(plain).angles is None
    with ReplayDriver.from_args(_replay_args(str(plain), "--rate", "0")) as d:
        assert all(f.pose is None for f in d)
