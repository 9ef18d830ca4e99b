"""Map shards in Ray actors: the map held once on a cluster, shared by every caller.

Shard k of n of a map is a detached, named actor (:class:`visloc.methods.placevote.sharding.
StoredShard` made remote): it reads its share of the images (balanced by feature count) and
its rows of the image index from the database once and stays up. Any process connected to
the cluster — several ``visloc serve`` front ends, their workers, a script — attaches to the
same shards by name, and the first to ask creates them. A shard that dies is restarted by
Ray (it reloads from the database) and the calls it had are retried, a bounded number of
times; past that, or past the timeout, the query fails with a clear error.

The database must be reachable from every node: a SQLite file only when all nodes see the
same file system, PostgreSQL otherwise (docs/cluster.md).
"""

from __future__ import annotations

import hashlib
import os
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

import numpy as np

from visloc.config import DB_ENVIRONMENT
from visloc.engine.ray_executor import NAMESPACE, connect, ray_module
from visloc.errors import IncompatibleMapError, OptionError, ServiceError, VislocError
from visloc.index.binary_tree import WordTree, stored_tree
from visloc.methods.placevote.index import KEY
from visloc.methods.placevote.sharding import ShardSet, StoredShard
from visloc.store import MapData, MapStore

#: A shard is restarted at most this often, and a call retried this often, before a query
#: fails: a shard that crashes on every load must not loop for ever.
MAX_RESTARTS = 3
MAX_RETRIES = 3


class RayShard(StoredShard):
    """A stored shard that also says which cluster node it runs on. It reads the database URL
    from its environment (the actor's runtime environment), not from its arguments, which
    Ray shows in its dashboard and state API, so a password in the URL stays out of them."""

    def __init__(self, map_name: str, number: int, count: int, cache_mb: int) -> None:
        super().__init__(os.environ[DB_ENVIRONMENT], map_name, number, count, cache_mb)

    def stats(self) -> dict[str, Any]:
        """The shard's stats and its node."""
        import ray

        return {**super().stats(), "node": ray.get_runtime_context().get_node_id()[:12]}


def cluster_address() -> str:
    """The address other processes can connect to (``host:port`` of the cluster's GCS)."""
    return str(ray_module().get_runtime_context().gcs_address)


def shard_name(url: str, map_name: str, number: int, count: int) -> str:
    """The actor name of shard ``number`` (0-based) of ``count`` of a map in a database."""
    digest = hashlib.sha256(url.encode()).hexdigest()[:10]
    return f"{map_name}@{digest}:{number + 1}/{count}"


@contextmanager
def _errors_to_visloc(ray: Any, what: str, timeout: float) -> Iterator[None]:
    """Ray's failures as visloc errors: a shard's own visloc error as it is, the rest 503."""
    try:
        yield
    except ray.exceptions.GetTimeoutError:
        raise ServiceError(f"{what}: the shards did not answer within {timeout:g} s") from None
    except ray.exceptions.RayTaskError as exc:
        cause = getattr(exc, "cause", None)
        if isinstance(cause, VislocError):
            raise cause from None
        raise ServiceError(f"{what}: a shard failed: {str(exc).splitlines()[0]}") from None
    except ray.exceptions.RayActorError as exc:
        raise ServiceError(f"{what}: a shard is down: {' '.join(str(exc).split())[:300]}") from None


