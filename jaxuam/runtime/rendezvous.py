"""A handshake before ``jax.distributed``, and a watch during the run: failures as one line.

Left to itself, JAX's distributed service turns a partner that never starts, or one that dies,
into a C++ fatal log and a SIGABRT a minute or two later, and a taken coordinator port into a
traceback. So before JAX joins, the processes meet over plain TCP on the coordinator's address:

* (one process alone only checks that ``HOST:PORT`` is free, as JAX's service binds it next)
* process 0 listens on ``HOST:PORT`` (a taken port is a ``JoinError`` at once, naming it) and
  waits up to ``timeout_s`` for every other process to say its id (one that does not is named in
  a ``JoinError``); then it answers each with the port of a second, ephemeral listener, closes the
  first (JAX's service takes it next), and keeps one connection to every process open;
* every other process connects (retrying until ``timeout_s``), says its id, and keeps its
  connection to process 0 open.

A watch thread in every process then reads those connections: a process that ends normally says
``bye`` first (``leave``); one whose connection closes without it was lost, and the watching
process prints one line naming it and exits with ``LOST_EXIT`` at once (its output folder stays
marked ``INCOMPLETE``; nothing is half-written, every file is written atomically).
"""

from __future__ import annotations

import os
import socket
import sys
import threading
import time

LOST_EXIT = 4
"""Exit status of a process whose partner was lost mid-run."""

RETRY_S = 0.2
"""Seconds between two connection attempts of a process waiting for process 0."""

BYE = b"bye\n"

_WATCHED: list[socket.socket] = []


class RendezvousError(RuntimeError):
    """The processes could not meet: a taken port, or a process that did not join in time."""


def _listen(host: str, port: int) -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    try:
        s.bind((host, port))
    except OSError as err:
        s.close()
        raise RendezvousError(f"port {port} on {host} cannot be used ({err.strerror}): another "
                              "program or run holds it; give --coordinator another port") from None
    s.listen()
    return s


def _read_line(conn: socket.socket, deadline: float) -> str:
    data = b""
    while not data.endswith(b"\n"):
        conn.settimeout(max(deadline - time.monotonic(), 0.01))
        chunk = conn.recv(64)
        if not chunk:
            raise ConnectionError("closed")
        data += chunk
    return data.decode().strip()


def _meet_as_coordinator(host: str, port: int, n: int, timeout_s: float) -> list[socket.socket]:
    """Process 0: wait for processes 1..n-1, answer them, keep one connection to each."""
    first = _listen(host, port)
    watch = _listen(host, 0)
    deadline = time.monotonic() + timeout_s
    joined: dict[int, socket.socket] = {}
    try:
        while len(joined) < n - 1:
            first.settimeout(max(deadline - time.monotonic(), 0.01))
            try:
                conn, _ = first.accept()
                pid = int(_read_line(conn, deadline))
            except TimeoutError:
                missing = sorted(set(range(1, n)) - set(joined))
                raise RendezvousError(
                    f"process(es) {', '.join(map(str, missing))} of {n} did not join within "
                    f"{timeout_s:g} s (--join-timeout-s): start every process with the same "
                    "--coordinator and --num-processes") from None
            except (ValueError, ConnectionError):
                continue  # not one of ours
            if 0 < pid < n and pid not in joined:
                joined[pid] = conn
        for conn in joined.values():
            conn.sendall(f"{watch.getsockname()[1]}\n".encode())
        for conn in joined.values():  # the member closes first: no TIME_WAIT left on HOST:PORT,
            conn.settimeout(5.0)      # which JAX's service binds next
            try:
                conn.recv(1)
            except OSError:
                pass
            conn.close()
        first.close()
        kept = []
        for _ in range(n - 1):
            watch.settimeout(max(deadline - time.monotonic(), 5.0))
            conn, _ = watch.accept()
            kept.append(conn)
        return kept
    finally:
        first.close()
        watch.close()


def _meet_as_member(host: str, port: int, pid: int, timeout_s: float) -> list[socket.socket]:
    """Process ``pid`` > 0: say its id to process 0, then keep a connection to it."""
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            conn = socket.create_connection((host, port), timeout=RETRY_S * 5)
            conn.sendall(f"{pid}\n".encode())
            watch_port = int(_read_line(conn, deadline))
            conn.close()
            break
        except (OSError, ValueError, ConnectionError):
            if time.monotonic() > deadline:
                raise RendezvousError(f"process 0 did not answer at {host}:{port} within "
                                      f"{timeout_s:g} s (--join-timeout-s): start it with the "
                                      "same --coordinator and --num-processes") from None
            time.sleep(RETRY_S)
    kept = socket.create_connection((host, watch_port), timeout=timeout_s)
    kept.sendall(f"{pid}\n".encode())
    return [kept]


def meet(coordinator: str, n: int, pid: int, timeout_s: float) -> None:
    """Meet the other processes (module docstring) and start watching them; ``RendezvousError``.

    A run of one process has no one to meet, but JAX's service still binds the coordinator's
    port, and a taken one crashed it (a segmentation fault, most times): the port is tried first.
    """
    host, port = coordinator.rsplit(":", 1)
    if n < 2:
        _listen(host, int(port)).close()
        return
    if pid == 0:
        peers = _meet_as_coordinator(host, int(port), n, timeout_s)
        names = []
        for conn in peers:
            conn.settimeout(timeout_s)
            names.append(int(_read_line(conn, time.monotonic() + timeout_s)))
    else:
        peers, names = _meet_as_member(host, int(port), pid, timeout_s), [0]
    _WATCHED.extend(peers)
    threading.Thread(target=_watch, args=(list(zip(peers, names, strict=True)),),
                     daemon=True).start()


def _watch(peers: list[tuple[socket.socket, int]]) -> None:
    """Exit at once, in one line, when a peer's connection closes without ``bye``."""
    import select

    open_ = dict(peers)
    while open_:
        ready, _, _ = select.select(list(open_), [], [])
        for conn in ready:
            try:
                data = conn.recv(64)
            except OSError:
                data = b""
            if data.startswith(BYE.strip()):
                del open_[conn]
                continue
            if not data:
                print(f"jaxuam: lost process {open_[conn]} of the run (its connection closed): "
                      "this process stops too; the output folder is left INCOMPLETE, start the "
                      "run again (or --resume a training run)", file=sys.stderr, flush=True)
                os._exit(LOST_EXIT)


def leave() -> None:
    """Tell the other processes this one ends normally (so they do not take it as lost)."""
    for conn in _WATCHED:
        try:
            conn.sendall(BYE)
        except OSError:
            pass
    _WATCHED.clear()
