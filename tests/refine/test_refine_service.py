"""The refinement service as a real process on real sockets: the operations, structured errors, kill -9 and SIGTERM."""

from __future__ import annotations

import base64
import io
import json
import os
import select
import signal
import sqlite3
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import zmq
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from PIL import Image

from onmodel.bookmarks import BookmarkStore
from onmodel.errors import RequestTimeout
from onmodel.refine.client import RefineClient, RefineServiceError
from onmodel.refine.embedding import EmbedConfig
from onmodel.refine.service import ERROR_CODES, RefineService
from onmodel.refine.thumbnails import Thumbnailer
from onmodel.rpc import MAX_REQUEST_BYTES
from tests.filesystems import small_filesystem
from tests.zmtp_raw import FLAG_MORE, RawPeer, frame, rss_bytes


class Server:
    """``onmodel refine serve`` in a subprocess."""

    def __init__(self, folder: Path, endpoint: str, *extra: str) -> None:
        self.db = folder / "bookmarks.sqlite"
        env = dict(os.environ, OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1", XDG_RUNTIME_DIR=str(folder))
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "onmodel.cli", "refine", "serve", "--endpoint", endpoint, "--db", str(self.db),
             *extra], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
        self.endpoint = self._wait_ready()

    def _wait_ready(self, timeout: float = 90.0) -> str:
        assert self.proc.stdout is not None
        ready, _, _ = select.select([self.proc.stdout], [], [], timeout)
        line = self.proc.stdout.readline() if ready else ""
        if "serving on" not in line:
            self.stop()
            err = self.proc.stderr.read() if self.proc.stderr else ""
            raise AssertionError(f"service did not start: {line!r} {err}")
        return line.split("serving on ", 1)[1].split(" ", 1)[0]

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
        self.proc.wait(timeout=10)


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    folder = tmp_path_factory.mktemp("svc")
    srv = Server(folder, f"ipc://{folder / 'refine'}")
    yield srv
    srv.stop()


@pytest.fixture()
def client(server: Server) -> Iterator[RefineClient]:
    with RefineClient(server.endpoint, timeout=60.0) as c:
        yield c


def test_embed_decode_previews_on_a_real_socket(client: RefineClient, expressive: np.ndarray) -> None:
    assert client.ping()["protocol"] == "onmodel-refine"
    e = client.embed(expressive[0], size=30)
    assert e["embedding"].startswith("e") and len(e["samples"]) >= 28
    assert np.array(e["map"]["distance"]).shape == (64, 64)
    conf = np.array(e["map"]["confidence"])
    assert conf.shape == (64, 64) and conf.min() >= 0 and conf.max() <= 1 and conf.max() > 0.9
    kinds = {s["kind"] for s in e["samples"]}
    assert {"X0", "S1", "S2"} <= kinds and any(s["projected"] for s in e["samples"])
    hit = client.decode(e["embedding"], e["x0_point"])
    assert np.abs(np.array(hit["weights"]) - expressive[0]).max() < 0.03
    assert set(hit["regions"]) == {"top", "bottom"} and hit["distance"] >= 0 and hit["inside"]
    many = client.decode_many(e["embedding"], [s["point"] for s in e["samples"]])
    assert many.shape == (len(e["samples"]), 52)
    pv = client.previews(e["embedding"], thumbnails=True, thumb_size=48)
    assert len(pv["previews"]) == 5 and pv["thumbnail_kind"] in ("render", "bars")
    for p in pv["previews"]:
        assert p["changes"] and all(set(c) == {"name", "delta"} for c in p["changes"])
        img = Image.open(io.BytesIO(base64.b64decode(p["thumbnail"])))
        assert img.size == (48, 48)


