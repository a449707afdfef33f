"""The take timeline: a take's distance curve, worst frames and frames (in-process), then its messages against a
real studio, daemon and refinement service: open, scrub, pin, export equal to the real `onmodel project`, errors in
words, and recording the live stream to a take that reads back."""

from __future__ import annotations

import asyncio
import os
import shlex
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from onmodel.paths import bundled_takes
from onmodel.projector.manifold import Manifold
from onmodel.takes import read_take
from onmodel.viewer.studio.protocol import MessageError
from onmodel.viewer.studio.timeline import CURVE_POINTS, MAX_FRAMES_PER_REQUEST, Fix, TakeSession
from tests.viewer.studio.helpers import ENV, Studio
from tests.viewer.studio.test_server import page

TAKE = bundled_takes()[0]


@pytest.fixture(scope="module")
def session() -> TakeSession:
    return TakeSession(read_take(TAKE), TAKE.stem, Manifold.load())


def test_the_curve_keeps_every_spike_of_a_long_take(session: TakeSession) -> None:
    curve = session.curve()
    starts = curve["starts"]
    assert len(starts) == CURVE_POINTS < session.n and starts[0] == 0
    for i, region in enumerate(session.manifold.regions):
        raw = np.asarray(curve["raw"][region])
        assert raw.max() == pytest.approx(session.before[:, i].max(), abs=1e-4)
        worst = int(np.argmax(session.before[:, i]))
        assert raw[np.searchsorted(starts, worst, side="right") - 1] == pytest.approx(session.before[worst, i],
                                                                                      abs=1e-4)
    short = session.curve(points=10_000)
    assert short["starts"] == list(range(session.n))  # fewer frames than points: every frame


def test_worst_frames_are_the_furthest_off_and_apart(session: TakeSession) -> None:
    worst = session.worst()
    score = (session.before / session.band).max(axis=1)
    assert worst[0]["frame"] == int(np.argmax(score))
    assert [w["score"] for w in worst] == sorted((w["score"] for w in worst), reverse=True)
    frames = [w["frame"] for w in worst]
    assert min(abs(a - b) for a in frames for b in frames if a != b) >= round(session.fps)


def test_frames_on_demand_and_out_of_range_in_words(session: TakeSession) -> None:
    got = session.frames(session.n - 3, 50)
    assert [f["frame"] for f in got] == [session.n - 3, session.n - 2, session.n - 1]
    np.testing.assert_allclose(got[0]["raw"], session.take.weights[session.n - 3], atol=1e-4)
    assert len(session.frames(0, 10_000)) == MAX_FRAMES_PER_REQUEST
    with pytest.raises(MessageError, match=rf"frame {session.n} is out of range \(the take has {session.n} frames"):
        session.frames(session.n, 1)


def test_fixes_are_the_pins_onmodel_project_takes(session: TakeSession) -> None:
    fixes = [Fix(10, 20, {"jawOpen": 0.25}), Fix(15, 15, {"jawOpen": 0.75, "mouthClose": 0.5})]
    assert session.pins(fixes)[0].frames == (10, 20)
    try:
        session.refix(fixes)
        assert session.command().endswith("--pin jawOpen=0.25@10-20 --pin jawOpen=0.75@15 --pin mouthClose=0.5@15")
        assert session.corrected[15, 17] == np.float32(0.75) and session.corrected[16, 17] == np.float32(0.25)
    finally:
        session.refix([])


# --- against a real studio
def onmodel_cli(command: str, cwd: Path) -> subprocess.CompletedProcess[str]:
    words = shlex.split(command)
    assert words[:2] == ["onmodel", "project"]
    return subprocess.run([sys.executable, "-m", "onmodel.cli", *words[1:]], cwd=cwd, capture_output=True,
                          text=True, timeout=180, env=dict(os.environ, **ENV))


