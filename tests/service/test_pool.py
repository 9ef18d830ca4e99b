"""The worker pool with real subprocesses: a bounded queue, the deadline, replacement of a
worker that runs late or dies. The worker here speaks the real frame protocol and sleeps as
told, so every case is exact."""

from __future__ import annotations

import asyncio
import os
import signal
import sys

import pytest

from visloc.service.pool import PoolBusyError, QueryTimeoutError, WorkerError, WorkerPool

SLEEPER = """
import json, os, sys, time
from visloc.service.frames import ACKNOWLEDGED, read_frame, write_frame
out = sys.stdout.buffer
write_frame(out, json.dumps({"ready": True}).encode())
while True:
    header = read_frame(sys.stdin.buffer)
    image = read_frame(sys.stdin.buffer) if header is not None else None
    if image is None:
        break
    write_frame(out, ACKNOWLEDGED)
    request = json.loads(header)
    if request.get("die"):
        os._exit(3)
    time.sleep(request.get("sleep", 0))
    body = {"pid": os.getpid(), "bytes": len(image)}
    write_frame(out, json.dumps({"status": 200, "body": body}).encode())
"""


def _pool(**options) -> WorkerPool:
    return WorkerPool([sys.executable, "-c", SLEEPER], **options)


def test_queries_run_in_parallel_and_the_queue_is_bounded():
    async def scenario():
        pool = _pool(size=2, max_waiting=1, deadline_s=10)
        await pool.start()
        try:
            slow = [asyncio.create_task(pool.locate({"sleep": 1.0}, b"abc")) for _ in range(3)]
            await asyncio.sleep(0.3)  # two run, one waits: the queue is full
            with pytest.raises(PoolBusyError):
                await pool.locate({}, b"")
            replies = await asyncio.gather(*slow)
            assert len({r["body"]["pid"] for r in replies}) == 2  # both workers answered
            assert [r["body"]["bytes"] for r in replies] == [3, 3, 3]
            assert pool.snapshot()["refused"] == 1 and pool.snapshot()["served"] == 3
        finally:
            await pool.close()

    asyncio.run(scenario())


def test_a_late_or_dead_worker_is_replaced():
    async def scenario():
        pool = _pool(size=1, max_waiting=4, deadline_s=0.5)
        await pool.start()
        try:
            first = (await pool.locate({}, b""))["body"]["pid"]
            with pytest.raises(QueryTimeoutError):
                await pool.locate({"sleep": 5}, b"")
            second = (await pool.locate({}, b""))["body"]["pid"]
            assert second != first  # the late worker was killed and replaced
            with pytest.raises(WorkerError):
                await pool.locate({"die": True}, b"")
            third = (await pool.locate({}, b""))["body"]["pid"]
            assert third not in (first, second)
            stats = pool.snapshot()
            assert (stats["timeouts"], stats["restarts"]) == (1, 2)
        finally:
            await pool.close()

    asyncio.run(scenario())


def test_a_worker_that_cannot_start_is_an_error():
    async def scenario():
        pool = WorkerPool(
            [sys.executable, "-c", "import sys; sys.exit(1)"], size=1, max_waiting=1, deadline_s=1
        )
        with pytest.raises(WorkerError):
            await pool.start()

    asyncio.run(scenario())


def test_a_worker_killed_while_idle_is_replaced_before_a_query_reaches_it(capsys):
    async def scenario():
        pool = _pool(size=1, max_waiting=4, deadline_s=5)
        await pool.start()
        try:
            first = (await pool.locate({}, b""))["body"]["pid"]
            os.kill(first, signal.SIGKILL)
            for _ in range(100):  # its watcher notices and starts another
                await asyncio.sleep(0.05)
                if pool.snapshot()["restarts"] == 1 and pool.snapshot()["idle"] == 1:
                    break
            reply = await pool.locate({}, b"x")  # answered, not WorkerError
            assert reply["body"]["pid"] != first and pool.snapshot()["restarts"] == 1
        finally:
            await pool.close()
        return first

    first = asyncio.run(scenario())
    said = capsys.readouterr().err
    assert f"a worker (pid {first}) exited (signal 9); starting another" in said
    assert "Unknown child process" not in said


def test_a_worker_killed_while_idle_gets_no_query_and_is_not_counted():
    """Right after an idle worker is killed, queries still go to the live one (never a
    WorkerError), and the pool counts live workers only (the dead one left the idle queue)."""

    async def scenario():
        pool = _pool(size=2, max_waiting=8, deadline_s=10)
        await pool.start()
        try:
            for _ in range(6):
                victim = (await pool.locate({}, b""))["body"]["pid"]
                os.kill(victim, signal.SIGKILL)
                reply = await pool.locate({}, b"x")  # at once: no sleep for the watcher
                assert reply["status"] == 200 and reply["body"]["pid"] != victim
                await asyncio.sleep(0.05)
                snapshot = pool.snapshot()
                assert snapshot["idle"] <= snapshot["workers"] <= 2, snapshot
            for _ in range(100):  # every dead one replaced
                if pool.snapshot()["workers"] == 2 and pool.snapshot()["idle"] == 2:
                    break
                await asyncio.sleep(0.05)
            assert pool.snapshot()["workers"] == pool.snapshot()["idle"] == 2
            assert pool.snapshot()["restarts"] == 6
        finally:
            await pool.close()

    asyncio.run(scenario())