def test_reembed_keeps_the_original_and_compare_flips_between_the_two(client: RefineClient,
                                                                      expressive: np.ndarray) -> None:
    e = client.embed(expressive[1], size=20, map=False)
    assert "map" not in e
    point = np.array(e["samples"][3]["point"])
    moved = client.decode(e["embedding"], point)["weights"]
    assert client.compare(e["embedding"])["showing"] == "original"
    back = client.compare(e["embedding"])
    assert back["showing"] == "current" and np.allclose(back["weights"], moved, atol=1e-5)
    shown = client.compare(e["embedding"], show="original")
    assert np.allclose(shown["weights"], expressive[1], atol=1e-5)
    r = client.reembed(e["embedding"], size=20)  # around the current point by default
    assert r["parent"] == e["embedding"] and r["embedding"] != e["embedding"]
    assert np.allclose(r["x0"], moved, atol=1e-5)
    assert np.allclose(r["original"], expressive[1], atol=1e-5)
    assert np.allclose(client.compare(r["embedding"], show="original")["weights"], expressive[1], atol=1e-5)
    assert client.close_embedding(e["embedding"])["closed"]
    with pytest.raises(RefineServiceError) as err:
        client.decode(e["embedding"], point)
    assert err.value.code == "unknown_embedding"


def test_bookmarks_over_the_service(client: RefineClient, expressive: np.ndarray, server: Server) -> None:
    e = client.embed(expressive[2], size=20, map=False)
    client.decode(e["embedding"], e["samples"][5]["point"])
    kept = client.bookmark_add(embedding=e["embedding"], name="from the map")
    assert np.allclose(kept["source"], expressive[2], atol=1e-5) and kept["model_version"]
    by_hand = client.bookmark_add(expressive[3], name="by hand")
    names = [b["name"] for b in client.bookmark_list()]
    assert "from the map" in names and "by hand" in names
    assert client.bookmark_rename(by_hand["id"], "renamed")["name"] == "renamed"
    for call, code in ((lambda: client.bookmark_add(expressive[3], name="renamed"), "bookmark_exists"),
                       (lambda: client.bookmark_rename("nobody", "x"), "unknown_bookmark"),
                       (lambda: client.bookmark_delete(10**6), "unknown_bookmark"),
                       (lambda: client.bookmark_add(expressive[3], name="7"), "bad_argument")):
        with pytest.raises(RefineServiceError) as err:
            call()
        assert err.value.code == code
    assert client.bookmark_delete("renamed")["id"] == by_hand["id"]
    # the service's store is the file on disk
    with BookmarkStore(server.db) as store:
        assert "from the map" in [m.name for m in store.list()]


@pytest.mark.parametrize("message, code", [
    ({"op": "embed", "face": [0.1] * 51}, "bad_face"),
    ({"op": "embed", "face": [0.1] * 51 + [float("nan")]}, "bad_face"),
    ({"op": "embed", "face": "smile"}, "bad_face"),
    ({"op": "embed"}, "bad_face"),
    ({"op": "embed", "face": [0.1] * 52, "size": 2}, "bad_argument"),
    ({"op": "embed", "face": [0.1] * 52, "grid": "big"}, "bad_argument"),
    ({"op": "decode", "embedding": "e999999", "point": [0, 0]}, "unknown_embedding"),
    ({"op": "decode", "embedding": 5, "point": [0, 0]}, "unknown_embedding"),
    ({"op": "explode"}, "unknown_op"),
    ({"no": "op"}, "unknown_op"),
    ([1, 2, 3], "bad_json"),
    ({"op": "bookmark.add", "weights": [float("inf")] * 52}, "bad_face"),
    ({"op": "bookmark.delete", "bookmark": [1]}, "bad_argument"),
])
def test_bad_requests_get_structured_errors_and_the_service_keeps_serving(client: RefineClient, message: object,
                                                                          code: str) -> None:
    reply = _raw(client, json.dumps(message).encode())
    assert reply["ok"] is False and reply["error"]["code"] == code and reply["error"]["message"]
    assert client.ping()["ok"]


