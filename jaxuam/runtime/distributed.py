"""Several processes, one global mesh: ``jax.distributed`` on CPU, from flags or the environment.

A user who outgrows one machine runs the same command on several (or several times on one):

* ``--coordinator HOST:PORT --num-processes N --process-id I`` on every process, or
* the environment variables ``JAX_COORDINATOR_ADDRESS``, ``JAX_NUM_PROCESSES`` and
  ``JAX_PROCESS_ID`` (flags win), or
* ``--coordinator auto`` under Slurm or Open MPI, where JAX reads the job's own variables.

CPU processes exchange data with gloo (``jax_cpu_collectives_implementation``). After
``initialize`` ``jax.devices()`` lists every process's devices (one global mesh);
``global_array`` (``put`` for a pytree) puts a host array that every process holds on a sharding
of that mesh, and ``gather`` brings a sharded result back to every process. Only process 0 writes files
(``is_writer``).
"""

from __future__ import annotations

import argparse
import os
import re
from dataclasses import dataclass

import numpy as np

from jaxuam.errors import UserError
from jaxuam.runtime import rendezvous

ENV_COORDINATOR = "JAX_COORDINATOR_ADDRESS"
ENV_NUM_PROCESSES = "JAX_NUM_PROCESSES"
ENV_PROCESS_ID = "JAX_PROCESS_ID"
AUTO = "auto"
"""``--coordinator auto``: let JAX detect the cluster (Slurm, Open MPI)."""

INIT_TIMEOUT_S = 120
"""How long a process waits for the others to join, seconds."""

MAX_JOIN_TIMEOUT_S = 86_400.0
"""The longest ``--join-timeout-s``, seconds (a day: the processes of one run start together;
sockets and JAX's service cannot wait for ever, 1e12 s overflows a timestamp)."""


@dataclass(frozen=True)
class Cluster:
    """How this process joins a multi-process run (``None`` everywhere: auto-detection)."""

    coordinator: str | None
    num_processes: int | None
    process_id: int | None


def add_flags(parser: argparse.ArgumentParser) -> None:
    """The ``--coordinator``, ``--num-processes`` and ``--process-id`` flags of a CLI."""
    g = parser.add_argument_group("several processes (jax.distributed; default: one process)")
    g.add_argument("--coordinator", default=None, metavar="HOST:PORT",
                   help=f"address of process 0 (or '{AUTO}' under Slurm / Open MPI; "
                   f"default: ${ENV_COORDINATOR})")
    g.add_argument("--num-processes", type=int, default=None, metavar="N",
                   help=f"processes in the run (default: ${ENV_NUM_PROCESSES})")
    g.add_argument("--process-id", type=int, default=None, metavar="I",
                   help=f"this process, 0..N-1 (default: ${ENV_PROCESS_ID})")
    g.add_argument("--join-timeout-s", type=float, default=INIT_TIMEOUT_S, metavar="S",
                   help="how long the processes wait for each other to start (at most "
                   f"{MAX_JOIN_TIMEOUT_S:,.0f})")


def _env_int(name: str) -> int | None:
    value = os.environ.get(name)
    if value is None or not value.strip():
        return None
    if not re.fullmatch(r"\s*\d+\s*", value):
        raise ValueError(f"${name} must be a non-negative integer, got {value!r}")
    return int(value)


def cluster_from(args: argparse.Namespace) -> Cluster | None:
    """The cluster the flags and environment describe, or ``None`` for a single process.

    Raises ``ValueError`` for an incomplete or inconsistent description.
    """
    coordinator = args.coordinator or os.environ.get(ENV_COORDINATOR) or None
    n = args.num_processes if args.num_processes is not None else _env_int(ENV_NUM_PROCESSES)
    pid = args.process_id if args.process_id is not None else _env_int(ENV_PROCESS_ID)
    if coordinator is None:
        if n is not None or pid is not None:
            raise ValueError("--num-processes / --process-id need --coordinator HOST:PORT "
                             f"(or ${ENV_COORDINATOR})")
        return None
    if n is not None and n < 1:
        raise ValueError(f"--num-processes must be >= 1, got {n}")
    if n is not None and pid is not None and not 0 <= pid < n:
        raise ValueError(f"--process-id must be in [0, {n - 1}] for {n} processes, got {pid}")
    if coordinator == AUTO:
        return Cluster(None, n, pid)
    if not re.fullmatch(r"[^:\s]+:\d{1,5}", coordinator):
        raise ValueError(f"--coordinator must be HOST:PORT or {AUTO}, got {coordinator!r}")
    if n is None or pid is None:
        raise ValueError("--coordinator HOST:PORT needs --num-processes and --process-id "
                         f"(or ${ENV_NUM_PROCESSES} and ${ENV_PROCESS_ID})")
    return Cluster(coordinator, n, pid)