@pytest.mark.slow
def test_open_pin_and_export_equal_onmodel_project(studio: Studio, tmp_path: Path) -> None:
    async def check() -> dict:
        async with page(studio) as p:
            opened = await p.request("take.open", take=TAKE.stem)
            assert opened["type"] == "reply" and opened["frames"] == read_take(TAKE).n_frames
            assert opened["fps_source"] == "timecodes" and len(opened["worst"]) == 10
            frames = (await p.request("take.frames", start=100, count=3))["frames"]
            assert [f["frame"] for f in frames] == [100, 101, 102] and len(frames[0]["corrected"]) == 52
            pinned = await p.request("take.pin", first=100, last=160, pins={"jawOpen": 0.3})
            assert pinned["fixes"] == [{"first": 100, "last": 160, "pins": {"jawOpen": 0.3}}]
            assert "--pin jawOpen=0.3@100-160" in pinned["command"]
            frame = (await p.request("take.frames", start=130))["frames"][0]
            assert frame["corrected"][17] == 0.3
            return await p.request("take.export")

    exported = asyncio.run(check())
    (tmp_path / "page.csv").write_text(exported["csv"])
    run = onmodel_cli(exported["command"], tmp_path)
    assert run.returncode == 0, run.stderr
    cli = tmp_path / exported["filename"]
    assert cli.read_text() == exported["csv"]
    assert np.array_equal(read_take(cli).weights, read_take(tmp_path / "page.csv").weights)


@pytest.mark.slow
def test_bad_takes_and_frames_get_errors_in_words(studio: Studio, tmp_path: Path) -> None:
    async def check() -> None:
        async with page(studio) as p:
            nothing = await p.request("take.frames", start=0)
            assert nothing["type"] == "error" and "no take is open" in nothing["message"]
            missing = await p.request("take.open", take=str(tmp_path / "nope.csv"))
            assert missing["type"] == "error" and missing["message"] == f"{tmp_path / 'nope.csv'}: no such file"
            bad = tmp_path / "bad.csv"
            bad.write_text("jawOpen,mouthClose\n0.1,0.2\n")
            refused = await p.request("take.open", take=str(bad))
            assert refused["type"] == "error" and "lacks 50 of the 52 channels" in refused["message"]
            n = (await p.request("take.open", take=TAKE.name))["frames"]
            past = await p.request("take.frames", start=999_999)
            assert past["type"] == "error" and past["field"] == "start"
            assert past["message"] == f"{TAKE.name}: frame 999999 is out of range (the take has {n} frames, " \
                                      f"0..{n - 1})"
            backwards = await p.request("take.pin", first=20, last=10, pins={"jawOpen": 0.3})
            assert backwards["type"] == "error" and "ends (frame 10) before it starts (frame 20)" in \
                backwards["message"]
            assert (await p.request("take.unpin", fix=0))["message"] == "no fix 0: the take has 0 fixes"

    asyncio.run(check())


@pytest.mark.slow
def test_record_makes_a_take_with_timecodes_that_reads_back(studio: Studio) -> None:
    async def check() -> dict:
        async with page(studio) as p:
            started = await p.request("take.record", on=True)
            assert started["type"] == "reply", started
            assert (await p.request("take.record", on=True))["code"] == "busy"
            for k in range(8):  # the page's sliders are a source (the daemon may let a newer frame supersede one)
                last = await p.send("set", values={"jawOpen": 0.1 * k})
            await p.frame_after(last)
            stopped = await p.request("take.record", on=False)
            assert stopped["type"] == "reply", stopped
            return {"started": started, "stopped": stopped}

    got = asyncio.run(check())
    path = Path(got["stopped"]["recorded"])
    assert path == Path(got["started"]["recording"]) and path.parent == studio.folder / "onmodel" / "takes"
    take = read_take(path)
    assert take.n_frames == got["stopped"]["recorded_frames"] == got["stopped"]["frames"] >= 1
    assert take.format == "livelink" and take.timecodes is not None and len(take.timecodes) == take.n_frames
    assert take.timecodes == sorted(take.timecodes)
