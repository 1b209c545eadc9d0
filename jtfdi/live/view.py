"""A throttled live MeshCat view: the loop hands over the latest state; a thread of its own draws it."""

from __future__ import annotations

import threading
import time
from collections.abc import Iterable
from typing import Any

import numpy as np

from .._checks import positive
from ..model.robot import Robot


class LiveView:
    """Draws the arm at most `fps` times a second, from the latest state only, in its own thread.

    `publish` (called by the monitor in its loop, each sample) stores a reference to
    the latest `q` and the active joints and returns: it never waits for the drawing,
    and states that arrive between two frames are skipped, not queued.

    Args:
        robot: the robot.
        fps: frames per second at most [1/s].
        viewer: anything with `show(q, red)` (default: a new `jtfdi.views.Viewer`, which
            starts its own MeshCat server; `url` is its address).

    Attributes:
        frames: frames drawn so far.
        errors: drawing errors caught in the thread (the loop never sees them).
    """

    def __init__(self, robot: Robot, *, fps: float = 20.0, viewer: Any = None) -> None:
        self.fps = positive(fps, "fps")
        if viewer is None:
            from ..views.viz import Viewer

            viewer = Viewer(robot)
        self.viewer = viewer
        self.frames = 0
        self.errors: list[BaseException] = []
        self._latest: tuple[np.ndarray, frozenset[int]] | None = None
        self._wake = threading.Event()
        self._closed = threading.Event()
        self._thread = threading.Thread(target=self._loop, name="jtfdi-live-view", daemon=True)
        self._thread.start()

    @property
    def url(self) -> str:
        """The viewer's page address (empty if the viewer has none)."""
        return str(getattr(self.viewer, "url", ""))

    def publish(self, q: np.ndarray, joints: Iterable[int] = ()) -> None:
        """Hand over the latest state (cheap; never blocks): `q` (n,) [rad], the joints to draw red."""
        self._latest = (np.array(q, dtype=float), frozenset(joints))
        self._wake.set()

    def _loop(self) -> None:
        period = 1.0 / self.fps
        while not self._closed.is_set():
            if not self._wake.wait(timeout=0.5):
                continue
            self._wake.clear()
            latest = self._latest
            if latest is None:
                continue
            start = time.monotonic()
            try:
                self.viewer.show(latest[0], latest[1])
                self.frames += 1
            except Exception as err:  # a broken browser link must not reach the loop
                self.errors.append(err)
            rest = period - (time.monotonic() - start)
            if rest > 0:
                self._closed.wait(rest)

    def close(self) -> None:
        """Stop the drawing thread (and the viewer, if it has `close`)."""
        self._closed.set()
        self._wake.set()
        self._thread.join(timeout=5)
        close = getattr(self.viewer, "close", None)
        if callable(close):
            close()

    def __enter__(self) -> LiveView:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
