"""The load test's client (run by bench/service_load.py through locust): each simulated user
posts held-out 7-Scenes frames to /locate in turn, and now and then asks /health."""

from __future__ import annotations

from locust import HttpUser, between, task

from load_queries import next_query


class PhoneUser(HttpUser):
    wait_time = between(0.0, 0.05)

    @task(10)
    def locate(self) -> None:
        image = next_query()
        with self.client.post(
            "/locate", files={"image": ("q.jpg", image, "image/jpeg")}, catch_response=True
        ) as response:
            # 503 with Retry-After is the pool saying "full": counted, not a failure of ours.
            if response.status_code == 503:
                response.success()

    @task(1)
    def health(self) -> None:
        self.client.get("/health", name="/health")
