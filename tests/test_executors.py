"""`npbrs.executors`: the same results in job order, serially, in a process pool and on Ray.

The jobs are standard-library functions (``math.factorial``, ``os.getenv``) and one of
npbrs's (``make_domain``, which raises `InputError` on an unknown name): workers import
them by reference, as they import npbrs's own job functions.
"""

import math
import os
import socket
import sys
import threading
import time
from contextlib import contextmanager

import pytest

from npbrs.cli import main
from npbrs.envs import make_domain
from npbrs.errors import InputError
from npbrs.executors import RAY_MISSING, make_executor, speaks_grpc, worker_environment
from synth_demos import synth_demos

JOBS = [7, 0, 12, 3, 5, 1]
EXPECTED = [math.factorial(n) for n in JOBS]


def closed_port() -> int:
    """A local port nothing listens on (bound, then released)."""
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def test_serial_runs_in_this_process_in_order():
    seen = []
    with make_executor("local", 1) as executor:
        assert executor.describe() == "serial, in this process"
        assert executor.map(math.factorial, JOBS, on_done=lambda i, r: seen.append(i)) == EXPECTED
        assert executor.map(os.getpid, [()] * 0) == []
    assert seen == list(range(len(JOBS)))
    assert make_executor().map(math.factorial, JOBS) == EXPECTED  # the default: serial


def test_process_pool_gives_the_serial_results_in_order_and_the_workers_environment():
    done = []
    with make_executor("local", 2) as executor:
        assert executor.map(math.factorial, JOBS, on_done=lambda i, r: done.append((i, r))) == (
            EXPECTED
        )
        # Other processes, with JAX on the CPU (and the parent's JAX_/XLA_/NPBRS_ variables).
        assert executor.map(os.getenv, ["JAX_PLATFORMS", "NPBRS_CACHE_DIR"]) == [
            "cpu",
            os.environ["NPBRS_CACHE_DIR"],
        ]
        with pytest.raises(InputError, match="unknown env 'mars'"):
            executor.map(make_domain, ["grid-world", "mars"])
    assert sorted(done) == list(enumerate(EXPECTED))


def test_ray_gives_the_serial_results_in_order_and_shuts_its_instance_down():
    import ray

    started = time.perf_counter()
    with make_executor("ray", 2) as executor:
        assert ray.is_initialized() and executor.describe() == "a local Ray instance (2 CPUs)"
        assert executor.map(math.factorial, JOBS) == EXPECTED
        assert executor.map(os.getenv, ["JAX_PLATFORMS", "NPBRS_CACHE_DIR"]) == [
            "cpu",
            os.environ["NPBRS_CACHE_DIR"],
        ]
        with pytest.raises(InputError, match="unknown env 'mars'"):
            executor.map(make_domain, ["mars"])
    assert not ray.is_initialized()
    print(f"ray executor: {time.perf_counter() - started:.1f} s")


def test_worker_environment_keeps_jax_on_the_cpu(monkeypatch):
    monkeypatch.delenv("JAX_PLATFORMS", raising=False)
    monkeypatch.setenv("XLA_FLAGS", "--xla_cpu_multi_thread_eigen=false")
    monkeypatch.setenv("HOME_OF_SOMETHING_ELSE", "x")
    env = worker_environment()
    assert env["JAX_PLATFORMS"] == "cpu" and env["XLA_FLAGS"].startswith("--xla")
    assert "HOME_OF_SOMETHING_ELSE" not in env


def test_unreachable_ray_address_is_an_input_error_within_the_timeout():
    address = f"127.0.0.1:{closed_port()}"
    started = time.perf_counter()
    with pytest.raises(InputError, match=f"cannot reach the Ray cluster at --address {address}"):
        make_executor("ray", address=address)
    assert time.perf_counter() - started < 2  # refused at once
    # A host that never answers, or (behind a proxy that accepts every connection) answers
    # but not as Ray: the timeout bounds the wait either way.
    started = time.perf_counter()
    with pytest.raises(InputError, match="--address 10.255.255.1:6379"):
        make_executor("ray", address="10.255.255.1:6379", connect_timeout=2)
    assert time.perf_counter() - started < 6
    for bad in ("nowhere", "host:port", "ray://:10001"):
        with pytest.raises(InputError, match="HOST:PORT"):
            make_executor("ray", address=bad)


# A gRPC server's first frame: SETTINGS (type 4) on stream 0, with one setting.
HTTP2_SETTINGS = bytes([0, 0, 6, 4, 0, 0, 0, 0, 0]) + bytes([0, 3, 0, 0, 0, 100])


@contextmanager
def listening(answer: bytes | None, greet: bool = False):
    """A local server that answers each connection's first bytes with ``answer`` (sent at
    once when ``greet``, as SSH does; never when None: a silent port)."""
    server = socket.socket()
    server.bind(("127.0.0.1", 0))
    server.listen()
    stop = threading.Event()

    def serve():
        while not stop.is_set():
            try:
                conn, _ = server.accept()
            except OSError:
                return
            with conn:
                conn.settimeout(5)
                try:
                    if answer is not None and greet:
                        conn.sendall(answer)
                    conn.recv(64)
                    if answer is not None and not greet:
                        conn.sendall(answer)
                    stop.wait(0.5 if answer is not None else 3)
                except OSError:
                    pass

    thread = threading.Thread(target=serve, daemon=True)
    thread.start()
    try:
        yield f"127.0.0.1:{server.getsockname()[1]}"
    finally:
        stop.set()
        server.close()
        thread.join(timeout=5)


