"""The control socket: an asyncio unix server that lets in only its owner and group.

The socket file is bound under a temporary name, given mode 0660 and its group, and only then
renamed to its path, so it never exists there with other permissions. The file mode keeps
other users out at ``connect()``; every connection is checked once more with the kernel's
credentials of the peer (SO_PEERCRED / SO_PEERGROUPS), so a socket whose mode was loosened by
hand (or a directory that leaks it) still refuses them. Refusals are counted and logged.

Requests are served one at a time per connection, in the order they came; a connection that
sends nothing for ``idle_timeout_s`` is closed, and at most ``max_connections`` are open.
"""

from __future__ import annotations

import asyncio
import contextlib
import grp
import os
import secrets
import socket
import stat
from collections.abc import Awaitable, Callable
from pathlib import Path
from typing import Any

from streetnavd.errors import InputError
from streetnavd.log import get_logger
from streetnavd.onboard.control.peercred import AccessPolicy, PeerCredentials, peer_credentials
from streetnavd.onboard.control.protocol import (
    BAD_REQUEST,
    FORBIDDEN,
    INTERNAL,
    MAX_LINE_BYTES,
    TOO_LARGE,
    ProtocolError,
    decode,
    encode,
    refusal,
)

log = get_logger("streetnavd.onboard.control")

SOCKET_MODE = 0o660
#: sockaddr_un.sun_path holds 108 bytes with the terminating NUL.
MAX_SOCKET_PATH = 107
_BIG_LINE = 64 * 1024

Handler = Callable[[dict[str, Any], PeerCredentials], Awaitable[dict[str, Any]]]


def resolve_group(group: str | int | None) -> int | None:
    """A group name or number as a gid (``None``: the daemon's own group)."""
    if group is None:
        return None
    if isinstance(group, int) or str(group).isdigit():
        return int(group)
    try:
        return grp.getgrnam(str(group)).gr_gid
    except KeyError:
        raise InputError(f"control.group: no such group {group!r} on this machine") from None


