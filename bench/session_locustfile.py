"""The tracking-session client (run by bench/session_load.py through locust): each simulated
phone opens a session, then sends the kitchen's second pass as a camera stream at a fixed
frame rate (``$VISLOC_FRAME_RATE`` frames a second), in order, and closes it at the end."""

from __future__ import annotations

import os
import time

from locust import HttpUser, constant_pacing, events, task

from load_queries import stream_frames

FRAMES = stream_frames()
RATE = float(os.environ.get("VISLOC_FRAME_RATE", "2"))


class FollowingPhone(HttpUser):
    wait_time = constant_pacing(1.0 / RATE)

    def on_start(self) -> None:
        reply = self.client.post("/sessions", name="/sessions")
        self.session = reply.json()["session"] if reply.status_code == 201 else None
        self.frame = 0
        self.started = time.monotonic()

    @task
    def send_frame(self) -> None:
        if self.session is None:
            return
        image = FRAMES[self.frame % len(FRAMES)]
        self.frame += 1
        with self.client.post(
            f"/sessions/{self.session}/frames",
            files={"image": ("f.jpg", image, "image/jpeg")},
            data={"timestamp": f"{time.monotonic() - self.started:.3f}"},
            name="/sessions/{id}/frames",
            catch_response=True,
        ) as response:
            if response.status_code == 200:
                events.request.fire(  # the tracked status, counted by name
                    request_type="STATUS",
                    name=response.json()["status"],
                    response_time=0,
                    response_length=0,
                    exception=None,
                    context={},
                )

    def on_stop(self) -> None:
        if self.session is not None:
            self.client.delete(f"/sessions/{self.session}", name="/sessions/{id}")