def test_garbage_bytes_oversized_and_multipart_messages_are_answered(server: Server, client: RefineClient) -> None:
    assert _raw(client, b"\xff\xfe not json")["error"]["code"] == "bad_json"
    assert _raw(client, b"{" * 100000)["error"]["code"] == "bad_json"  # deep nesting
    assert _raw(client, b" " * (MAX_REQUEST_BYTES + 1))["error"]["code"] == "too_large"
    ctx = zmq.Context.instance()
    with ctx.socket(zmq.REQ) as sock:
        sock.connect(server.endpoint)
        sock.send_multipart([b'{"op": "ping"}', b"extra"])
        assert sock.poll(30000)
        assert json.loads(sock.recv())["error"]["code"] == "bad_json"
    e = client.embed(np.full(52, 0.3), size=12, map=False)
    with pytest.raises(RefineServiceError) as err:
        client.decode(e["embedding"], [float("nan"), 0.0])
    assert err.value.code == "bad_argument"
    stats = client.stats()
    assert stats["errors"]["bad_json"] >= 3 and stats["errors"]["too_large"] >= 1


def _raw(client: RefineClient, data: bytes) -> dict:
    reply = client.send_raw(data)
    assert reply["version"] == 1 and set(reply.get("error", {})) <= {"code", "message", "field"}, reply
    return reply


def test_kill_9_of_the_service_loses_no_committed_bookmark(tmp_path: Path, expressive: np.ndarray) -> None:
    srv = Server(tmp_path, "tcp://127.0.0.1:*")
    acked: list[int] = []
    done = threading.Event()

    def writer() -> None:
        with RefineClient(srv.endpoint, timeout=2.0) as c:
            i = 0
            while not done.is_set():
                try:
                    b = c.bookmark_add(expressive[i % len(expressive)], name=f"kept {i}")
                except RequestTimeout:
                    return  # the service is gone
                acked.append(b["id"])
                i += 1

    t = threading.Thread(target=writer)
    t.start()
    try:
        while len(acked) < 25 and t.is_alive():
            threading.Event().wait(0.01)
        srv.proc.send_signal(signal.SIGKILL)
        srv.proc.wait(timeout=10)
    finally:
        done.set()
        t.join(timeout=10)
        srv.stop()
    assert srv.proc.returncode == -signal.SIGKILL and len(acked) >= 25
    with sqlite3.connect(srv.db) as db:
        assert db.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
    with BookmarkStore(srv.db) as store:
        ids = {m.id for m in store.list()}
        assert set(acked) <= ids and len(ids) <= len(acked) + 1
    # a restarted service serves the same bookmarks
    again = Server(tmp_path, "tcp://127.0.0.1:*")
    try:
        with RefineClient(again.endpoint, timeout=30.0) as c:
            assert set(acked) <= {b["id"] for b in c.bookmark_list()}
    finally:
        again.stop()


def test_sigterm_stops_the_service_cleanly_and_removes_its_socket_file(tmp_path: Path) -> None:
    srv = Server(tmp_path, f"ipc://{tmp_path / 's'}")
    assert (tmp_path / "s").is_socket()
    srv.proc.send_signal(signal.SIGTERM)
    assert srv.proc.wait(timeout=20) == 0
    assert not (tmp_path / "s").exists()


