"""Where independent jobs run: in this process, in a pool of processes, or on Ray.

    with make_executor("local", workers=2) as executor:
        results = executor.map(fn, jobs)          # in job order, whatever finishes first

``fn`` must be a module-level function (it is sent to other processes by reference) and
every job plain picklable data -- configs, NumPy arrays, paths, ints, never JAX arrays --
and deterministic in its inputs (seeds passed explicitly), so that the results do not
depend on the executor. ``map(fn, jobs, on_done=callback)`` calls
``callback(index, result)`` in the parent as each job finishes (progress output).

Kinds (`EXECUTORS`):

- ``local``: ``workers == 1`` runs the jobs serially in this process (no pickling); more
  workers use a `concurrent.futures.ProcessPoolExecutor` with the *spawn* start method
  (forking a process whose JAX runtime has started its threads can deadlock). As with any
  spawn pool, a script that uses one needs the ``if __name__ == "__main__":`` guard (the
  workers import the script's module).
- ``ray``: the jobs become Ray tasks, on a running cluster (``address``, e.g.
  ``"10.0.0.5:6379"``, ``"ray://head:10001"`` or ``"auto"``) or on a local instance of
  ``workers`` CPUs started (and shut down) here; a Ray session already initialised in this
  process (a notebook's) is used as it is. Ray is an optional extra
  (``pip install "npbrs[ray]"``). An address where no Ray cluster can be joined within
  `CONNECT_TIMEOUT` seconds is an `InputError`, never a hang.

Workers get ``JAX_PLATFORMS=cpu`` unless the parent sets it, the parent's ``JAX_*``,
``XLA_*`` and ``NPBRS_*`` environment variables, and the parent's JAX settings that can
change results or compile time (x64, matmul precision, the persistent compilation cache,
into which workers write every program they compile), so a job computes in a worker
exactly what it computes in the parent, and later workers skip most compilation.
"""

from __future__ import annotations

import logging
import multiprocessing
import os
import socket
import subprocess
import sys
import warnings
from collections.abc import Callable, Sequence
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from typing import TYPE_CHECKING

from npbrs.errors import InputError
from npbrs.limits import check_int

if TYPE_CHECKING:
    import argparse

__all__ = [
    "EXECUTORS",
    "CONNECT_TIMEOUT",
    "Executor",
    "make_executor",
    "add_executor_arguments",
    "executor_from_args",
    "check_reachable",
    "check_ray_cluster",
    "speaks_grpc",
    "worker_environment",
]

EXECUTORS = ("local", "ray")

#: Processes or Ray CPUs at most (each local process holds its own JAX and data).
MAX_WORKERS = 1024

#: Seconds to wait for a Ray cluster at an address to answer before giving up.
CONNECT_TIMEOUT = 15.0

#: JAX settings a worker copies from the parent: they change results or compile time.
_JAX_SETTINGS = (
    "jax_enable_x64",
    "jax_default_matmul_precision",
    "jax_compilation_cache_dir",
    "jax_persistent_cache_min_compile_time_secs",
)

_ENV_PREFIXES = ("JAX_", "XLA_", "NPBRS_")

RAY_MISSING = '--executor ray needs Ray, an optional extra: pip install "npbrs[ray]"'


def _parent_jax_settings() -> dict:
    if "jax" not in sys.modules:  # nothing configured yet: workers use JAX's defaults
        return {}
    import jax

    settings = {}
    for name in _JAX_SETTINGS:
        try:
            settings[name] = getattr(jax.config, name)
        except AttributeError:  # an option this JAX version does not have
            continue
    if settings.get("jax_compilation_cache_dir"):
        # A fresh worker compiles hundreds of small programs (eager operations) below the
        # parent's threshold again every time; cached, NPBRS's start in a worker took 31 s
        # instead of 44 s.
        settings["jax_persistent_cache_min_compile_time_secs"] = 0.0
    return settings


def _apply_jax_settings(settings: dict) -> None:
    if not settings:
        return
    import jax

    for name, value in settings.items():
        if getattr(jax.config, name, None) != value:
            jax.config.update(name, value)


def worker_environment() -> dict[str, str]:
    """The environment variables a worker gets from the parent (strings)."""
    env = {k: v for k, v in os.environ.items() if k.startswith(_ENV_PREFIXES)}
    env.setdefault("JAX_PLATFORMS", "cpu")
    return env


