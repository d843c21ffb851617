"""`wizard serve`: openpi's wire format, metadata then actions, the same actions as in-process
inference, a health check, and bad requests answered with an error frame while the server stays
up for the next client (a live server on 127.0.0.1)."""

from __future__ import annotations

import copy
import threading
import urllib.request

import msgpack
import numpy as np
import pytest
import torch

pytestmark = pytest.mark.slow


def obs(seed: int = 0, size: int = 224, prompt: str = "pick up the black bowl") -> dict:
    rng = np.random.default_rng(seed)
    return {"observation/image": rng.integers(0, 256, (size, size, 3), dtype=np.uint8),
            "observation/wrist_image": rng.integers(0, 256, (size, size, 3), dtype=np.uint8),
            "observation/state": rng.uniform(-1, 1, 8).astype(np.float32), "prompt": prompt}


def start(policy, max_frame_bytes: int = 1 << 20):
    from wizard_core.serve.server import serve_in_background

    return serve_in_background(policy, max_frame_bytes=max_frame_bytes)


@pytest.fixture(scope="module")
def served(tiny_backbone, tmp_path_factory):
    from wizard_core.serve.policy import ServedPolicy

    bb = tiny_backbone.save(tmp_path_factory.mktemp("serve") / "backbone")
    policy = ServedPolicy(bb)
    srv, port, shutdown = start(policy)
    yield policy, srv, port, bb
    shutdown()


def connect(port: int):
    from websockets.sync.client import connect as ws_connect

    return ws_connect(f"ws://127.0.0.1:{port}", compression=None, max_size=None, open_timeout=30)


def test_the_wire_format_is_openpis():
    """Arrays as {"__ndarray__", data, dtype, shape} maps, scalars as {"__npgeneric__", ...},
    written by hand here from the format; object arrays are refused."""
    from wizard_core.serve.codec import CodecError, packb, unpackb

    a = np.arange(12, dtype=np.float32).reshape(3, 4)
    by_hand = msgpack.packb({"x": {b"__ndarray__": True, b"data": a.tobytes(), b"dtype": a.dtype.str, b"shape": [3, 4]},
                             "n": {b"__npgeneric__": True, b"data": 7, b"dtype": np.dtype(np.int64).str}})
    got = unpackb(by_hand)
    np.testing.assert_array_equal(got["x"], a)
    assert got["x"].dtype == np.float32 and got["n"] == np.int64(7) and isinstance(got["n"], np.int64)
    assert packb({"x": a, "n": np.int64(7)}) == by_hand
    for x in (np.zeros((2, 2), dtype=np.uint8), np.ones(5, dtype=np.float64), np.array(True)):
        np.testing.assert_array_equal(unpackb(packb(x)), x)
    with pytest.raises(CodecError, match="dtype object"):
        packb(np.array([None, 1], dtype=object))
    with pytest.raises(CodecError, match="does not match"):
        unpackb(msgpack.packb({b"__ndarray__": True, b"data": b"\0" * 3, b"dtype": "<f4", b"shape": [2]}))


def test_metadata_then_the_actions_of_in_process_inference(served):
    from wizard_core.serve.codec import packb, unpackb

    policy, srv, port, _ = served
    with connect(port) as ws:
        meta = unpackb(ws.recv())
        assert meta["mode"] == "base" and meta["action_dim"] == 7
        replies = []
        for seed in (0, 1):
            torch.manual_seed(seed)  # the flow-matching noise: one request in flight, one RNG
            ws.send(packb(obs(seed)))
            replies.append(unpackb(ws.recv()))
    for seed, r in zip((0, 1), replies, strict=True):
        assert r["actions"].shape == (meta["action_horizon"], 7) and r["actions"].dtype == np.float32
        torch.manual_seed(seed)
        np.testing.assert_allclose(r["actions"], policy.infer(obs(seed))["actions"], atol=1e-6)
    assert r["server_timing"]["infer_ms"] > 0 and "prev_total_ms" in replies[1]["server_timing"]
    # any image size: 64 px frames and (3, H, W) float ones give actions too
    o = obs(2, size=64)
    o["observation/image"] = o["observation/image"].transpose(2, 0, 1).astype(np.float32) / 255
    assert policy.infer(o)["actions"].shape == (meta["action_horizon"], 7)