def test_a_second_service_on_the_same_endpoint_is_refused_and_the_first_keeps_serving(tmp_path: Path) -> None:
    """A second one used to take the ipc socket silently, leaving the first running and unreachable."""
    first = Server(tmp_path, f"ipc://{tmp_path / 's'}")
    try:
        second = subprocess.run([sys.executable, "-m", "onmodel.cli", "refine", "serve", "--endpoint",
                                 f"ipc://{tmp_path / 's'}", "--db", str(tmp_path / "other.sqlite")],
                                capture_output=True, text=True, timeout=120,
                                env=dict(os.environ, OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1"))
        assert second.returncode == 2 and "another process is listening there" in second.stderr, second.stderr
        assert "Traceback" not in second.stderr
        with RefineClient(first.endpoint, timeout=30.0) as c:
            assert c.request("ping")["bookmarks_db"] == str(first.db)
        assert (tmp_path / "s").is_socket()  # the refused one removed nothing on its way out
    finally:
        first.stop()


def test_a_full_disk_answers_storage_full_without_a_traceback(tmp_path: Path, expressive: np.ndarray) -> None:
    """A full disk used to answer ``internal`` to every add, each with a traceback in the log."""
    with small_filesystem("256k") as fs:
        srv = Server(tmp_path, "tcp://127.0.0.1:*", "--db", str(fs / "bookmarks.sqlite"))
        try:
            acked = []
            with RefineClient(srv.endpoint, timeout=60.0) as c:
                with pytest.raises(RefineServiceError) as info:
                    for i in range(10_000):
                        acked.append(c.bookmark_add(expressive[i % len(expressive)], name=f"kept {i}")["id"])
                assert info.value.code == "storage_full" and "disk is full" in info.value.message and acked
                assert [b["id"] for b in c.bookmark_list()] == acked  # every acknowledged one reads back
                assert c.request("ping")["protocol"] == "onmodel-refine"
        finally:
            srv.proc.send_signal(signal.SIGTERM)
            srv.proc.wait(timeout=30)
        assert "Traceback" not in (srv.proc.stderr.read() if srv.proc.stderr else "")


def test_on_a_read_only_filesystem_the_service_starts_and_serves_reads(tmp_path: Path,
                                                                       expressive: np.ndarray) -> None:
    """The service used to refuse to start there."""
    with small_filesystem("4m") as fs:
        db = fs / "bookmarks.sqlite"
        with BookmarkStore(db) as store:
            kept = store.add(expressive[0], "kept").id
        subprocess.run(["mount", "-o", "remount,ro", str(fs)], check=True, timeout=30)
        srv = Server(tmp_path, "tcp://127.0.0.1:*", "--db", str(db))
        try:
            with RefineClient(srv.endpoint, timeout=60.0) as c:
                assert [b["id"] for b in c.bookmark_list()] == [kept]
                with pytest.raises(RefineServiceError) as info:
                    c.bookmark_add(expressive[1], name="new")
                assert info.value.code == "storage_read_only"
        finally:
            srv.stop()


def test_another_applications_database_is_refused_at_start(tmp_path: Path) -> None:
    """With user_version 1 it used to start, then answer ``internal`` to everything."""
    db = tmp_path / "other.sqlite"
    with sqlite3.connect(db) as conn:
        conn.execute("CREATE TABLE notes (id INTEGER PRIMARY KEY, text TEXT)")
        conn.execute("PRAGMA user_version = 1")
    out = subprocess.run([sys.executable, "-m", "onmodel.cli", "refine", "serve", "--endpoint", "tcp://127.0.0.1:*",
                          "--db", str(db)], capture_output=True, text=True, timeout=120)
    assert out.returncode == 2 and f"{db}: not a bookmark database" in out.stderr, out.stderr
    assert "Traceback" not in out.stderr


def test_a_non_loopback_bind_is_refused(tmp_path: Path) -> None:
    out = subprocess.run([sys.executable, "-m", "onmodel.cli", "refine", "serve", "--endpoint", "tcp://0.0.0.0:5999",
                          "--db", str(tmp_path / "b.sqlite")], capture_output=True, text=True, timeout=60)
    assert out.returncode == 2 and "loopback" in out.stderr


# -- the same service in process: bounds and fuzzing -----------------------------------------------------------------
@pytest.fixture()
def service(manifold, tmp_path: Path) -> Iterator[RefineService]:
    svc = RefineService(manifold, BookmarkStore(tmp_path / "b.sqlite"), max_embeddings=2,
                        defaults=EmbedConfig(size=12, grid=16), thumbnailer=Thumbnailer(32, use_renderer=False))
    yield svc
    svc.close()
    svc.store.close()


def test_live_embeddings_are_bounded_oldest_dropped_first(service: RefineService, expressive: np.ndarray) -> None:
    ids = [service.handle({"op": "embed", "face": expressive[i].tolist(), "map": False})["embedding"]
           for i in range(3)]
    assert service.handle({"op": "decode", "embedding": ids[0], "point": [0, 0]})["error"]["code"] \
        == "unknown_embedding"
    assert service.handle({"op": "decode", "embedding": ids[2], "point": [0, 0]})["ok"]
    assert service.handle({"op": "stats"})["embeddings"] == ids[1:]


_json = st.recursive(st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=8),
                     lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=8), inner,
                                                                                  max_size=4), max_leaves=12)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(op=st.sampled_from(["embed", "decode", "previews", "reembed", "compare", "close", "bookmark.add",
                           "bookmark.rename", "bookmark.delete", "nope"]),
       fields=st.dictionaries(st.sampled_from(["face", "embedding", "point", "points", "size", "grid", "show",
                                               "name", "bookmark", "weights", "top", "seed"]), _json, max_size=4))
