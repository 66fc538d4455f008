"""The TCP sockets a process tree listens on, and the processes of a session, from /proc (Linux): for the tests
that rvd's own Ray instance listens on loopback only (docs/generation.md, "Security") and that an interrupted
command leaves no process behind.

``ss -ltnp`` shows the same; reading /proc needs no tool and gives the process of each socket directly.
"""

from __future__ import annotations

import ipaddress
import os
from dataclasses import dataclass
from pathlib import Path

_LISTEN = "0A"  # the TCP state LISTEN in /proc/net/tcp


@dataclass(frozen=True)
class Listener:
    pid: int
    command: str  # /proc/PID/comm: "gcs_server", "raylet", "ray::IDLE", "python", ...
    address: ipaddress.IPv4Address | ipaddress.IPv6Address
    port: int

    @property
    def loopback(self) -> bool:
        """127.0.0.0/8, ::1, or IPv4-mapped loopback (``[::ffff:127.0.0.1]``, as gRPC binds it)."""
        address = self.address
        if isinstance(address, ipaddress.IPv6Address) and address.ipv4_mapped is not None:
            address = address.ipv4_mapped
        return address.is_loopback


def _decode(hex_address: str) -> tuple[ipaddress.IPv4Address | ipaddress.IPv6Address, int]:
    host, port = hex_address.split(":")
    raw = bytes.fromhex(host)
    # the kernel prints each 32-bit word in host (little-endian) order
    raw = b"".join(raw[i:i + 4][::-1] for i in range(0, len(raw), 4))
    return ipaddress.ip_address(raw), int(port, 16)


def _listening_inodes() -> dict[int, tuple[ipaddress.IPv4Address | ipaddress.IPv6Address, int]]:
    out = {}
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        try:
            lines = Path(table).read_text().splitlines()[1:]
        except FileNotFoundError:
            continue
        for line in lines:
            fields = line.split()
            if fields[3] == _LISTEN:
                out[int(fields[9])] = _decode(fields[1])
    return out


def _children() -> dict[int, list[int]]:
    tree: dict[int, list[int]] = {}
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / "stat").read_text()
        except OSError:  # the process ended meanwhile
            continue
        ppid = int(stat.rsplit(")", 1)[1].split()[1])
        tree.setdefault(ppid, []).append(int(entry.name))
    return tree


def process_tree(root: int) -> list[int]:
    """``root`` and every process below it."""
    tree, out, todo = _children(), [], [root]
    while todo:
        pid = todo.pop()
        out.append(pid)
        todo.extend(tree.get(pid, []))
    return out


def listeners(root: int) -> list[Listener]:
    """Every TCP socket in LISTEN held by ``root`` or a process below it."""
    inodes = _listening_inodes()
    found = []
    for pid in process_tree(root):
        try:
            fds = os.listdir(f"/proc/{pid}/fd")
            command = Path(f"/proc/{pid}/comm").read_text().strip()
        except OSError:
            continue
        for fd in fds:
            try:
                target = os.readlink(f"/proc/{pid}/fd/{fd}")
            except OSError:
                continue
            if target.startswith("socket:["):
                inode = int(target[8:-1])
                if inode in inodes:
                    address, port = inodes[inode]
                    found.append(Listener(pid, command, address, port))
    return sorted(set(found), key=lambda item: (item.command, item.port))


def session_processes(sid: int) -> list[tuple[int, str]]:
    """(pid, command) of every live process of session ``sid`` (a child started with ``start_new_session``
    has its pid as its session's id, and so have all its descendants unless they start their own)."""
    found = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            fields = (entry / "stat").read_text().rsplit(")", 1)[1].split()
            command = (entry / "comm").read_text().strip()
        except OSError:
            continue
        if int(fields[3]) == sid and fields[0] != "Z":  # a zombie is gone but for its exit status
            found.append((int(entry.name), command))
    return sorted(found)