def test_openpis_own_client_gets_metadata_actions_and_errors(served):
    """openpi's `WebsocketClientPolicy` (the openpi-client package, installed by setup without its
    numpy < 2 pin) against a live `wizard serve`: metadata, infer, and a server error raised."""
    from openpi_client.websocket_client_policy import WebsocketClientPolicy

    _, _, port, _ = served
    client = WebsocketClientPolicy(host="127.0.0.1", port=port)
    assert client.get_server_metadata()["policy"] == "wizard"
    out = client.infer(obs(3))
    assert out["actions"].shape == (client.get_server_metadata()["action_horizon"], 7)
    assert out["server_timing"]["infer_ms"] > 0
    bad = obs(4)
    del bad["prompt"]
    with pytest.raises(RuntimeError, match="lacks key"):
        client.infer(bad)
    assert WebsocketClientPolicy(host="127.0.0.1", port=port).infer(obs(5))["actions"].shape[1] == 7


def test_health_check(served):
    _, _, port, _ = served
    with urllib.request.urlopen(f"http://127.0.0.1:{port}/healthz", timeout=10) as r:
        assert r.status == 200 and r.read() == b"OK\n"


def _bad_frames() -> dict[str, tuple[bytes | str, str, int]]:
    from wizard_core.serve.codec import packb

    missing = obs()
    del missing["observation/state"]
    shape = obs()
    shape["observation/image"] = np.zeros((10, 10), dtype=np.uint8)
    dtype = obs()
    dtype["observation/wrist_image"] = np.zeros((8, 8, 3), dtype=np.int64)
    state = obs()
    state["observation/state"] = np.zeros(7, dtype=np.float32)
    good = packb({k: v for k, v in obs().items() if k != "prompt"})
    # a fixmap header counts its entries: one more, the prompt as a str of two bytes that are not UTF-8
    not_utf8 = bytes([good[0] + 1]) + good[1:] + b"\xa6prompt" + b"\xa2\xff\xfe"
    return {
        "missing key": (packb(missing), "lacks key(s) ['observation/state']", 1011),
        "wrong shape": (packb(shape), "observation/image: expected an (H, W, 3) or (3, H, W) image", 1011),
        "wrong dtype": (packb(dtype), "expected uint8 or float pixels, got dtype int64", 1011),
        "wrong state": (packb(state), "observation/state: expected 8 numbers", 1011),
        "not UTF-8": (not_utf8, "not UTF-8", 1011),
        "not msgpack": (b"\xc1garbage", "not msgpack-numpy", 1011),
        "text frame": ("hello", "got a text frame", 1011),
        "oversized": (b"\0" * ((1 << 20) + 1), "over the server's limit of 1,048,576", 1009),
    }


@pytest.mark.parametrize("case", list(_bad_frames()))
def test_a_bad_request_gets_an_error_frame_and_the_server_stays_up(served, case):
    from websockets.exceptions import ConnectionClosed

    from wizard_core.serve.codec import packb, unpackb

    _, srv, port, _ = served
    frame, message, code = _bad_frames()[case]
    with connect(port) as ws:
        ws.recv()
        ws.send(frame)
        text = ws.recv()
        assert isinstance(text, str) and message in text, text
        with pytest.raises(ConnectionClosed) as closed:
            ws.recv()
        assert closed.value.rcvd.code == code
    with connect(port) as ws:  # the next client is served
        ws.recv()
        ws.send(packb(obs()))
        assert unpackb(ws.recv())["actions"].shape[1] == 7