def test_only_a_grpc_server_passes_the_handshake_check():
    with listening(HTTP2_SETTINGS) as address:
        assert speaks_grpc(address)
    with listening(b"HTTP/1.0 400 Bad Request\r\n\r\n") as address:
        assert not speaks_grpc(address)
    with listening(b"SSH-2.0-OpenSSH_9.6\r\n", greet=True) as address:
        assert not speaks_grpc(address)
    with listening(b"") as address:  # closes after reading
        assert not speaks_grpc(address)
    with listening(None) as address:  # reads, never answers
        assert not speaks_grpc(address, timeout=0.5)
    assert not speaks_grpc(f"127.0.0.1:{closed_port()}")
    # A ping frame (type 6) is HTTP/2 but not a server's opening SETTINGS.
    with listening(bytes([0, 0, 8, 6, 0, 0, 0, 0, 0]) + bytes(8)) as address:
        assert not speaks_grpc(address)


@pytest.mark.parametrize(
    "answer, greet", [(b"HTTP/1.0 200 OK\r\n\r\nhello", False), (b"SSH-2.0-OpenSSH_9.6\r\n", True)]
)
def test_a_port_that_is_not_ray_is_named_so_not_as_an_authentication_error(answer, greet):
    """Ray's own client fails on any address with a token-authentication error when it has
    no token (its default here); a web server's or SSH's port must not be reported so."""
    with listening(answer, greet) as address:
        started = time.perf_counter()
        with pytest.raises(InputError) as err:
            make_executor("ray", address=address)
        assert time.perf_counter() - started < 10
    message = str(err.value)
    assert message.startswith(
        f"no Ray cluster at --address {address}: the port accepts "
        "connections but does not speak Ray's protocol (gRPC)"
    )
    assert "token" not in message.lower()


def test_missing_ray_says_how_to_install_it(monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)  # `import ray` now raises ImportError
    with pytest.raises(InputError) as err:
        make_executor("ray", 2)
    assert str(err.value) == RAY_MISSING and 'pip install "npbrs[ray]"' in RAY_MISSING


@pytest.mark.parametrize(
    "kind, workers, address, message",
    [
        ("dask", None, None, "--executor must be one of local, ray"),
        ("local", 0, None, "--workers must be an integer in"),
        ("local", 2, "127.0.0.1:6379", "--address is for --executor ray"),
    ],
)
def test_bad_executor_settings_are_named(kind, workers, address, message):
    with pytest.raises(InputError, match=message):
        make_executor(kind, workers, address)


def test_cli_unreachable_address_and_missing_ray_print_one_line(tmp_path, capsys, monkeypatch):
    demos = tmp_path / "demos.json"
    synth_demos(demos, env="grid-world", skills=2, trajectories=2, length=4)
    capsys.readouterr()
    base = [
        "compare",
        str(demos),
        "--env",
        "grid-world",
        "--setting",
        "a",
        "--out",
        str(tmp_path / "out"),
        "--executor",
        "ray",
    ]
    address = f"127.0.0.1:{closed_port()}"
    assert main(base + ["--address", address]) == 2
    err = capsys.readouterr().err.strip()
    assert f"--address {address}" in err and len(err.splitlines()) == 1
    monkeypatch.setitem(sys.modules, "ray", None)
    assert main(base) == 2
    err = capsys.readouterr().err.strip()
    assert err == f"npbrs compare: error: {RAY_MISSING}"
    assert not (tmp_path / "out").exists()  # nothing written


@pytest.mark.slow
def test_ray_cluster_at_an_address_runs_the_jobs(tmp_path):
    """A real `ray start --head` cluster, joined with --address from a fresh process (stopped
    by its own pid). Token authentication is off on both sides: Ray's default turns it on,
    then the head needs a token generated for it, and a process that has used Ray reads the
    mode once, so the client runs in its own process with the head's environment."""
    import json
    import subprocess

    environment = {**os.environ, "RAY_AUTH_MODE": "disabled"}
    port = closed_port()
    head = subprocess.Popen(
        [
            "ray",
            "start",
            "--head",
            "--block",
            f"--port={port}",
            "--num-cpus=2",
            "--include-dashboard=false",
            "--disable-usage-stats",
        ],
        env=environment,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
    )
    client = f"""
import json, math, os
from npbrs.executors import make_executor, speaks_grpc
assert speaks_grpc("127.0.0.1:{port}")
with make_executor("ray", 2, address="127.0.0.1:{port}") as executor:
    print(json.dumps([executor.map(math.factorial, {JOBS}),
                      executor.map(os.getenv, ["JAX_PLATFORMS"])]))
"""
    try:
        deadline = time.time() + 60
        while time.time() < deadline:
            try:
                socket.create_connection(("127.0.0.1", port), timeout=1).close()
                break
            except OSError:
                time.sleep(0.5)
        run = subprocess.run(
            [sys.executable, "-c", client],
            env=environment,
            capture_output=True,
            text=True,
            timeout=300,
        )
        assert run.returncode == 0, run.stderr
        assert json.loads(run.stdout.splitlines()[-1]) == [EXPECTED, ["cpu"]]
    finally:
        head.terminate()  # `ray start --block` stops the cluster's processes on SIGTERM
        head.wait(timeout=60)
