"""``--scheduler``: checked for its form and connected, with a time limit, before any work.

The contract under test (``maglev_ctrl/studies/sweep_exec.py``, ``docs/sweeps.md``):

* a malformed address, a refused port, a server that accepts and never answers, and one that
  answers something that is not Dask (an HTTP error page) are each one line
  ``maglev-ctrl: error: --scheduler = '...': ...`` and exit 2, within the 10 s limit
  (``SCHEDULER_TIMEOUT_S``) of the TCP connection plus the Dask handshake;
* ``sweep`` and ``study paper`` check it before any work: nothing is written to ``--out``
  (the study checks before tuning); ``--workers`` with ``--scheduler`` is refused first;
* the library functions (``run_sweep``, ``paper_study``) raise the same ParameterError
  (``argument == "scheduler"``);
* a real scheduler (``distributed.LocalCluster``, in its own process) passes the check and
  runs the sweep; a worker's address is not a scheduler.

Every server here listens on 127.0.0.1 and lives only as long as its test.
"""

from __future__ import annotations

import contextlib
import json
import socket
import subprocess
import sys
import textwrap
import threading
import time

import pytest
from conftest import SHORT, cli_main, one_line_error, write

from maglev_ctrl.errors import ParameterError
from maglev_ctrl.physics.parameters import loads
from maglev_ctrl.studies import sweep_exec

# ---- servers that are not a Dask scheduler ------------------------------------------------------

@contextlib.contextmanager
def tcp_server(reply: bytes | None):
    """A loopback server; yields its address. ``reply`` None: accepts and never writes;
    else reads what comes (up to 0.5 s) and answers ``reply``, then holds the connection."""
    srv = socket.create_server(("127.0.0.1", 0))
    srv.settimeout(0.2)
    conns, stop = [], threading.Event()

    def serve():
        while not stop.is_set():
            try:
                conn, _ = srv.accept()
            except OSError:
                continue
            conns.append(conn)
            if reply is not None:
                conn.settimeout(0.5)
                with contextlib.suppress(OSError):
                    conn.recv(65536)
                with contextlib.suppress(OSError):
                    conn.sendall(reply)

    thread = threading.Thread(target=serve, daemon=True)
    thread.start()
    try:
        yield f"tcp://127.0.0.1:{srv.getsockname()[1]}"
    finally:
        stop.set()
        thread.join(5)
        for c in conns:
            c.close()
        srv.close()


def refused_address() -> str:
    """A loopback port with nothing listening (bound, then closed)."""
    with socket.create_server(("127.0.0.1", 0)) as s:
        port = s.getsockname()[1]
    return f"tcp://127.0.0.1:{port}"


HTTP = (b"HTTP/1.1 400 Bad Request\r\nContent-Type: text/plain\r\nContent-Length: 11\r\n"
        b"Connection: keep-alive\r\n\r\nBad Request")

#: what each kind of bad scheduler says
SAYS = {"silent": "no Dask handshake within", "http": "does not speak the Dask protocol",
        "refused": "Connection refused"}


@contextlib.contextmanager
def bad_scheduler(kind: str):
    if kind == "refused":
        yield refused_address()
    else:
        with tcp_server(None if kind == "silent" else HTTP) as address:
            yield address


@pytest.fixture
def short_limit(monkeypatch):
    """A 1 s limit instead of 10 s, for the in-process checks."""
    monkeypatch.setattr(sweep_exec, "SCHEDULER_TIMEOUT_S", 1.0)
    return 1.0


# ---- the address's form -------------------------------------------------------------------------

