"""The studio's three live frames, sent to the page over the API's ``WS /ws/frames``, not as viser images.

Each viser image update costs the browser a Blob, an object URL, a React render of the panel and an
image decode; at 20 Hz for three images that took Chromium 0.84 of a core on the 2-core machine,
where no images at all took 0.17 (docs/history/real-time.md). Here the UI publisher
encodes one packet per step and the page draws it into three canvases: the two 64x64 frames as raw
gray pixels (no decoding), the scene as one JPEG.

A packet: a 4-byte big-endian header length, the header (JSON: ``step``, ``parts``, each
``{"slot", "format", "width", "height", "bytes"}``, ``format`` ``gray`` or ``jpeg``, and optionally
``status``, the line of counters the page shows under the frames), then each part's bytes in the
header's order. A tab that falls behind gets the newest packet, never a queue of old ones.
"""

from __future__ import annotations

import asyncio
import json
import struct
import threading

import cv2
import numpy as np

from studio.envs import to_uint8

JPEG_QUALITY = 75


def encode_frames(step: int, scene: np.ndarray, obs: np.ndarray, predicted: np.ndarray | None, status: str | None = None) -> bytes:
    """One packet: ``scene`` (H, W, 3) uint8 RGB as JPEG; ``obs`` and ``predicted`` (64, 64) floats in
    [0, 1] as raw gray bytes (``predicted`` None: left out); ``status``: the counters line (None: left out)."""
    parts, payloads = [], []
    ok, jpeg = cv2.imencode(".jpg", cv2.cvtColor(np.ascontiguousarray(scene), cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])
    if not ok:
        raise ValueError("the scene could not be encoded as JPEG")
    parts.append({"slot": "scene", "format": "jpeg", "width": scene.shape[1], "height": scene.shape[0], "bytes": len(jpeg)})
    payloads.append(jpeg.tobytes())
    for slot, frame in (("input", obs), ("predicted", predicted)):
        if frame is None:
            continue
        gray = np.ascontiguousarray(to_uint8(frame))
        parts.append({"slot": slot, "format": "gray", "width": gray.shape[1], "height": gray.shape[0], "bytes": gray.size})
        payloads.append(gray.tobytes())
    header = {"step": int(step), "parts": parts}
    if status is not None:
        header["status"] = status
    encoded = json.dumps(header).encode()
    return b"".join([struct.pack(">I", len(encoded)), encoded, *payloads])


def decode_frames(packet: bytes) -> tuple[dict, dict[str, np.ndarray]]:
    """The header and each slot's image (scene (H, W, 3) RGB, gray frames (H, W)) of ``encode_frames``' packet."""
    (length,) = struct.unpack(">I", packet[:4])
    header = json.loads(packet[4 : 4 + length])
    images, at = {}, 4 + length
    for part in header["parts"]:
        data = np.frombuffer(packet[at : at + part["bytes"]], np.uint8)
        at += part["bytes"]
        if part["format"] == "jpeg":
            images[part["slot"]] = cv2.cvtColor(cv2.imdecode(data, cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
        else:
            images[part["slot"]] = data.reshape(part["height"], part["width"])
    return header, images


class FrameHub:
    """The newest packet, published from any thread, awaited by any number of websocket senders."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._version = 0
        self._packet: bytes | None = None
        self._waiters: set[tuple[asyncio.AbstractEventLoop, asyncio.Event]] = set()

    def publish(self, packet: bytes) -> None:
        with self._lock:
            self._version += 1
            self._packet = packet
            waiters = list(self._waiters)
        for loop, event in waiters:
            try:
                loop.call_soon_threadsafe(event.set)
            except RuntimeError:  # that loop has closed; its sender is gone
                pass

    def latest(self) -> tuple[int, bytes | None]:
        with self._lock:
            return self._version, self._packet

    async def next(self, after: int, timeout: float) -> tuple[int, bytes] | None:
        """The newest packet once its version is above ``after``; None if none came within ``timeout`` seconds."""
        event = asyncio.Event()
        waiter = (asyncio.get_running_loop(), event)
        with self._lock:
            self._waiters.add(waiter)
        try:
            while True:
                event.clear()
                version, packet = self.latest()
                if version > after and packet is not None:
                    return version, packet
                try:
                    await asyncio.wait_for(event.wait(), timeout)
                except TimeoutError:
                    return None
        finally:
            with self._lock:
                self._waiters.discard(waiter)