def test_clients_that_leave_mid_request_and_concurrent_clients_lose_nothing(served):
    from wizard_core.serve.codec import packb, unpackb

    _, srv, port, _ = served
    for _ in range(2):
        with connect(port) as ws:
            ws.recv()
            ws.send(packb(obs()))
        # closed before the reply
    got: list[int] = []

    def client(i: int) -> None:
        with connect(port) as ws:
            ws.recv()
            for j in range(3):
                ws.send(packb(obs(10 * i + j)))
                assert unpackb(ws.recv())["actions"].shape[1] == 7
                got.append(i)

    threads = [threading.Thread(target=client, args=(i,)) for i in range(3)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(120)
    assert sorted(got) == [0, 0, 0, 1, 1, 1, 2, 2, 2]


def test_an_adapter_is_served_merged(served, tiny_backbone, tmp_path):
    from wizard_core.lora import LoraSettings, attach_lora, load_merged, save_adapter
    from wizard_core.serve.policy import ServedPolicy

    *_, bb = served
    pm = attach_lora(copy.deepcopy(tiny_backbone.policy), LoraSettings(rank=4, alpha=4.0))
    with torch.no_grad():
        for n, p in pm.named_parameters():
            if "lora_B" in n:
                p.normal_(0, 0.05)
    path = save_adapter(pm, tmp_path / "adapter")
    served_adapter = ServedPolicy(bb, adapter=path)
    assert served_adapter.metadata["mode"] == "adapter"
    merged = load_merged(tiny_backbone.policy, path)
    want = {k: v for k, v in merged.state_dict().items()}
    got = served_adapter.fixed.state_dict()
    assert all(torch.equal(got[k], want[k]) for k in want)
    with pytest.raises(ValueError, match="--metanet needs --evidence"):
        ServedPolicy(bb, metanet=tmp_path)


@pytest.mark.sim
def test_an_episode_through_the_server_takes_the_in_process_actions(served, tmp_path):
    """`wizard libero-client` against `wizard serve`: the same success, steps and actions (sha1)
    as the evaluate stage's own episode job for the same seed, task and init state."""
    from wizard_core.evaluate import stage
    from wizard_core.evaluate.protocol import EvalConfig
    from wizard_core.serve.client import run_client

    policy, _, port, bb = served
    cfg = EvalConfig(image_size=policy.size[0], max_steps=12, replan_every=5)
    stage._CACHE.clear()
    want = stage._episode_job(stage.EpisodeJob("served", "libero_goal/01", 0, None, str(bb), cfg.__dict__, {}, None))
    assert want["failure"] == "max_steps" and want["steps"] == 12, want
    stage._CACHE.clear()
    got = run_client(f"ws://127.0.0.1:{port}", ["libero_goal/01"], [0], cfg, {}, tmp_path / "client", method="served",
                     progress=False)
    stage._CACHE.clear()
    assert len(got) == 1
    assert (got[0]["success"], got[0]["steps"], got[0]["actions_sha1"]) == \
        (want["success"], want["steps"], want["actions_sha1"])
    assert (tmp_path / "client" / "results.json").is_file()
    assert list((tmp_path / "client" / "videos").glob("*.mp4"))


def test_a_zero_start_serves_the_same_chunk_whatever_the_seed(served):
    """`wizard serve --sample zero`: no noise is drawn, so the seed no longer matters (the random
    start's chunks differ by seed); a bad value is named."""
    from wizard_core.serve.policy import ServedPolicy

    policy, *_, bb = served
    zero = ServedPolicy(bb, sample="zero")
    got = []
    for seed in (0, 1):
        torch.manual_seed(seed)
        got.append((zero.infer(obs(3))["actions"], policy.infer(obs(3))["actions"]))
    np.testing.assert_array_equal(got[0][0], got[1][0])
    assert not np.allclose(got[0][1], got[1][1])
    with pytest.raises(ValueError, match="--sample must be one of .*got 'mean'"):
        ServedPolicy(bb, sample="mean")