@pytest.mark.parametrize("address, says", [
    ("localhost", "with a port from 1 to 65535"),
    ("tcp://127.0.0.1", "with a port from 1 to 65535"),
    ("tcp://127.0.0.1:0", "with a port from 1 to 65535"),
    ("tcp://127.0.0.1:70000", "with a port from 1 to 65535"),
    ("tcp://127.0.0.1:port", "with a port from 1 to 65535"),
    ("tcp://a host:8786", "with a port from 1 to 65535"),
    ("http://127.0.0.1:8786", "unknown protocol 'http'"),
    ("   ", "the scheduler's address"),
])
def test_a_malformed_address_is_refused_before_connecting(tmp_path, capsys, address, says):
    out = tmp_path / "never"
    t0 = time.monotonic()
    code = cli_main(["sweep", "--speeds", "300", "--params", write(tmp_path / "s.toml", SHORT),
                     "--scheduler", address, "--out", out])
    line = one_line_error(code, capsys.readouterr().err)
    assert time.monotonic() - t0 < 2
    assert "--scheduler" in line and says in line, line
    assert not out.exists()


def test_the_forms_distributed_accepts():
    ok = sweep_exec.scheduler_address
    assert ok("tcp://10.1.2.3:8786") == "tcp://10.1.2.3:8786"
    assert ok("  sched.example:8786 ") == "tcp://sched.example:8786"      # tcp:// implied
    assert ok("TLS://[::1]:8786") == "tls://[::1]:8786"
    assert ok("inproc://10.0.0.1/1234/1") == "inproc://10.0.0.1/1234/1"
    for bad in (None, 8786, "tcp://[::1]", "ws://:8786"):
        with pytest.raises(ParameterError) as err:
            ok(bad)
        assert err.value.argument == "scheduler"


# ---- bad servers, in this process (1 s limit) ---------------------------------------------------

@pytest.mark.parametrize("kind", ["silent", "http", "refused"])
def test_a_bad_scheduler_is_one_line_and_nothing_is_written(tmp_path, capsys, short_limit, kind):
    out = tmp_path / "never"
    with bad_scheduler(kind) as address:
        t0 = time.monotonic()
        code = cli_main(["sweep", "--speeds", "300", "--params",
                         write(tmp_path / "s.toml", SHORT), "--scheduler", address,
                         "--out", out])
        elapsed = time.monotonic() - t0
    line = one_line_error(code, capsys.readouterr().err)
    assert line.startswith(f"maglev-ctrl: error: --scheduler = '{address}': "), line
    assert SAYS[kind] in line, line
    assert elapsed < short_limit + 2
    assert not out.exists()


@pytest.mark.parametrize("kind", ["silent", "http"])
def test_the_library_functions_check_the_scheduler_first(tmp_path, short_limit, kind):
    from maglev_ctrl.studies.paper import paper_study
    from maglev_ctrl.studies.sweep import run_sweep

    with bad_scheduler(kind) as address:
        with pytest.raises(ParameterError, match=SAYS[kind]) as err:
            run_sweep(loads(SHORT), [300.0], out=tmp_path / "sweep", scheduler=address,
                      progress=False)
        assert err.value.argument == "scheduler"
        with pytest.raises(ParameterError, match=SAYS[kind]) as err:
            paper_study(loads(SHORT), tmp_path / "study", quick=True, scheduler=address,
                        progress=False)
        assert err.value.argument == "scheduler"
    assert not (tmp_path / "sweep").exists() and not (tmp_path / "study").exists()


def test_study_refuses_workers_with_a_scheduler_before_tuning(tmp_path, capsys):
    """The clash is found first, without connecting (the port is refused anyway)."""
    out = tmp_path / "study"
    code = cli_main(["study", "paper", "--quick", "--params", write(tmp_path / "s.toml", SHORT),
                     "--workers", "2", "--scheduler", refused_address(), "--out", out])
    line = one_line_error(code, capsys.readouterr().err)
    assert "--workers" in line and "--scheduler" in line
    assert not out.exists()


# ---- real processes, the default 10 s limit -----------------------------------------------------

