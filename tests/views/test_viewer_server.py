"""The live MeshCat server: loopback unless asked, and gone with its owner even after SIGKILL."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

pytest.importorskip("meshcat")

from jtfdi import load
from jtfdi.views.viz import Viewer


def _listening(pid: int) -> list[str]:
    """The local addresses the process `pid` listens on (TCP, from /proc)."""
    inodes = set()
    for fd in Path(f"/proc/{pid}/fd").iterdir():
        target = os.readlink(fd)
        if target.startswith("socket:["):
            inodes.add(target[8:-1])
    out = []
    for table, family in (("/proc/net/tcp", socket.AF_INET), ("/proc/net/tcp6", socket.AF_INET6)):
        if not Path(table).exists():
            continue
        for line in Path(table).read_text().splitlines()[1:]:
            fields = line.split()
            if fields[3] != "0A" or fields[9] not in inodes:  # 0A: LISTEN
                continue
            addr = bytes.fromhex(fields[1].split(":")[0])
            if family == socket.AF_INET:
                out.append(socket.inet_ntop(family, addr[::-1]))
            else:
                words = [addr[i : i + 4][::-1] for i in range(0, 16, 4)]
                out.append(socket.inet_ntop(family, b"".join(words)))
    return out


@pytest.mark.skipif(not Path("/proc/net/tcp").exists(), reason="needs Linux /proc")
def test_the_server_listens_on_loopback_only() -> None:
    with Viewer(load("wrist3")) as viewer:
        assert viewer.process is not None
        addresses = _listening(viewer.process.pid)
        assert addresses, "the server listens nowhere"
        assert set(addresses) == {"127.0.0.1"}, addresses
        assert viewer.url.startswith("http://127.0.0.1:")


def test_the_server_dies_with_its_owner() -> None:
    script = textwrap.dedent(
        """
        import sys, time
        from jtfdi import load
        from jtfdi.views.viz import Viewer
        v = Viewer(load("wrist3"))
        print(v.process.pid, flush=True)
        time.sleep(60)
        """
    )
    owner = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True)
    try:
        assert owner.stdout is not None
        server = int(owner.stdout.readline())
        os.kill(owner.pid, signal.SIGKILL)
        owner.wait()
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline:
            try:
                os.kill(server, 0)
            except ProcessLookupError:
                break
            # A zombie is gone for good: its parent (init) reaps it.
            if (
                Path(f"/proc/{server}/stat").exists()
                and Path(f"/proc/{server}/stat").read_text().split()[2] == "Z"
            ):
                break
            time.sleep(0.1)
        else:
            os.kill(server, signal.SIGKILL)
            pytest.fail("the MeshCat server outlived its owner by 10 s")
    finally:
        if owner.poll() is None:
            owner.kill()
            owner.wait()
