"""The front end's pool of worker processes: a bounded queue, a deadline per query, and a
replacement for every worker that dies or runs past its deadline.

The pool knows which workers live: a worker's process sentinel (a pidfd, on Linux) takes it out
of the idle queue the moment it dies, its watcher replaces it, ``snapshot`` counts live workers
only, and a query whose worker turned out dead before the query reached it (its pipe closed)
goes to the next live one."""

from __future__ import annotations

import asyncio
import contextlib
import json
import os
import sys
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Any

from visloc.service.frames import ACKNOWLEDGED, MAX_FRAME
from visloc.service.frames import FRAME_LENGTH as _LENGTH


class PoolBusyError(Exception):
    """Every worker is busy and the queue is full."""


class QueryTimeoutError(Exception):
    """A query ran past its deadline (its worker was replaced)."""


class WorkerError(Exception):
    """A worker died, or could not start."""


class _UndeliveredError(WorkerError):
    """The worker was dead before the query reached it (its pipe was closed): the query can
    go to another worker, since none has seen it."""


@dataclass(eq=False)  # held in a set: identity, not value
class _Process:
    process: asyncio.subprocess.Process
    served: int = 0
    busy: bool = False
    watcher: asyncio.Task[None] | None = None
    #: Set the moment its process exits (the sentinel), before the watcher reaps it.
    dead: bool = False
    sentinel: int | None = None

    @property
    def alive(self) -> bool:
        """Whether the process runs (as far as the sentinel and the watcher know)."""
        return not self.dead and self.process.returncode is None

    async def send(self, header: dict[str, Any], image: bytes) -> dict[str, Any]:
        stdin, stdout = self.process.stdin, self.process.stdout
        assert stdin is not None and stdout is not None
        payload = json.dumps(header).encode()
        try:
            stdin.write(_LENGTH.pack(len(payload)) + payload + _LENGTH.pack(len(image)) + image)
            await stdin.drain()
            acknowledged = await _read_frame(stdout)
        except (BrokenPipeError, ConnectionResetError, asyncio.IncompleteReadError) as exc:
            raise _UndeliveredError("the worker had stopped") from exc
        if acknowledged != ACKNOWLEDGED:
            raise WorkerError("the worker did not acknowledge the request")
        return await _read_reply(stdout)


async def _reap(process: asyncio.subprocess.Process) -> None:
    """Kill a worker process and wait for it (its pipes are closed with it)."""
    with contextlib.suppress(ProcessLookupError):
        process.kill()
    await process.wait()


async def _read_frame(stdout: asyncio.StreamReader) -> bytes:
    """One frame from a worker (IncompleteReadError where its pipe closed first)."""
    (length,) = _LENGTH.unpack(await stdout.readexactly(_LENGTH.size))
    if length > MAX_FRAME:
        raise WorkerError("the worker sent an oversized answer")
    return await stdout.readexactly(length)


async def _read_reply(stdout: asyncio.StreamReader) -> dict[str, Any]:
    try:
        return json.loads(await _read_frame(stdout))
    except asyncio.IncompleteReadError as exc:
        raise WorkerError("the worker stopped") from exc


@dataclass
class PoolStats:
    """What the pool has done."""

    workers: int = 0
    idle: int = 0
    waiting: int = 0
    served: int = 0
    restarts: int = 0
    timeouts: int = 0
    refused: int = 0
    started_at: float = field(default_factory=time.time)