def commands(tmp_path, address: str, tag: str) -> dict:
    pfile = write(tmp_path / "s.toml", SHORT)
    base = [sys.executable, "-m", "maglev_ctrl"]
    return {
        f"sweep-{tag}": base + ["sweep", "--speeds", "300", "--params", str(pfile),
                                "--scheduler", address, "--out", str(tmp_path / f"sweep-{tag}")],
        f"study-{tag}": base + ["study", "paper", "--quick", "--params", str(pfile),
                                "--scheduler", address, "--out", str(tmp_path / f"study-{tag}")],
    }


def run_together(cmds: dict) -> dict:
    """Start every command at once; ``name -> (CompletedProcess, seconds)``."""
    started = {name: (subprocess.Popen(c, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                       text=True), time.monotonic())
               for name, c in cmds.items()}
    done = {}
    for name, (proc, t0) in started.items():
        try:
            stdout, stderr = proc.communicate(timeout=60)
        finally:
            proc.kill()
        done[name] = (subprocess.CompletedProcess(proc.args, proc.returncode, stdout, stderr),
                      time.monotonic() - t0)
    return done


@pytest.mark.slow
def test_sweep_and_study_fail_fast_on_a_bad_scheduler(tmp_path):
    """``maglev-ctrl sweep`` and ``maglev-ctrl study paper`` as real processes against a
    silent server, a refused port and an HTTP server: exit 2 within 15 s, one line naming
    ``--scheduler``, and nothing in ``--out``."""
    with tcp_server(None) as silent, tcp_server(HTTP) as http:
        results = run_together({**commands(tmp_path, http, "http"),
                                **commands(tmp_path, refused_address(), "refused")})
        results.update(run_together(commands(tmp_path, silent, "silent")))
    for name, (proc, seconds) in results.items():
        line = one_line_error(proc)
        assert f"--scheduler = '{proc.args[proc.args.index('--scheduler') + 1]}'" in line
        assert SAYS[name.split("-")[1]] in line, (name, line)
        assert seconds < 15, (name, seconds)
        assert not (tmp_path / name).exists(), name
    for name in ("sweep-silent", "study-silent"):          # the limit is the default 10 s
        assert "within 10 s" in results[name][0].stderr
        assert results[name][1] > 9


CLUSTER = textwrap.dedent("""
    import sys
    from distributed import LocalCluster

    if __name__ == "__main__":
        with LocalCluster(n_workers=1, threads_per_worker=1, processes=False, protocol="tcp",
                          host="127.0.0.1", dashboard_address=None) as cluster:
            print(cluster.scheduler_address, cluster.workers[0].address, flush=True)
            sys.stdin.read()                       # until the test closes it
""")


@pytest.mark.slow
def test_a_real_scheduler_passes_and_runs_the_sweep(tmp_path):
    """A LocalCluster (one in-process worker) in its own process: ``sweep --scheduler``
    runs there; the worker's own address answers Dask but is not a scheduler."""
    script = write(tmp_path / "cluster.py", CLUSTER)
    cluster = subprocess.Popen([sys.executable, str(script)], stdin=subprocess.PIPE,
                               stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    try:
        scheduler, worker = cluster.stdout.readline().split()
        assert sweep_exec.check_scheduler(scheduler) == scheduler
        with pytest.raises(ParameterError, match=r"is not a scheduler \(Worker\)"):
            sweep_exec.check_scheduler(worker)
        out = tmp_path / "dask"
        proc = subprocess.run([sys.executable, "-m", "maglev_ctrl", "sweep", "--speeds", "300",
                               "--aero", "on", "--params", str(write(tmp_path / "s.toml", SHORT)),
                               "--scheduler", scheduler, "--no-progress", "--out", str(out)],
                              capture_output=True, text=True, timeout=120, check=False)
    finally:
        cluster.stdin.close()
        try:
            cluster.wait(30)
        finally:
            cluster.kill()
    assert proc.returncode == 0, proc.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["executor"]["kind"] == "dask"
    assert summary["executor"]["scheduler"] == scheduler
    assert (summary["n_computed"], summary["n_failed"]) == (1, 0)
