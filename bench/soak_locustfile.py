"""The soak test's client (bench/soak.py runs it through locust): each user posts held-out
7-Scenes frames to /locate, and when the pool says it is full (503 with Retry-After) waits as
long as it is told before it tries again. Any other refusal, or a 503 without Retry-After, is a
failure."""

from __future__ import annotations

import time

from locust import HttpUser, between, task

from load_queries import next_query


class PatientPhone(HttpUser):
    wait_time = between(0.0, 0.05)

    @task
    def locate(self) -> None:
        image = next_query()
        with self.client.post(
            "/locate", files={"image": ("q.jpg", image, "image/jpeg")}, catch_response=True
        ) as response:
            retry_after = response.headers.get("Retry-After")
            if response.status_code == 503 and retry_after is not None:
                # Counted apart from the answers (the name), and honoured.
                response.request_meta["name"] = "/locate 503 retry-after"
                response.success()
                time.sleep(float(retry_after))  # gevent's, under locust
            elif response.status_code != 200:
                response.failure(f"{response.status_code}: {response.text[:120]}")
