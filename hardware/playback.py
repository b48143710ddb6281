"""A RealSense recording (`--camera bag:FILE`) played frame set by frame set at the reader's pace, losing none.

librealsense's pipeline drops frame sets of a recording, even with its playback set to non-real-time
(measured here: one run in twenty on a loaded machine lost one of its eight frame sets; librealsense issue
#1180 gives the maintainers' advice, the one followed here). So the recording's sensors are started on
their own, with the playback paused until both have started. Each frame goes into a small queue whose `put`
blocks while the reader is behind, which holds the non-real-time playback back instead of dropping; colour
and depth frames are paired by frame number into a composite frame set, the kind the pipeline gives and
`rs.align` takes.
"""

from __future__ import annotations

import queue
import threading
from pathlib import Path
from typing import Any

QUEUED_FRAMES = 4  # frames the playback may run ahead of its reader (a few MB of 640 x 480 colour and depth)
POLL_S = 0.1  # how often a blocked playback looks whether its reader has closed


class PlaybackError(RuntimeError):
    """The recording holds no colour and depth streams, or a frame came too late."""


class Playback:
    """The frame sets of the recording at `path`, in order: `next_frames()` gives the next one, or None once
    the recording has played to its end. `colour_profile` and `depth_sensor`: the recorded streams' own."""

    def __init__(self, rs: Any, path: str | Path, timeout_s: float):
        self._rs, self._timeout_s = rs, timeout_s
        self._queue: queue.Queue[Any] = queue.Queue(maxsize=QUEUED_FRAMES)
        self._closed = threading.Event()
        self._pending: dict[int, dict[Any, Any]] = {}  # frame number -> {stream: frame} until both have come
        device = rs.context().load_device(str(path))
        self._playback = device.as_playback()
        self._playback.set_real_time(False)  # each frame waits for the callback before the next is read
        wanted = (rs.stream.color, rs.stream.depth)
        streams = {  # stream -> (its sensor, its recorded profile)
            profile.stream_type(): (sensor, profile)
            for sensor in device.query_sensors()
            for profile in sensor.get_stream_profiles()
            if profile.stream_type() in wanted
        }
        if set(streams) != set(wanted):
            raise PlaybackError(f"it records {sorted(str(s) for s in streams)}, not colour and depth")
        self.colour_profile = streams[rs.stream.color][1]
        self.depth_sensor = streams[rs.stream.depth][0]
        self._sensors = [sensor for sensor, _ in streams.values()]
        self._paired: list[Any] = []
        self._composer = rs.processing_block(self._compose)
        self._sets = rs.frame_queue(1)
        self._composer.start(self._sets)
        # The playback runs from its first sensor's start: paused until both have started, or the other
        # stream's first frames would be played to no one (measured: 4 of 8 frame sets lost, 0.3 s apart).
        self._playback.pause()
        for sensor, profile in streams.values():
            sensor.open(profile)
            sensor.start(self._arrived)
        self._playback.resume()

    def next_frames(self) -> Any:
        """The next frame set (colour and depth), or None at the recording's end."""
        rs = self._rs
        while True:
            for number in sorted(self._pending):
                frames = self._pending[number]
                if len(frames) == 2:
                    del self._pending[number]
                    self._paired = [frames[rs.stream.depth], frames[rs.stream.color]]
                    self._composer.invoke(frames[rs.stream.color])
                    return self._sets.wait_for_frame().as_frameset()
            frame = self._next_frame()
            if frame is None:
                return None
            self._pending.setdefault(frame.get_frame_number(), {})[frame.get_profile().stream_type()] = frame

    def close(self) -> None:
        self._closed.set()
        while not self._queue.empty():  # lets a callback blocked in put return, so that its sensor can stop
            self._queue.get_nowait()
        for sensor in self._sensors:
            for step in (sensor.stop, sensor.close):
                try:
                    step()
                except RuntimeError:  # stopped already at the recording's end (and closed, or not)
                    pass

    def _next_frame(self) -> Any:
        """The next frame the playback gave, None once it has stopped with none left."""
        waited = 0.0
        while True:
            try:
                return self._queue.get(timeout=POLL_S)
            except queue.Empty:
                # The playback stops only after its last frame's callback has returned, so a frame it gave
                # is in the queue before its status says stopped.
                if self._playback.current_status() == self._rs.playback_status.stopped and self._queue.empty():
                    return None
                waited += POLL_S
                if waited >= self._timeout_s:
                    raise PlaybackError(f"no frame within {self._timeout_s:.0f} s while the recording plays") from None

    def _arrived(self, frame: Any) -> None:
        frame.keep()  # ours after the callback returns, not the playback's frame pool's
        while not self._closed.is_set():
            try:
                self._queue.put(frame, timeout=POLL_S)
                return
            except queue.Full:
                continue

    def _compose(self, frame: Any, source: Any) -> None:
        source.frame_ready(source.allocate_composite_frame(self._paired))
