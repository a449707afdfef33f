"""The studio server against a real daemon and refinement service (which ``onmodel studio`` starts itself): the
token and the Origin check, the messages and their errors, the sliders round trip through the daemon, bookmarks."""

from __future__ import annotations

import asyncio
import json
import subprocess
import sys
import time
from collections.abc import AsyncIterator, Callable
from contextlib import asynccontextmanager
from pathlib import Path
from typing import Any

import pytest

from tests.viewer.studio.helpers import ENV, Studio

aiohttp = pytest.importorskip("aiohttp")

from onmodel.schema import INDEX  # noqa: E402
from onmodel.takes import read_take  # noqa: E402

pytestmark = pytest.mark.slow


class Page:
    """A WebSocket client speaking docs/studio.md, as the page does."""

    def __init__(self, ws: Any) -> None:
        self.ws = ws
        self.next_id = 100

    async def send(self, type: str, **fields: Any) -> int:
        self.next_id += 1
        await self.ws.send_str(json.dumps({"type": type, "id": self.next_id, **fields}))
        return self.next_id

    async def until(self, match: Callable[[dict[str, Any]], bool], timeout_s: float = 20.0) -> dict[str, Any]:
        deadline = time.monotonic() + timeout_s
        while True:
            left = deadline - time.monotonic()
            assert left > 0, "no matching message in time"
            msg = json.loads((await self.ws.receive(timeout=left)).data)
            if match(msg):
                return msg

    async def answer(self, msg_id: int) -> dict[str, Any]:
        return await self.until(lambda m: m.get("id") == msg_id and m["type"] in ("reply", "error"))

    async def request(self, type: str, **fields: Any) -> dict[str, Any]:
        return await self.answer(await self.send(type, **fields))

    async def frame_after(self, msg_id: int) -> dict[str, Any]:
        """The first frame that carries the page's input ``msg_id``."""
        return await self.until(lambda m: m["type"] == "frame" and m["input"] >= msg_id)


@asynccontextmanager
async def page(studio: Studio, origin: str | None = "own") -> AsyncIterator[Page]:
    headers = {"Origin": studio.base} if origin == "own" else {"Origin": origin} if origin else {}
    async with aiohttp.ClientSession() as http, \
            http.ws_connect(f"{studio.base}/ws?token={studio.token}", headers=headers) as ws:
        p = Page(ws)
        hello = await p.until(lambda m: m["type"] == "hello")
        assert len(hello["channels"]) == 52
        await p.request("release")
        await p.request("mode", mode="project")
        yield p


def run(coro: Any) -> Any:
    return asyncio.run(coro)


def test_malformed_messages_get_errors_and_the_connection_keeps_working(studio: Studio) -> None:
    async def check() -> None:
        async with page(studio) as p:
            await p.ws.send_str("{not json")
            assert (await p.until(lambda m: m["type"] == "error"))["code"] == "bad_json"
            await p.ws.send_bytes(b"\x00\x01")
            assert (await p.until(lambda m: m["type"] == "error"))["code"] == "bad_json"
            bad = await p.request("set", values={"jawOpen": 7})
            assert bad["type"] == "error" and bad["field"] == "values.jawOpen" and "[0, 1]" in bad["message"]
            assert (await p.request("explode"))["code"] == "unknown_type"
            missing = await p.request("load_take", path="/nonexistent/take.csv")
            assert missing["type"] == "error" and "/nonexistent/take.csv" in missing["message"]
            pong = await p.request("ping", t=1.5)
            assert pong["type"] == "reply" and pong["t"] == 1.5
    run(check())