def attach_shards(map_data: MapData, method_options: Any) -> tuple[WordTree, ShardSet]:
    """The map's vocabulary tree (read here) and its shards on the cluster of
    ``executor.ray_address``, created where they do not exist yet (``shards.*``)."""
    options = method_options.shards
    if not map_data.source:
        raise OptionError("shards on a cluster need a map stored in a database")
    ray = connect(method_options.executor.ray_address)
    url, name = map_data.source, map_data.info.name
    with MapStore.open(url) as store:
        found = store.load_artefact(name, KEY, "index", prefix="tree.")
    if found is None:
        raise IncompatibleMapError(
            f"map {name!r} has no visloc index: run 'visloc map index --map {name}'"
        )
    tree = stored_tree(found[1], "tree.")
    count = options.count or max(1, int(ray.cluster_resources().get("CPU", 1)))
    # BLAS threads per shard: the cluster's CPUs shared among the shards (Ray's default for
    # an actor without CPUs is one thread; one shard on a 2-core machine matched 1.3x slower).
    threads = options.threads or max(1, int(ray.cluster_resources().get("CPU", 1)) // count)
    remote = ray.remote(RayShard)
    # Shard k on node k mod n of the nodes alive now, not by CPUs: shards are memory, and
    # may outnumber the CPUs. (A soft affinity let Ray stack them on one node.) A shard
    # whose node is gone fails its calls; the next front end to attach places it anew.
    nodes = sorted(n["NodeID"] for n in ray.nodes() if n.get("Alive"))
    from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy

    handles = [
        remote.options(
            name=shard_name(url, name, k, count),
            namespace=NAMESPACE,
            lifetime="detached",
            get_if_exists=True,
            max_restarts=MAX_RESTARTS,
            max_task_retries=MAX_RETRIES,
            max_concurrency=2,
            num_cpus=0,
            scheduling_strategy=NodeAffinitySchedulingStrategy(nodes[k % len(nodes)], soft=False),
            runtime_env={"env_vars": {"OMP_NUM_THREADS": str(threads), DB_ENVIRONMENT: url}},
        ).remote(name, k, count, method_options.memory.matchable_cache_mb)
        for k in range(count)
    ]
    timeout = options.timeout_s
    what = f"map {name!r}"
    with _errors_to_visloc(ray, what, timeout):
        owned = ray.get([h.owned.remote() for h in handles], timeout=timeout)
        known = {i.id for i in map_data.images}
        if {int(i) for ids in owned for i in ids} - known or sum(map(len, owned)) < len(known):
            # Shards that came up before the map changed follow it now.
            ray.get([h.sync.remote() for h in handles], timeout=timeout)
            owned = ray.get([h.owned.remote() for h in handles], timeout=timeout)

    def call(requests: list[tuple[int, str, tuple[Any, ...]]]) -> list[Any]:
        refs = [getattr(handles[k], method).remote(*args) for k, method, args in requests]
        with _errors_to_visloc(ray, what, timeout):
            return list(ray.get(refs, timeout=timeout))

    return tree, ShardSet(count, call, [np.asarray(o) for o in owned], share=ray.put)


def _shard_order(name: str) -> tuple[str, int, int]:
    """Shard names by map, then numerically by count and number ("2/12" before "10/12")."""
    where, _, shard = name.rpartition(":")
    number, _, count = shard.partition("/")
    if number.isdigit() and count.isdigit():
        return where, int(count), int(number)
    return name, 0, 0


def _shard_actors(ray: Any, map_name: str | None) -> list[tuple[str, Any]]:
    names = sorted(
        (
            a["name"] if isinstance(a, dict) else a
            for a in ray.util.list_named_actors(all_namespaces=True)
            if not isinstance(a, dict) or a.get("namespace") == NAMESPACE
        ),
        key=_shard_order,
    )
    chosen = [n for n in names if map_name is None or n.split("@", 1)[0] == map_name]
    return [(n, ray.get_actor(n, namespace=NAMESPACE)) for n in chosen]


def shard_status(
    address: str, map_name: str | None = None, timeout: float = 30.0
) -> list[dict[str, Any]]:
    """Every shard on the cluster (of one map, or all): its stats, or why it did not answer."""
    ray = connect(address)
    out = []
    for name, handle in _shard_actors(ray, map_name):
        try:
            stats = ray.get(handle.stats.remote(), timeout=timeout)
        except (ray.exceptions.RayError, TimeoutError) as exc:
            stats = {"error": " ".join(str(exc).split())[:200]}
        out.append({"name": name, **stats})
    return out


def sync_shards(address: str, map_name: str, timeout: float = 600.0) -> list[dict[str, Any]]:
    """Every shard of a map follows the stored map (images added or removed since): only
    the shard that owns new images reads them; the others take the new idf."""
    ray = connect(address)
    actors = _shard_actors(ray, map_name)
    with _errors_to_visloc(ray, f"map {map_name!r}", timeout):
        results = ray.get([h.sync.remote() for _, h in actors], timeout=timeout)
    return [{"name": n, **r} for (n, _), r in zip(actors, results, strict=True)]


def stop_shards(address: str, map_name: str | None = None) -> list[str]:
    """Kill the shards (of one map, or all) for good; returns their names."""
    ray = connect(address)
    actors = _shard_actors(ray, map_name)
    for _, handle in actors:
        ray.kill(handle, no_restart=True)
    return [n for n, _ in actors]
