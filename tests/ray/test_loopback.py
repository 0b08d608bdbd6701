"""A local Ray (no cluster address configured) binds and talks on 127.0.0.1 only (issue 16, 8a): its node address is
the loopback address, and no Ray process of this session listens on any other address."""

from __future__ import annotations

import ipaddress
import os
from pathlib import Path
from typing import Any

import pytest

from app.jobs.ray_executor import connect, fanout_engine, is_loopback

ray = pytest.importorskip("ray")


def _descendants(root: int) -> set[int]:
    """``root`` and every process below it (from /proc/<pid>/stat's parent field)."""
    children: dict[int, list[int]] = {}
    for d in os.listdir("/proc"):
        if not d.isdigit():
            continue
        try:
            stat = Path("/proc", d, "stat").read_text()
        except OSError:
            continue
        ppid = int(stat.rsplit(")", 1)[1].split()[1])
        children.setdefault(ppid, []).append(int(d))
    out, todo = set(), [root]
    while todo:
        pid = todo.pop()
        if pid not in out:
            out.add(pid)
            todo.extend(children.get(pid, []))
    return out


def _socket_inodes(pids: set[int]) -> set[str]:
    inodes = set()
    for pid in pids:
        fd_dir = Path("/proc", str(pid), "fd")
        try:
            links = [os.readlink(fd_dir / fd) for fd in os.listdir(fd_dir)]
        except OSError:
            continue
        inodes |= {link[8:-1] for link in links if link.startswith("socket:[")}
    return inodes


def _address(hex_addr: str) -> ipaddress.IPv4Address | ipaddress.IPv6Address:
    """A /proc/net/tcp{,6} address (little-endian 32-bit words) as an address; IPv4-mapped IPv6 as IPv4."""
    raw = bytes.fromhex(hex_addr)
    raw = b"".join(raw[i : i + 4][::-1] for i in range(0, len(raw), 4))
    addr = ipaddress.ip_address(raw)
    if isinstance(addr, ipaddress.IPv6Address) and addr.ipv4_mapped is not None:
        return addr.ipv4_mapped
    return addr


def listening(pids: set[int]) -> list[tuple[str, int]]:
    """(address, port) of every listening TCP socket owned by ``pids``."""
    inodes = _socket_inodes(pids)
    out = []
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        try:
            lines = Path(table).read_text().splitlines()[1:]
        except OSError:
            continue
        for line in lines:
            f = line.split()
            if f[3] == "0A" and f[9] in inodes:  # state LISTEN
                host, port = f[1].rsplit(":", 1)
                out.append((str(_address(host)), int(port, 16)))
    return out


@pytest.mark.skipif(not Path("/proc/net/tcp").exists(), reason="needs Linux /proc")
def test_the_local_ray_listens_on_loopback_only(ray_address: str) -> None:
    host, port = ray_address.rsplit(":", 1)
    assert host == "127.0.0.1", ray_address
    nodes = [n for n in ray.nodes() if n["Alive"]]
    assert nodes and all(n["NodeManagerAddress"] == "127.0.0.1" for n in nodes), nodes

    @ray.remote(num_cpus=1)
    def node_ip() -> Any:
        return ray.util.get_node_ip_address()

    assert ray.get(node_ip.remote()) == "127.0.0.1"  # a worker talks on loopback too
    socks = listening(_descendants(os.getpid()))
    ports = {p for _, p in socks}
    # not vacuous: the GCS, the raylet and the object manager are among the sockets looked at
    assert int(port) in ports and nodes[0]["NodeManagerPort"] in ports, socks
    beyond = [(a, p) for a, p in socks if not ipaddress.ip_address(a).is_loopback]
    assert beyond == [], f"Ray listens beyond loopback: {beyond}"
    # the dashboard is off: nothing serves its HTTP port
    assert all(p != 8265 for _, p in socks)
    # what aggregate.json and a dataset's metadata report as the engine
    _, engine = fanout_engine("ray", None, "experiment_batch")
    assert engine == f"ray ({ray_address})"
    assert connect(None) == ray_address  # idempotent


def test_loopback_addresses_are_recognised() -> None:
    for a in (None, "", "127.0.0.1:6379", "localhost:6379", "127.0.0.1", "[::1]:6379", "::1"):
        assert is_loopback(a), a
    for a in ("auto", "10.0.0.5:6379", "ray-head:6379", "192.0.2.2:6379", "ray://10.0.0.5:10001"):
        assert not is_loopback(a), a


def test_a_local_rays_workers_run_at_the_drivers_priority(ray_address: str) -> None:
    """Ray renices its workers to 15 by default, so beside any other load a fan-out's experiments starve (under
    stress-ng a 4-trial sweep did not finish in 15 min); a local Ray's workers run at the driver's niceness."""

    @ray.remote
    def niceness() -> int:
        return os.nice(0)

    assert ray.get(niceness.remote(), timeout=300) == os.nice(0)