def _init_worker(env: dict) -> None:
    """A pool worker's start: the workers' environment, before anything imports JAX."""
    os.environ.update(env)


def _call(fn, job, settings):
    """Run one job in a worker, under the parent's JAX settings."""
    _apply_jax_settings(settings)
    return fn(job)


def _positive_workers(workers) -> int:
    return check_int("--workers", workers, 1, MAX_WORKERS)


class Executor:
    """Runs ``fn`` over jobs; a context manager (``close`` releases the workers)."""

    kind = "local"
    workers = 1

    def map(self, fn: Callable, jobs: Sequence, on_done: Callable | None = None) -> list:
        """``[fn(job) for job in jobs]``, possibly concurrently; results in job order."""
        jobs = list(jobs)
        results = []
        for index, job in enumerate(jobs):
            results.append(fn(job))
            if on_done is not None:
                on_done(index, results[-1])
        return results

    def describe(self) -> str:
        return "serial, in this process"

    def close(self) -> None:
        pass

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False


class SerialExecutor(Executor):
    """``local`` with one worker: the jobs run in this process, one after the other."""


class ProcessPoolJobs(Executor):
    """``local`` with several workers: a spawn-context process pool, started on first use."""

    def __init__(self, workers: int):
        self.workers = workers
        self._pool: ProcessPoolExecutor | None = None

    def describe(self) -> str:
        return f"a pool of {self.workers} processes"

    def _start(self) -> ProcessPoolExecutor:
        if self._pool is None:
            # spawn: a forked child would inherit JAX's runtime threads mid-flight.
            self._pool = ProcessPoolExecutor(
                max_workers=self.workers,
                mp_context=multiprocessing.get_context("spawn"),
                initializer=_init_worker,
                initargs=(worker_environment(),),
            )
        return self._pool

    def map(self, fn: Callable, jobs: Sequence, on_done: Callable | None = None) -> list:
        jobs = list(jobs)
        if not jobs:
            return []
        pool = self._start()
        settings = _parent_jax_settings()
        futures = {pool.submit(_call, fn, job, settings): i for i, job in enumerate(jobs)}
        results: list = [None] * len(jobs)
        pending = set(futures)
        try:
            while pending:
                done, pending = wait(pending, return_when=FIRST_COMPLETED)
                for future in sorted(done, key=futures.get):
                    index = futures[future]
                    results[index] = future.result()  # re-raises the job's exception
                    if on_done is not None:
                        on_done(index, results[index])
        except BrokenProcessPool as err:
            raise RuntimeError(
                "a worker process of --executor local died (out of memory or killed; from a "
                'script, is its code under `if __name__ == "__main__":`?)'
            ) from err
        except BaseException:
            for future in pending:
                future.cancel()
            raise
        return results

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None


def _import_ray():
    try:
        import ray
    except ImportError:
        raise InputError(RAY_MISSING) from None
    return ray


def _host_port(address: str) -> tuple[str, int]:
    """(host, port) of ``host:port`` or ``ray://host:port``; InputError if neither."""
    text = address[len("ray://") :] if address.startswith("ray://") else address
    host, sep, port = text.rpartition(":")
    host = host.strip("[]")  # [::1]:6379
    if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise InputError(f"--address {address!r} is not HOST:PORT, ray://HOST:PORT or auto")
    return host, int(port)


def check_reachable(address: str, timeout: float = CONNECT_TIMEOUT) -> None:
    """Raise `InputError` unless ``address`` accepts a TCP connection within ``timeout`` s."""
    host, port = _host_port(address)
    try:
        with socket.create_connection((host, port), timeout=timeout):
            pass
    except OSError as err:
        reason = (
            "timed out"
            if isinstance(err, TimeoutError | socket.timeout)
            else (err.strerror or str(err))
        )
        raise InputError(
            f"cannot reach the Ray cluster at --address {address} ({reason} "
            f"within {timeout:g} s); start it with `ray start --head` or check "
            "the address"
        ) from None


# The HTTP/2 client preface and an empty SETTINGS frame: a gRPC server (Ray's GCS and its
# client server are gRPC) answers with a SETTINGS frame of its own (frame type 4, stream 0).
_HTTP2_PREFACE = b"PRI * HTTP/2.0\r\n\r\nSM\r\n\r\n" + bytes([0, 0, 0, 4, 0, 0, 0, 0, 0])


