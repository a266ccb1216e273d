"""The address of `bench run|soak --live [HOST:PORT]` (docs/live.md): loopback unless the user
says otherwise. Light on purpose (no foxglove): the verbs' parsers import it for `bench --help`.
"""

from __future__ import annotations

import ipaddress
import re
import socket
import sys

from dbc.errors import SpecError

DEFAULT_ADDRESS = "127.0.0.1:8765"


# ---- the address --------------------------------------------------------------------------------

def parse_address(text: str) -> tuple[str, int]:
    """``HOST:PORT`` -> (host, port). HOST: an IPv4 address, ``localhost`` or ``[IPv6]``; PORT:
    1..65535. SpecError (one line) otherwise."""
    m = re.fullmatch(r"(\[[^\]]*\]|[^:\[\]]+):(\d{1,5})", text.strip())
    if m is None:
        raise SpecError(f"--live '{text}': expected HOST:PORT, e.g. {DEFAULT_ADDRESS}")
    host, port = m.group(1).strip("[]"), int(m.group(2))
    if not 1 <= port <= 65535:
        raise SpecError(f"--live '{text}': port must be 1..65535")
    if host != "localhost":
        try:
            ipaddress.ip_address(host)
        except ValueError:
            raise SpecError(f"--live '{text}': HOST must be an IP address or localhost") from None
    return host, port


def is_loopback(host: str) -> bool:
    """True for localhost and the loopback ranges (127.0.0.0/8, ::1)."""
    return host == "localhost" or ipaddress.ip_address(host).is_loopback


def check_address(text: str, allow_remote: bool, verb: str) -> tuple[str, int]:
    """The address of ``--live``: loopback, or any address with ``--live-allow-remote`` (then one
    warning line on stderr). SpecError (one line, exit 2) for a bad or refused address."""
    host, port = parse_address(text)
    if not is_loopback(host):
        if not allow_remote:
            raise SpecError(f"--live {text}: not a loopback address; pass --live-allow-remote to "
                            f"serve the bus to other machines")
        sys.stderr.write(f"bench {verb}: warning: --live {text} is not loopback: anyone who can "
                         f"reach it sees the bus\n")
    return host, port


def probe_listen(host: str, port: int) -> None:
    """Bind ``host:port`` once and let it go again, as the server will (SO_REUSEADDR), so a port
    in use is one line before anything starts. SpecError (exit 2) if it cannot be bound."""
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    try:
        with socket.socket(family, socket.SOCK_STREAM) as s:
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            s.bind((host, port))
    except OSError as exc:
        why = (exc.strerror or str(exc)).lower()
        raise SpecError(f"--live {host}:{port}: cannot listen there: {why}") from None


def listen_address(text: str, allow_remote: bool, verb: str) -> tuple[str, int]:
    """:func:`check_address`, then :func:`probe_listen`: what `bench run|soak --live` use."""
    host, port = check_address(text, allow_remote, verb)
    probe_listen(host, port)
    return host, port


def url(host: str, port: int) -> str:
    """The WebSocket URL a Foxglove client opens."""
    return f"ws://[{host}]:{port}" if ":" in host else f"ws://{host}:{port}"