class WorkerPool:
    """``size`` worker processes; at most ``max_waiting`` queries wait for one."""

    def __init__(
        self,
        command: list[str],
        *,
        size: int,
        max_waiting: int,
        deadline_s: float,
        start_timeout_s: float = 600.0,
        environment: dict[str, str] | None = None,
    ) -> None:
        self.command = command
        #: Variables the workers get beside the front end's own (secrets among them).
        self.environment = environment or {}
        self.size = size
        self.max_waiting = max_waiting
        self.deadline_s = deadline_s
        self.start_timeout_s = start_timeout_s
        self._idle: deque[_Process] = deque()
        self._ready = asyncio.Condition()  # notified whenever a worker becomes idle
        self._all: set[_Process] = set()
        self.stats = PoolStats(workers=size)
        self._closing = False

    async def _spawn(self) -> _Process:
        # One BLAS/OpenMP thread per worker: the pool, not each worker, uses the cores.
        env = dict(os.environ, OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1", MKL_NUM_THREADS="1")
        env.update(self.environment)
        process = await asyncio.create_subprocess_exec(
            *self.command,
            stdin=asyncio.subprocess.PIPE,
            stdout=asyncio.subprocess.PIPE,
            stderr=None,
            env=env,
            limit=MAX_FRAME,
        )
        assert process.stdout is not None
        try:
            ready = await asyncio.wait_for(_read_reply(process.stdout), self.start_timeout_s)
        except (TimeoutError, WorkerError) as exc:
            await _reap(process)
            raise WorkerError("a localization worker did not start") from exc
        if not ready.get("ready"):
            await _reap(process)
            raise WorkerError(ready.get("error") or "a localization worker did not start")
        worker = _Process(process)
        self._all.add(worker)
        self._watch_sentinel(worker)
        worker.watcher = asyncio.get_running_loop().create_task(self._watch(worker))
        return worker

    def _watch_sentinel(self, worker: _Process) -> None:
        """Mark the worker dead the moment its process exits (a pidfd becomes readable then;
        where there is none, the watcher's reaping tells, a little later)."""
        try:
            fd = os.pidfd_open(worker.process.pid)
        except (AttributeError, OSError):
            return
        worker.sentinel = fd
        asyncio.get_running_loop().add_reader(fd, self._died, worker)

    def _died(self, worker: _Process) -> None:
        worker.dead = True
        self._forget_sentinel(worker)
        with contextlib.suppress(ValueError):
            self._idle.remove(worker)
        self.stats.idle = self._live_idle()

    def _forget_sentinel(self, worker: _Process) -> None:
        if worker.sentinel is not None:
            asyncio.get_running_loop().remove_reader(worker.sentinel)
            os.close(worker.sentinel)
            worker.sentinel = None

    async def _watch(self, worker: _Process) -> None:
        """Replace a worker that dies on its own (killed, out of memory) as soon as it does,
        so that no query is handed to it first."""
        code = await worker.process.wait()
        self._died(worker)
        if self._closing or worker not in self._all or worker.busy:
            return  # closing, already being replaced, or its query will tell
        how = f"signal {-code}" if code < 0 else f"status {code}"
        print(
            f"visloc: a worker (pid {worker.process.pid}) exited ({how}); starting another",
            file=sys.stderr,
            flush=True,
        )
        await self._replace(worker)

    async def start(self) -> None:
        """Start every worker (and wait until each has loaded the map); if one cannot
        start, none is left running."""
        started = await asyncio.gather(
            *(self._spawn() for _ in range(self.size)), return_exceptions=True
        )
        failed = [s for s in started if isinstance(s, BaseException)]
        if failed:
            await self.close()
            raise failed[0]
        for worker in started:
            if isinstance(worker, _Process):
                await self._give_back(worker)

    async def _give_back(self, worker: _Process) -> None:
        """A worker ready for the next query (a dead one is its watcher's to replace)."""
        worker.busy = False
        if worker.alive and worker in self._all:
            self._idle.append(worker)
            async with self._ready:
                self._ready.notify()
        self.stats.idle = self._live_idle()

    def _live_idle(self) -> int:
        return sum(1 for w in self._idle if w.alive)

    async def _replace(self, worker: _Process) -> None:
        self._all.discard(worker)
        with contextlib.suppress(ValueError):
            self._idle.remove(worker)
        self._forget_sentinel(worker)
        await _reap(worker.process)
        if self._closing:
            return
        self.stats.restarts += 1
        try:
            fresh = await self._spawn()
        except WorkerError:
            print("visloc: a worker could not be restarted", file=sys.stderr)
            return
        await self._give_back(fresh)

    async def locate(self, header: dict[str, Any], image: bytes) -> dict[str, Any]:
        """One query on the next free worker: {"status", "body"}. Raises PoolBusyError when the
        queue is full, QueryTimeoutError past the deadline, WorkerError if the worker died
        while answering. A worker found dead before the query reached it is replaced and the
        query goes to the next live one."""
        for _attempt in range(self.size + 1):
            worker = await self._checkout()
            try:
                return await self._ask(worker, header, image)
            except _UndeliveredError:
                asyncio.get_running_loop().create_task(self._replace(worker))
        raise WorkerError("no worker could take the query")

    async def _checkout(self) -> _Process:
        """The next idle live worker, marked busy; PoolBusyError when the queue is full or
        none frees up within the deadline."""
        if not self._live_idle() and self.stats.waiting >= self.max_waiting:
            self.stats.refused += 1
            raise PoolBusyError()
        self.stats.waiting += 1
        try:
            worker = await self._next_alive()
        except TimeoutError as exc:
            self.stats.refused += 1
            raise PoolBusyError() from exc
        finally:
            self.stats.waiting -= 1
        worker.busy = True
        self.stats.idle = self._live_idle()
        return worker

    async def _ask(self, worker: _Process, header: dict[str, Any], image: bytes) -> dict[str, Any]:
        """One query on one worker; the worker goes back to the idle queue, or is replaced."""
        try:
            reply = await asyncio.wait_for(worker.send(header, image), self.deadline_s)
        except _UndeliveredError:
            raise
        except TimeoutError as exc:
            self.stats.timeouts += 1
            asyncio.get_running_loop().create_task(self._replace(worker))
            raise QueryTimeoutError() from exc
        except (WorkerError, ConnectionError, BrokenPipeError) as exc:
            asyncio.get_running_loop().create_task(self._replace(worker))
            raise WorkerError("the worker stopped while answering") from exc
        worker.served += 1
        self.stats.served += 1
        if reply.pop("restart", False):
            asyncio.get_running_loop().create_task(self._replace(worker))
        else:
            await self._give_back(worker)
        return reply

    async def _next_alive(self) -> _Process:
        """The next idle worker whose process is running (a dead one is its watcher's to
        replace); TimeoutError past the deadline."""
        async with asyncio.timeout(self.deadline_s), self._ready:
            while True:
                while self._idle:
                    worker = self._idle.popleft()
                    if worker.alive and worker in self._all:
                        return worker
                await self._ready.wait()

    def snapshot(self) -> dict[str, Any]:
        """The pool's state as JSON types: live workers only."""
        return {
            "workers": sum(1 for w in self._all if w.alive),
            "idle": self._live_idle(),
            "waiting": self.stats.waiting,
            "served": self.stats.served,
            "restarts": self.stats.restarts,
            "timeouts": self.stats.timeouts,
            "refused": self.stats.refused,
        }

    async def close(self) -> None:
        """Stop every worker."""
        self._closing = True
        for worker in list(self._all):
            self._forget_sentinel(worker)
        for worker in list(self._all):
            if worker.process.stdin is not None:
                worker.process.stdin.close()
        for worker in list(self._all):
            try:
                await asyncio.wait_for(worker.process.wait(), 10)
            except TimeoutError:
                await _reap(worker.process)
        self._all.clear()