def test_no_request_kills_the_service(service: RefineService, op: str, fields: dict) -> None:
    reply = json.loads(service.handle_bytes(json.dumps({"op": op, **fields}).encode()))
    assert isinstance(reply["ok"], bool)
    if not reply["ok"]:
        assert reply["error"]["code"] in ERROR_CODES and reply["error"]["code"] != "internal", reply


def test_the_protocol_doc_lists_every_operation_and_error_code(service: RefineService) -> None:
    doc = (Path(__file__).resolve().parents[2] / "docs" / "protocol.md").read_text(encoding="utf-8")
    section = doc.split("## Refinement service", 1)[1]
    for op in service.operations:
        assert f"`{op}`" in section, op
    for code in ERROR_CODES:
        assert f"`{code}`" in section, code


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.binary(max_size=300) | st.text(max_size=200).map(str.encode))
def test_any_bytes_get_a_json_reply(service: RefineService, data: bytes) -> None:
    reply = json.loads(service.handle_bytes(data))
    assert isinstance(reply["ok"], bool)
    assert reply["ok"] or reply["error"]["code"] in ERROR_CODES and reply["error"]["code"] != "internal"


def test_the_refine_client_raises_the_one_timeout_naming_the_service(tmp_path: Path) -> None:
    with RefineClient(f"ipc://{tmp_path}/nobody", timeout=0.2) as rc, pytest.raises(RequestTimeout) as err:
        rc.ping()
    assert isinstance(err.value, TimeoutError) and "refinement service" in str(err.value)
    assert "is `onmodel refine serve` running?" in str(err.value)


def test_a_point_at_huge_coordinates_is_refused_and_the_current_point_stays(service: RefineService,
                                                                           expressive: np.ndarray) -> None:
    """``decode`` at [1e308, -1e308] used to fail with ``internal`` after moving the current point there, so the
    next ``previews`` failed too."""
    e = service.handle({"op": "embed", "face": expressive[0].tolist(), "map": False})
    sid = e["embedding"]
    for point in ([1e308, -1e308], [1e300, 0.0], [0.0, -1e20]):
        reply = service.handle_bytes(json.dumps({"op": "decode", "embedding": sid, "point": point}).encode())
        err = json.loads(reply)["error"]
        assert err["code"] == "bad_argument" and err["field"] == "point", err
    many = json.loads(service.handle_bytes(json.dumps({"op": "decode", "embedding": sid,
                                                       "points": [[0, 0], [1e308, 1]]}).encode()))
    assert many["error"]["code"] == "bad_argument"
    previews = service.handle({"op": "previews", "embedding": sid})
    assert previews["ok"] and np.allclose(previews["point"], e["x0_point"], atol=1e-6)