def test_sliders_go_through_the_daemon_and_come_back_corrected(studio: Studio) -> None:
    from onmodel.subscriber import FrameSubscriber

    async def check() -> None:
        async with page(studio) as p:
            with FrameSubscriber(studio.endpoints["output"]) as sub:
                frame = await p.frame_after(await p.send("set", values={"jawOpen": 0.6}))
                j = INDEX["jawOpen"]
                assert frame["raw"][j] == pytest.approx(0.6, abs=1e-4)
                assert frame["mask"] == ["jawOpen"] or "jawOpen" in frame["mask"]
                # a slider is set: it holds, and the manifold completes the face around it (the daemon's face)
                assert frame["mode"] == "project" and frame["corrected"][j] == pytest.approx(0.6, abs=0.05)
                assert max(abs(c - r) for c, r in zip(frame["corrected"], frame["raw"], strict=True)) > 0.01
                # what the page got is what the daemon published, read by an independent subscriber
                seen = [sub.next(timeout_s=5) for _ in range(5)]
                assert any(f is not None and f.corrected[j] == pytest.approx(frame["corrected"][j], abs=1e-4)
                           for f in seen)
            await p.request("mode", mode="off")
            frame = await p.frame_after(await p.send("set", values={"jawOpen": 0.5, "mouthSmileLeft": 0.3}))
            frame = await p.until(lambda m: m["type"] == "frame" and m["mode"] == "off")
            assert frame["corrected"] == frame["raw"]
            await p.request("mode", mode="project")
            pinned = await p.request("pin", name="jawOpen", pinned=True)
            assert pinned["pins"] == {"jawOpen": pytest.approx(0.5)}
            frame = await p.frame_after(await p.send("set", values={"jawOpen": 0.35}))
            frame = await p.until(lambda m: m["type"] == "frame" and m["mode"] == "pinned")
            assert frame["corrected"][j] == pytest.approx(0.35, abs=1e-4)  # a pin comes back exactly
            released = await p.request("release")
            assert released["pins"] == {} and released["driven"] == []
            raw = await p.request("preset", name="raw")
            assert raw["mode"] == "off"
            assert (await p.until(lambda m: m["type"] == "status" and m["daemon"].get("preset") == "raw"))
            unknown = await p.request("preset", name="nonesuch")
            assert unknown["type"] == "error" and "nonesuch" in unknown["message"]
    run(check())


def test_a_take_frame_loads_and_a_bookmark_lands_in_the_refine_store(studio: Studio, tmp_path: Path) -> None:
    from onmodel.paths import bundled_takes

    take = bundled_takes()[0]
    expected = read_take(take).weights[120]

    async def check() -> None:
        async with page(studio) as p:
            loaded = await p.request("load_take", path=str(take), row=120)
            assert loaded["type"] == "reply" and loaded["frames"] > 120 and len(loaded["driven"]) == 52
            assert loaded["values"] == pytest.approx(expected.clip(0, 1).tolist(), abs=1e-4)
            out_of_range = await p.request("load_take", path=str(take), row=10**6)
            assert out_of_range["field"] == "row"
            await p.until(lambda m: m["type"] == "frame" and m["input"] >= loaded["id"])
            added = await p.request("bookmark.add", name="row 120")
            assert added["type"] == "reply", added
            return added["bookmark"]

    mark = run(check())
    listed = subprocess.run([sys.executable, "-m", "onmodel.cli", "refine", "bookmark", "list", "--db",
                             str(studio.db), "--json"], capture_output=True, text=True, timeout=60,
                            env=dict(studio.env, **ENV))
    assert any(json.loads(line)["name"] == "row 120" for line in listed.stdout.splitlines()), listed

    async def fetch() -> bytes:
        async with aiohttp.ClientSession() as http, \
                http.get(f"{studio.base}/bookmarks.csv?token={studio.token}") as r:
            assert r.status == 200 and r.content_type == "text/csv"
            return await r.read()

    csv = tmp_path / "marks.csv"
    csv.write_bytes(run(fetch()))
    exported = read_take(csv)
    assert exported.extra_columns["bookmark"][-1] == "row 120"
    assert exported.weights[-1] == pytest.approx(mark["weights"], abs=1e-4)


