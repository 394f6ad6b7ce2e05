"""A throwaway PostgreSQL server for the tests and benchmarks: ``initdb`` + ``pg_ctl`` (Debian's
``postgresql`` package) on a temporary directory and a free port, as the ``postgres`` user when run
as root (the server refuses to run as root)."""

from __future__ import annotations

import glob
import os
import pwd
import shutil
import socket
import subprocess
import tempfile
from contextlib import contextmanager
from pathlib import Path


def _bindir() -> Path | None:
    found = shutil.which("pg_ctl")
    if found:
        return Path(os.path.realpath(found)).parent
    versions = sorted(glob.glob("/usr/lib/postgresql/*/bin/pg_ctl"))
    return Path(versions[-1]).parent if versions else None


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def unavailable_reason() -> str | None:
    """Why a server cannot be started here (None: it can)."""
    if _bindir() is None:
        return "PostgreSQL's initdb/pg_ctl are not installed (apt-get install -y postgresql)"
    if os.geteuid() == 0:
        try:
            pwd.getpwnam("postgres")
        except KeyError:
            return "running as root and there is no 'postgres' user to run the server as"
    return None


@contextmanager
def postgres_server():
    """Start a server; yields its URL (``postgresql://armopt@127.0.0.1:PORT/postgres``, trust auth)."""
    reason = unavailable_reason()
    if reason:
        raise RuntimeError(reason)
    bindir = _bindir()
    tmp = Path(tempfile.mkdtemp(prefix="armopt-pg-"))
    demote = None
    if os.geteuid() == 0:
        user = pwd.getpwnam("postgres")
        os.chown(tmp, user.pw_uid, user.pw_gid)

        def demote():
            os.setgid(user.pw_gid)
            os.setuid(user.pw_uid)

    data, port = tmp / "data", _free_port()

    def run(*args):
        out = subprocess.run(args, preexec_fn=demote, capture_output=True, text=True, timeout=120, cwd=tmp)
        if out.returncode != 0:
            raise RuntimeError(f"{args[0]} failed ({out.returncode}): {out.stderr.strip() or out.stdout.strip()}")

    try:
        run(str(bindir / "initdb"), "-D", str(data), "-U", "armopt", "--auth=trust", "-E", "UTF8", "--no-sync")
        opts = f"-p {port} -k {tmp} -c listen_addresses=127.0.0.1 -c fsync=off -c max_connections=200"
        run(str(bindir / "pg_ctl"), "-D", str(data), "-o", opts, "-l", str(tmp / "log"), "-w", "-t", "60", "start")
        try:
            yield f"postgresql://armopt@127.0.0.1:{port}/postgres"
        finally:
            run(str(bindir / "pg_ctl"), "-D", str(data), "-m", "immediate", "-w", "stop")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