def initialize(cluster: Cluster | None, timeout_s: float = INIT_TIMEOUT_S) -> None:
    """Join the run ``cluster`` describes (nothing for a single process).

    With an explicit coordinator the processes meet first (``rendezvous.meet``: a taken port or
    a process that does not start within ``timeout_s`` is a ``RendezvousError``, and a process
    lost later stops the others in one line). Call before JAX first uses a device, after the host
    device count is set.
    """
    if cluster is None:
        return
    import jax

    if cluster.coordinator is not None:
        rendezvous.meet(cluster.coordinator, cluster.num_processes, cluster.process_id, timeout_s)
    jax.config.update("jax_cpu_collectives_implementation", "gloo")
    jax.distributed.initialize(coordinator_address=cluster.coordinator,
                               num_processes=cluster.num_processes,
                               process_id=cluster.process_id,
                               initialization_timeout=max(int(timeout_s), 1))


class JoinError(UserError, RuntimeError):
    """A cluster that is described wrongly or cannot be joined."""


def join(args: argparse.Namespace) -> None:
    """``initialize`` the cluster the CLI's ``args`` describe.

    A bad description, or a cluster that cannot be joined (``--coordinator auto`` outside Slurm or
    Open MPI, no answer from the coordinator), is a ``JoinError``.
    """
    try:
        cluster = cluster_from(args)
    except ValueError as err:
        raise JoinError(str(err)) from err
    timeout_s = getattr(args, "join_timeout_s", INIT_TIMEOUT_S)
    if not 0 < timeout_s <= MAX_JOIN_TIMEOUT_S:
        raise JoinError(f"--join-timeout-s must be in (0, {MAX_JOIN_TIMEOUT_S:,.0f}] seconds, "
                        f"got {timeout_s:g}")
    try:
        initialize(cluster, timeout_s)
    except rendezvous.RendezvousError as err:
        raise JoinError(str(err)) from None
    except (ValueError, RuntimeError) as err:
        where = ("--coordinator auto found no cluster job to join (JAX detects Slurm, Open MPI "
                 "and mpi4py); give --coordinator HOST:PORT, --num-processes and --process-id"
                 if cluster.coordinator is None else
                 f"could not join the run at {cluster.coordinator}")
        reason = " ".join(str(err).split())[:200]
        raise JoinError(f"{where} ({reason})") from err


def leave() -> None:
    """Tell the other processes this one ends normally (``rendezvous.leave``); call on success."""
    rendezvous.leave()


def is_writer() -> bool:
    """Whether this process writes files and prints results (process 0)."""
    import jax

    return jax.process_index() == 0


def global_array(host: np.ndarray, sharding):
    """``host`` (the same on every process) as one array laid out by ``sharding``."""
    import jax

    host = np.asarray(host)
    return jax.make_array_from_callback(host.shape, sharding, lambda index: host[index])


def put(tree, sharding):
    """``global_array`` of every leaf of ``tree`` (the same on every process)."""
    import jax

    return jax.tree_util.tree_map(lambda x: global_array(np.asarray(x), sharding), tree)


def gather(tree):
    """Every leaf of ``tree`` (global arrays) as a whole numpy array, on every process."""
    import jax
    from jax.experimental import multihost_utils

    if jax.process_count() == 1:
        return jax.tree_util.tree_map(np.asarray, tree)
    return jax.tree_util.tree_map(np.asarray, multihost_utils.process_allgather(tree, tiled=True))