class ControlServer:
    def __init__(self, path: Path, handler: Handler, group: str | int | None = None,
                 idle_timeout_s: float = 60.0, max_connections: int = 16):
        self.path = Path(path)
        self.handler = handler
        self.group = group
        self.idle_timeout_s = idle_timeout_s
        self.max_connections = max_connections
        self.policy: AccessPolicy | None = None
        self.refused = 0
        self.requests = 0
        self.connections = 0
        self._server: asyncio.AbstractServer | None = None
        self._inode: tuple[int, int] | None = None
        self._writers: set[asyncio.StreamWriter] = set()

    # ------------------------------------------------------------------ lifecycle

    async def start(self) -> None:
        gid = resolve_group(self.group)
        sock = self._bind(gid)
        try:
            self._server = await asyncio.start_unix_server(self._serve, sock=sock, limit=MAX_LINE_BYTES + 1)
        except BaseException:
            sock.close()
            raise
        st = os.stat(self.path)
        self._inode = (st.st_dev, st.st_ino)
        self.policy = AccessPolicy(st.st_uid, st.st_gid)
        log.info("control_socket_listening", path=str(self.path), mode=oct(stat.S_IMODE(st.st_mode)),
                 uid=st.st_uid, gid=st.st_gid)

    def _bind(self, gid: int | None) -> socket.socket:
        path = self.path
        tmp = path.parent / f".{path.name}.{secrets.token_hex(3)}"
        if len(os.fsencode(tmp)) > MAX_SOCKET_PATH:
            raise InputError(f"control.socket {path}: path too long for a unix socket ({MAX_SOCKET_PATH} bytes)")
        try:
            path.parent.mkdir(parents=True, exist_ok=True, mode=0o750)
            self._check_not_in_use(path)
            sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        except OSError as exc:
            raise InputError(f"control.socket {path}: {exc}") from exc
        try:
            sock.bind(str(tmp))
            try:
                os.chmod(tmp, SOCKET_MODE)
                if gid is not None:
                    os.chown(tmp, -1, gid)
                    self._share_directory(path.parent, gid)
                os.replace(tmp, path)  # the socket appears at its path with its final mode and group
            except BaseException:
                tmp.unlink(missing_ok=True)
                raise
            sock.listen(16)
            sock.setblocking(False)
        except PermissionError as exc:
            sock.close()
            hint = " (the daemon must be a member of control.group)" if gid is not None else ""
            raise InputError(f"control.socket {path}: {exc}{hint}") from exc
        except OSError as exc:
            sock.close()
            raise InputError(f"control.socket {path}: {exc}") from exc
        return sock

    @staticmethod
    def _check_not_in_use(path: Path) -> None:
        try:
            st = os.lstat(path)
        except FileNotFoundError:
            return
        if not stat.S_ISSOCK(st.st_mode):
            raise InputError(f"control.socket {path}: exists and is not a socket; not replacing it")
        probe = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        try:
            probe.settimeout(1.0)
            probe.connect(str(path))
        except OSError:
            return  # stale: a daemon that died left it; the rename replaces it
        finally:
            probe.close()
        raise InputError(f"control.socket {path}: another daemon is serving it")

    @staticmethod
    def _share_directory(directory: Path, gid: int) -> None:
        """Give our own socket directory (systemd's RuntimeDirectory) the control group, so its members
        can reach the socket through a 0750 directory."""
        st = os.stat(directory)
        if st.st_uid == os.geteuid() and st.st_gid != gid:
            os.chown(directory, -1, gid)
            log.info("control_directory_group", path=str(directory), gid=gid)

    async def close(self) -> None:
        if self._server is not None:
            self._server.close()
            for writer in list(self._writers):
                writer.close()
            with contextlib.suppress(Exception):
                await asyncio.wait_for(self._server.wait_closed(), timeout=2.0)
            self._server = None
        # Unlink only our own socket: a newer daemon may have taken the path over.
        with contextlib.suppress(OSError):
            st = os.lstat(self.path)
            if (st.st_dev, st.st_ino) == self._inode:
                self.path.unlink()

    # ------------------------------------------------------------------ connections

    async def _serve(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        self._writers.add(writer)
        try:
            peer = self._admit(writer)
            if peer is None:
                return
            await self._requests(reader, writer, peer)
        except (ConnectionError, asyncio.IncompleteReadError):
            pass
        finally:
            self._writers.discard(writer)
            writer.close()
            with contextlib.suppress(Exception):
                await writer.wait_closed()

    def _admit(self, writer: asyncio.StreamWriter) -> PeerCredentials | None:
        sock = writer.get_extra_info("socket")
        try:
            peer = peer_credentials(sock)
        except OSError as exc:
            self.refused += 1
            log.warning("control_peer_refused", reason=f"no peer credentials: {exc}", refused=self.refused)
            return None
        assert self.policy is not None
        if not self.policy.allows(peer):
            self.refused += 1
            log.warning("control_peer_refused", pid=peer.pid, uid=peer.uid, gid=peer.gid, refused=self.refused)
            writer.write(encode(refusal(FORBIDDEN, self.policy.why_refused(peer))))
            return None
        if len(self._writers) > self.max_connections:
            writer.write(encode(refusal(BAD_REQUEST, f"too many control connections ({self.max_connections})")))
            return None
        self.connections += 1
        return peer

    async def _requests(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter,
                        peer: PeerCredentials) -> None:
        while True:
            try:
                line = await asyncio.wait_for(reader.readline(), timeout=self.idle_timeout_s)
            except asyncio.TimeoutError:
                return
            except (ValueError, asyncio.LimitOverrunError):
                writer.write(encode(refusal(TOO_LARGE, f"request line longer than {MAX_LINE_BYTES} bytes")))
                await writer.drain()
                return
            if not line:
                return
            if not line.endswith(b"\n"):
                return  # the peer went away mid-line
            self.requests += 1
            response = await self._answer(line, peer)
            writer.write(encode(response))
            await writer.drain()

    async def _answer(self, line: bytes, peer: PeerCredentials) -> dict[str, Any]:
        try:
            request = await asyncio.to_thread(decode, line) if len(line) > _BIG_LINE else decode(line)
            return await self.handler(request, peer)
        except ProtocolError as exc:
            return refusal(exc.code, exc.message)
        except Exception as exc:
            log.exception("control_request_failed")
            return refusal(INTERNAL, f"internal error: {type(exc).__name__}: {exc}")