def test_refinement_embeds_decodes_and_previews_through_the_service(studio: Studio) -> None:
    async def check() -> None:
        async with page(studio) as p:
            assert (await p.request("decode", point=[0, 0]))["code"] == "no_embedding"
            await p.frame_after(await p.send("set", values={"jawOpen": 0.5, "mouthSmileLeft": 0.6,
                                                            "mouthSmileRight": 0.6}))
            refine_id = await p.send("refine")
            set_id = await p.send("set", values={"browInnerUp": 0.2})
            first = await p.until(lambda m: m.get("id") == refine_id or (m["type"] == "frame" and m["input"] >= set_id))
            assert first["type"] == "frame", "a slider waited for the refinement to finish"
            e = await p.answer(refine_id)
            assert e["type"] == "reply", e
            n = e["grid"]
            assert len(e["map"]["distance"]) == n and len(e["map"]["distance"][0]) == n and e["samples"]
            u0, u1, v0, v1 = e["extent"]
            hit = await p.request("decode", point=[(u0 + u1) / 2, (v0 + v1) / 2])
            assert len(hit["weights"]) == 52 and hit["inside"]
            frame = await p.frame_after(hit["id"])  # the decoded face drives the daemon
            assert frame["raw"] == pytest.approx(hit["weights"], abs=1e-4)
            previews = await p.request("previews")
            assert len(previews["previews"]) == 5
            assert all(1 <= len(pr["changes"]) <= 5 and all(c["name"] in INDEX for c in pr["changes"])
                       for pr in previews["previews"])
            start = await p.request("compare_start", show="original")
            assert start["showing"] == "original" and len(start["weights"]) == 52
            again = await p.request("reembed")
            assert again["type"] == "reply" and again["parent"] == e["embedding"]
    run(check())


def test_each_page_sees_only_its_own_inputs_acknowledged(studio: Studio) -> None:
    """Pages number their messages themselves: one page's ids say nothing of another's."""
    async def check() -> None:
        async with page(studio) as busy, page(studio) as quiet:
            busy.next_id = 900
            big = await busy.send("set", values={"jawOpen": 0.3})
            assert (await busy.frame_after(big))["input"] == big
            frame = await quiet.until(lambda m: m["type"] == "frame")
            assert frame["input"] < big  # quiet's own newest input, not busy's
            mine = await quiet.send("set", values={"browInnerUp": 0.2})
            got = await quiet.frame_after(mine)
            assert got["input"] == mine and got["raw"][INDEX["browInnerUp"]] == pytest.approx(0.2, abs=1e-4)
            assert (await busy.until(lambda m: m["type"] == "frame"))["input"] == big
    run(check())


def test_takes_are_loaded_one_at_a_time_and_their_memory_comes_back(studio: Studio, tmp_path: Path) -> None:
    """Three long takes at once used to peak at 16 times their size each in the studio (2.5 GiB for three 50 MiB
    takes), stall every page's frames, and keep the memory."""
    import threading
    import urllib.request

    from onmodel.memory import rss_bytes
    from tests.projector.projector_helpers import long_take

    path = long_take(tmp_path / "long.csv", 20_000_000)
    size_mib = path.stat().st_size / (1 << 20)
    assert studio.proc is not None
    pid = studio.proc.pid
    peak, done = [0], threading.Event()

    def sample() -> None:
        while not done.is_set():
            peak[0] = max(peak[0], rss_bytes(pid))
            done.wait(0.005)

    async def check() -> None:
        async with page(studio) as p:
            # the face is built in the background once the studio starts: let that finish first
            await asyncio.to_thread(urllib.request.urlopen, f"{studio.base}/face.glb?token={studio.token}", timeout=300)
            await p.request("ping", t=0)
            before = rss_bytes(pid)
            sampler = threading.Thread(target=sample, daemon=True)
            sampler.start()
            try:
                ids = [await p.send("load_take", path=str(path), row=-1 - k) for k in range(3)]
                got: dict[int, dict[str, Any]] = {}
                await p.until(lambda m: m.get("id") in ids and m["type"] in ("reply", "error")
                              and len(got.setdefault(m["id"], m) and got) == 3, timeout_s=180)
                answers = [got[i] for i in ids]
            finally:
                done.set()
                sampler.join()
            assert [a["type"] for a in answers] == ["reply"] * 3, answers
            assert len({a["frames"] for a in answers}) == 1 and answers[0]["frames"] > 20_000
            grew = (peak[0] - before) / (1 << 20)
            assert grew < 5 * size_mib, f"three loads of {size_mib:.0f} MiB grew the studio by {grew:.0f} MiB"
            await p.request("ping", t=1)
            kept = (rss_bytes(pid) - before) / (1 << 20)
            assert kept < size_mib, f"{kept:.0f} MiB of the loads stayed with the studio"
    run(check())