@pytest.mark.parametrize("ref", [10**30, 2**63, -(2**63) - 1, 2**64])
def test_bookmark_ids_out_of_range_are_unknown_bookmarks(service: RefineService, ref: int) -> None:
    """``delete`` with id 10^30 and ``rename`` with 2^63 used to be ``internal: OverflowError``."""
    for request in ({"op": "bookmark.delete", "bookmark": ref}, {"op": "bookmark.rename", "bookmark": ref,
                                                                  "name": "x"}):
        reply = json.loads(service.handle_bytes(json.dumps(request).encode()))
        assert reply["error"]["code"] == "unknown_bookmark", reply


@pytest.mark.parametrize("request_", [
    {"op": "embed", "face": [True] * 52},
    {"op": "embed", "face": [0.2] * 51 + [False]},
    {"op": "bookmark.add", "weights": [True] * 52},
])
def test_booleans_are_not_numbers(service: RefineService, request_: dict) -> None:
    reply = service.handle(request_)
    assert reply["error"]["code"] == "bad_face" and "number" in reply["error"]["message"], reply


@pytest.mark.parametrize("flag", ["map", "bookmarks"])
def test_flags_are_booleans(service: RefineService, expressive: np.ndarray, flag: str) -> None:
    """``"map": "no"`` used to be true (any non-empty value was)."""
    reply = service.handle({"op": "embed", "face": expressive[0].tolist(), flag: "no"})
    assert reply["error"]["code"] == "bad_argument" and reply["error"]["field"] == flag


def test_a_boolean_point_is_refused(service: RefineService, expressive: np.ndarray) -> None:
    sid = service.handle({"op": "embed", "face": expressive[0].tolist(), "map": False})["embedding"]
    reply = service.handle({"op": "decode", "embedding": sid, "point": [True, False]})
    assert reply["error"]["code"] == "bad_argument"


def test_a_request_over_the_socket_limit_still_gets_too_large(server: Server) -> None:
    """Requests over 16 MiB used to get no reply at all: libzmq dropped the connection and the client timed out."""
    ctx = zmq.Context.instance()
    with ctx.socket(zmq.REQ) as sock:
        sock.setsockopt(zmq.LINGER, 0)
        sock.connect(server.endpoint)
        sock.send(b" " * (17 << 20))
        assert sock.poll(30000), "no reply to a 17 MiB request"
        assert json.loads(sock.recv())["error"]["code"] == "too_large"


def test_an_endless_multipart_request_cannot_grow_the_service(tmp_path: Path) -> None:
    """Raw ZMTP: 15 MiB parts (each under the socket's part limit), the last never sent; 30 of them used to take the
    service to 1.2 GiB. Now its memory budget drops that peer's connection, and it answers again."""
    srv = Server(tmp_path, f"ipc://{tmp_path / 'refine'}")
    try:
        start = peak = rss_bytes(srv.proc.pid)
        part = frame(b"x" * (15 << 20), FLAG_MORE)
        sent = 0
        with RawPeer(srv.endpoint, "REQ", timeout_s=10) as peer:
            peer.send(frame(b"", FLAG_MORE))  # REQ's empty delimiter
            for _ in range(60):
                if not peer.send(part):
                    break
                sent += 1
                peak = max(peak, rss_bytes(srv.proc.pid))
        # cut off before it had sent everything, holding the budget (256 MiB) plus what the peer streamed before the
        # next check (10 ms idle; a busy machine holds that check back longer): the old code kept all 900 MiB
        assert sent < 60, "the streaming peer was never cut off"
        assert peak - start < 400 << 20, f"grew {(peak - start) >> 20} MiB while {15 * sent} MiB were sent"
        # this process is the offender, refused for a moment (BAN_FIRST_S) after the drop: ask until it answers
        deadline = time.monotonic() + 60
        while True:
            try:
                with RefineClient(srv.endpoint, timeout=3.0) as c:
                    stats = c.stats()
                break
            except RequestTimeout:
                assert time.monotonic() < deadline, "the service never answered again"
        assert stats["peers_dropped"] >= 1 and stats["socket_resets"] == 0, stats
    finally:
        srv.stop()