def speaks_grpc(address: str, timeout: float = 5.0) -> bool:
    """Whether ``address`` answers an HTTP/2 handshake as a gRPC server does.

    Ray's client refuses before it connects when its token settings do not fit (Ray 2.61
    turns token authentication on by default), so its error cannot tell a Ray port from
    any other; this check can: an HTTP/1 server, an SSH banner, a closed or silent socket
    all fail it."""
    host, port = _host_port(address)
    try:
        with socket.create_connection((host, port), timeout=timeout) as sock:
            sock.settimeout(timeout)
            sock.sendall(_HTTP2_PREFACE)
            header = b""
            while len(header) < 9:
                chunk = sock.recv(9 - len(header))
                if not chunk:
                    return False
                header += chunk
    except OSError:
        return False
    return header[3] == 4 and int.from_bytes(header[5:9], "big") & 0x7FFFFFFF == 0


# Joins the cluster and leaves; run in a child process so that a hang can be cut short and
# Ray's retry logs stay out of the command's output.
_PROBE = """
import sys
import ray
ray.init(address=sys.argv[1], include_dashboard=False, log_to_driver=False,
         logging_level="ERROR")
ray.shutdown()
"""


def check_ray_cluster(address: str, timeout: float = CONNECT_TIMEOUT) -> None:
    """Raise `InputError` unless a Ray cluster at ``address`` can be joined within
    ``timeout`` seconds (a TCP check, then a trial connection in a child process: a port
    that accepts connections need not be Ray's, and Ray retries such a port for long)."""
    if address != "auto":
        check_reachable(address, min(timeout, 5.0))
        # A TLS cluster (RAY_USE_TLS) answers the handshake in TLS, not in plain HTTP/2.
        if os.environ.get("RAY_USE_TLS", "0").lower() in ("0", "false", "") and not (
            speaks_grpc(address, min(timeout, 5.0))
        ):
            raise InputError(
                f"no Ray cluster at --address {address}: the port accepts "
                "connections but does not speak Ray's protocol (gRPC); check the "
                "address (the head's GCS port, 6379 by default, or "
                "ray://HOST:10001)"
            )
    try:
        probe = subprocess.run(
            [sys.executable, "-c", _PROBE, address],
            capture_output=True,
            text=True,
            timeout=timeout,
            env={**os.environ, "RAY_BACKEND_LOG_LEVEL": "error"},
        )
    except subprocess.TimeoutExpired:
        raise InputError(
            f"no Ray cluster answered at --address {address} within {timeout:g} s "
            "(the port accepts connections, but not as Ray); check the address "
            "(the head's GCS port, 6379 by default, or ray://HOST:10001)"
        ) from None
    if probe.returncode != 0:
        lines = [line for line in probe.stderr.splitlines() if line.strip()]
        reason = lines[-1].strip() if lines else f"exit code {probe.returncode}"
        reason = reason.removeprefix("ray.exceptions.AuthenticationError: ")
        raise InputError(f"cannot join the Ray cluster at --address {address}: {reason}")


