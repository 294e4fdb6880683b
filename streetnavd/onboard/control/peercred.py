"""Who is on the other end of a unix socket, and whether the control socket lets them in.

``SO_PEERCRED`` gives the peer's pid, uid and primary gid as of its ``connect()``;
``SO_PEERGROUPS`` (Linux 4.13) its supplementary groups. Both come from the kernel, so a peer
cannot lie about them, and they need no access to ``/proc`` (the systemd unit's
``ProtectProc=invisible`` hides other users' processes from the daemon).
"""

from __future__ import annotations

import os
import socket
import struct
from dataclasses import dataclass

SO_PEERCRED = getattr(socket, "SO_PEERCRED", 17)
SO_PEERGROUPS = getattr(socket, "SO_PEERGROUPS", 59)
_UCRED = struct.Struct("3i")
_MAX_GROUPS = 65536


@dataclass(frozen=True)
class PeerCredentials:
    pid: int
    uid: int
    gid: int
    groups: tuple[int, ...] = ()


def peer_credentials(sock: socket.socket) -> PeerCredentials:
    """The kernel's record of the connecting process (raises ``OSError`` off Linux)."""
    pid, uid, gid = _UCRED.unpack(sock.getsockopt(socket.SOL_SOCKET, SO_PEERCRED, _UCRED.size))
    groups: tuple[int, ...] = ()
    try:
        raw = sock.getsockopt(socket.SOL_SOCKET, SO_PEERGROUPS, 4 * 256)
    except OSError:  # ERANGE: more than 256 groups; ENOPROTOOPT: old kernel
        try:
            raw = sock.getsockopt(socket.SOL_SOCKET, SO_PEERGROUPS, 4 * _MAX_GROUPS)
        except OSError:
            raw = b""
    if raw:
        groups = struct.unpack(f"{len(raw) // 4}I", raw[: len(raw) // 4 * 4])
    return PeerCredentials(pid, uid, gid, tuple(groups))


@dataclass(frozen=True)
class AccessPolicy:
    """The socket's owner and group: the only peers let in (plus root, see :meth:`allows`)."""

    owner_uid: int
    group_gid: int

    @classmethod
    def of_path(cls, path: str | os.PathLike) -> AccessPolicy:
        st = os.stat(path)
        return cls(st.st_uid, st.st_gid)

    def allows(self, peer: PeerCredentials) -> bool:
        # Root passes the socket file's permissions anyway and can write the state directory;
        # refusing it would only look like security.
        if peer.uid in (self.owner_uid, 0):
            return True
        return peer.gid == self.group_gid or self.group_gid in peer.groups

    def why_refused(self, peer: PeerCredentials) -> str:
        return (f"uid {peer.uid} (gid {peer.gid}) is neither the control socket's owner (uid {self.owner_uid}) "
                f"nor in its group (gid {self.group_gid})")
