"""Opening MAVLink links from pymavlink-style URLs on the MAVLink 2 ardupilotmega dialect.

URLs follow pymavlink (FORMATS.md section 5): ``udpin:HOST:PORT`` listens and answers whoever
last sent, ``udpout:HOST:PORT`` sends to a fixed peer, ``tcpin:HOST:PORT`` accepts one client,
``tcp:HOST:PORT`` connects. They are checked here, once, so a typo is an error that names the
URL at start-up instead of a pymavlink traceback or a socket that silently never receives.
"""

from __future__ import annotations

import ipaddress
import os
import socket
from dataclasses import dataclass

from streetnavd.errors import InputError

#: Schemes we accept, with what they do.
SCHEMES = {
    "udpin": "listen on UDP and answer the last sender",
    "udpout": "send UDP to a fixed peer",
    "tcpin": "accept one TCP client",
    "tcp": "connect to a TCP server",
}

DIALECT = "ardupilotmega"


@dataclass(frozen=True)
class LinkUrl:
    """A checked link address; ``str()`` gives the pymavlink form back."""

    scheme: str
    host: str
    port: int

    def __str__(self) -> str:
        return f"{self.scheme}:{self.host}:{self.port}"

    @property
    def listens(self) -> bool:
        """True when this end waits for the peer to speak first (``udpin``, ``tcpin``)."""
        return self.scheme in ("udpin", "tcpin")


def parse_link_url(url: str) -> LinkUrl:
    """Check a pymavlink URL; raises :class:`InputError` saying what is wrong and what is accepted.

    ``udp://`` style (MAVSDK's) is refused with a hint, since pymavlink would treat it as a
    serial device path.
    """
    text = url.strip()
    if "://" in text:
        raise InputError(
            f"link URL {url!r}: use pymavlink's form SCHEME:HOST:PORT (e.g. udpin:127.0.0.1:14550), "
            "not SCHEME://"
        )
    parts = text.split(":")
    if len(parts) != 3:
        raise InputError(f"link URL {url!r}: expected SCHEME:HOST:PORT with SCHEME one of {', '.join(SCHEMES)}, "
                         "or serial:DEVICE:BAUD")
    scheme, host, port_text = parts
    if scheme not in SCHEMES:
        raise InputError(f"link URL {url!r}: unknown scheme {scheme!r} (one of {', '.join(SCHEMES)}, or "
                         "serial:DEVICE:BAUD)")
    if not host:
        raise InputError(f"link URL {url!r}: missing host")
    try:
        port = int(port_text)
    except ValueError:
        raise InputError(f"link URL {url!r}: port {port_text!r} is not a number") from None
    # Port 0 lets a listening end take any free port (tests read it back with local_port()).
    lowest = 0 if scheme in ("udpin", "tcpin") else 1
    if not lowest <= port < 65536:
        raise InputError(f"link URL {url!r}: port {port} out of range {lowest}..65535")
    if host != "localhost":
        try:
            ipaddress.ip_address(host)
        except ValueError:
            try:
                socket.getaddrinfo(host, None)
            except OSError:
                raise InputError(f"link URL {url!r}: cannot resolve host {host!r}") from None
    return LinkUrl(scheme=scheme, host=host, port=port)


def use_mavlink2_dialect() -> None:
    """Switch pymavlink to MAVLink 2 and the ardupilotmega dialect, process-wide.

    pymavlink chooses the wire version from the ``MAVLINK20`` environment variable when a dialect
    is loaded (MAVProxy sets it the same way). MAVLink 2 is required for signing and for the
    extension fields (mission_type, reset_counter) our peers rely on, so every link we open
    uses it.
    """
    os.environ["MAVLINK20"] = "1"
    from pymavlink import mavutil

    if getattr(mavutil, "current_dialect", None) != DIALECT or mavutil.mavlink.WIRE_PROTOCOL_VERSION != "2.0":
        mavutil.set_dialect(DIALECT)


def dialect_module():
    """The pymavlink MAVLink 2 ardupilotmega module (message classes and enums)."""
    use_mavlink2_dialect()
    from pymavlink.dialects.v20 import ardupilotmega

    return ardupilotmega


def open_link(url: str | LinkUrl, source_system: int, source_component: int):
    """Open a pymavlink connection (a ``mavutil.mavfile``) for a checked URL.

    The connection does not block: reading is ``conn.recv_msg()`` returning ``None`` when no
    complete message is waiting. Errors opening the socket become :class:`InputError` naming the URL.
    """
    link_url = url if isinstance(url, LinkUrl) else parse_link_url(url)
    use_mavlink2_dialect()
    from pymavlink import mavutil

    try:
        conn = mavutil.mavlink_connection(
            str(link_url),
            source_system=source_system,
            source_component=source_component,
            dialect=DIALECT,
            autoreconnect=False,
        )
    except OSError as exc:
        raise InputError(f"link URL {link_url}: cannot open: {exc}") from exc
    # Parse errors come back as BAD_DATA messages rather than exceptions, so one corrupt
    # datagram cannot take the link down; callers count them.
    conn.mav.robust_parsing = True
    return conn


def connect_tcp_once(url: LinkUrl, source_system: int, source_component: int, timeout_s: float = 0.5):
    """One attempt to open a ``tcp:`` link, bounded by ``timeout_s`` (pymavlink retries and sleeps).

    Raises OSError when the peer is not there; the caller decides when to try again.
    """
    use_mavlink2_dialect()
    from pymavlink import mavutil

    class _OneShotTcp(mavutil.mavtcp):
        def do_connect(self) -> None:
            sock = socket.create_connection(self.destination_addr, timeout=timeout_s)
            sock.setblocking(False)
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            mavutil.set_close_on_exec(sock.fileno())
            self.port = sock

    conn = _OneShotTcp(f"{url.host}:{url.port}", source_system=source_system, source_component=source_component)
    conn.mav.robust_parsing = True
    return conn


def local_port(conn) -> int | None:
    """The local port a pymavlink UDP or TCP-listening connection is bound to (after port 0)."""
    sock = getattr(conn, "listen", None) or getattr(conn, "port", None)
    if sock is None or not hasattr(sock, "getsockname"):
        return None
    return int(sock.getsockname()[1])