class RayJobs(Executor):
    """``ray``: the jobs as Ray tasks, on a cluster or on a local instance started here."""

    kind = "ray"

    def __init__(
        self, workers: int | None, address: str | None, connect_timeout: float = CONNECT_TIMEOUT
    ):
        self.ray = _import_ray()
        self.address = address
        self.workers = workers
        self._started = False
        if self.ray.is_initialized():  # e.g. a notebook's session: use it, leave it running
            return
        if address is not None:
            check_ray_cluster(address, connect_timeout)
        # Quiet: Ray's start-up banner and worker logs are not the command's output.
        options = dict(include_dashboard=False, log_to_driver=False, logging_level=logging.WARNING)
        if address is None:
            options["num_cpus"] = workers or os.cpu_count() or 1
        try:
            with warnings.catch_warnings():
                # Ray starts its processes by subprocess with a preexec_fn, which runs JAX's
                # at-fork hook; the children exec at once, so its deadlock warning does not
                # apply.
                warnings.filterwarnings(
                    "ignore", message="os.fork\\(\\) was called", category=RuntimeWarning
                )
                # "local": a new instance, never a cluster `ray start` left on this machine.
                self.ray.init(address="local" if address is None else address, **options)
        except (ConnectionError, TimeoutError, RuntimeError) as err:
            where = "a local Ray instance" if address is None else f"--address {address}"
            raise InputError(f"cannot start Ray on {where}: {str(err).splitlines()[0]}") from None
        self._started = True

    def describe(self) -> str:
        where = "a local Ray instance" if self.address is None else f"Ray at {self.address}"
        return where + (f" ({self.workers} CPUs)" if self.workers else "")

    def map(self, fn: Callable, jobs: Sequence, on_done: Callable | None = None) -> list:
        ray = self.ray
        jobs = list(jobs)
        if not jobs:
            return []
        # One CPU per task; no retries (a failed job is a bug or bad input, not bad luck).
        remote = ray.remote(num_cpus=1, max_retries=0)(_call)
        settings = _parent_jax_settings()
        if self.address is not None:  # the parent's cache folder need not exist on the nodes
            settings = {k: v for k, v in settings.items() if "cache" not in k}
        # The parent's environment goes with every task (also into a session started elsewhere).
        remote = remote.options(runtime_env={"env_vars": worker_environment()})
        limit = self.workers or len(jobs)  # tasks in flight (a cluster may be shared)
        results: list = [None] * len(jobs)
        index_of, waiting = {}, list(range(len(jobs)))[::-1]
        try:
            while waiting or index_of:
                while waiting and len(index_of) < limit:
                    i = waiting.pop()
                    index_of[remote.remote(fn, jobs[i], settings)] = i
                done, _ = ray.wait(list(index_of), num_returns=1)
                for ref in done:
                    i = index_of.pop(ref)
                    results[i] = self._get(ref)
                    if on_done is not None:
                        on_done(i, results[i])
        except BaseException:
            for ref in index_of:
                ray.cancel(ref, force=True)
            raise
        return results

    def _get(self, ref):
        try:
            return self.ray.get(ref)
        except self.ray.exceptions.RayTaskError as err:
            cause = getattr(err, "cause", None)
            if isinstance(cause, InputError):
                raise InputError(str(cause)) from None
            raise

    def close(self) -> None:
        if self._started:
            self.ray.shutdown()
            self._started = False


def make_executor(
    kind: str = "local",
    workers: int | None = None,
    address: str | None = None,
    *,
    connect_timeout: float = CONNECT_TIMEOUT,
) -> Executor:
    """The executor of ``kind`` (`EXECUTORS`) with ``workers`` processes or CPUs.

    ``workers``: ``local`` default 1 (serial, in this process); ``ray`` default: every CPU
    of a local instance, or no limit on tasks in flight on a cluster. ``address`` (``ray``
    only): a running cluster; ``None`` starts a local instance.
    """
    if kind not in EXECUTORS:
        raise InputError(f"--executor must be one of {', '.join(EXECUTORS)}, got {kind!r}")
    if workers is not None:
        _positive_workers(workers)
    if kind == "local":
        if address is not None:
            raise InputError(
                "--address is for --executor ray (a Ray cluster); local runs take --workers only"
            )
        if workers is None or workers == 1:
            return SerialExecutor()
        return ProcessPoolJobs(workers)
    return RayJobs(workers, address, connect_timeout)


# ---------------------------------------------------------------------- the CLI options


def add_executor_arguments(parser: argparse.ArgumentParser, what: str) -> None:
    """``--executor``, ``--workers`` and ``--address`` of a command (``what`` runs on them)."""
    parser.add_argument(
        "--executor",
        choices=EXECUTORS,
        default="local",
        help=f"where {what} run: local (processes on this machine) or ray "
        '(Ray tasks; pip install "npbrs[ray]") (default %(default)s)',
    )
    from npbrs.commands.arguments import count, with_bounds

    workers = count(1, MAX_WORKERS)
    parser.add_argument(
        "--workers",
        type=workers,
        default=None,
        help=with_bounds(
            "processes (local) or CPUs of a local Ray instance "
            "(ray); local default 1, in this process; ray default: "
            "every CPU",
            workers,
        ),
    )
    parser.add_argument(
        "--address",
        default=None,
        help="a running Ray cluster (HOST:PORT, ray://HOST:PORT or auto) for "
        "--executor ray (default: start a local instance)",
    )


def executor_from_args(args: argparse.Namespace) -> Executor:
    """`make_executor` from the options of `add_executor_arguments`."""
    return make_executor(args.executor, args.workers, args.address)
