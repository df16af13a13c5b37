"""Connection strings as pymavlink and MAVSDK users write them, parsed into an `Endpoint`."""

from __future__ import annotations

import ipaddress
from dataclasses import dataclass
from typing import Literal

from mission_io.errors import LinkError

EndpointKind = Literal["udpin", "udpout", "tcp", "tcpin", "serial"]

DEFAULT_BAUD = 57600

_EXPECTED = (
    "expected udpin:HOST:PORT, udpout:HOST:PORT, udp:HOST:PORT, tcp:HOST:PORT, "
    "tcpin:HOST:PORT, /dev/DEVICE[,BAUD], udp://HOST:PORT, udpin://HOST:PORT, "
    "udpout://HOST:PORT, tcp://HOST:PORT, tcpout://HOST:PORT, tcpin://HOST:PORT "
    "or serial:///dev/DEVICE[:BAUD]"
)
# pymavlink: `udp:` listens, exactly like `udpin:` (mavutil.mavlink_connection).
_PYMAVLINK_PREFIXES: dict[str, EndpointKind] = {
    "udpin": "udpin",
    "udp": "udpin",
    "udpout": "udpout",
    "tcp": "tcp",
    "tcpin": "tcpin",
}
# MAVSDK 4: `udp://` now means udpout (observed with mavsdk 4.1); `tcpout://` and `tcp://` are
# clients.
_MAVSDK_SCHEMES: dict[str, EndpointKind] = {
    "udp": "udpout",
    "udpin": "udpin",
    "udpout": "udpout",
    "tcp": "tcp",
    "tcpout": "tcp",
    "tcpin": "tcpin",
    "serial": "serial",
}
_LISTENERS: frozenset[str] = frozenset({"udpin", "tcpin"})
_KINDS_TEXT = "udpin, udpout, tcp, tcpin, serial"


@dataclass(frozen=True)
class Endpoint:
    """Where a link goes: a network `kind` with host and port, or a serial device and baud."""

    kind: EndpointKind
    host: str = ""
    port: int = 0
    device: str = ""
    baud: int = 0

    def __post_init__(self) -> None:
        if self.kind == "serial":
            if not self.device or self.baud <= 0 or self.host or self.port:
                raise LinkError(f"bad serial endpoint {self!r}: needs a device and a baud > 0")
        elif self.kind in _PYMAVLINK_PREFIXES.values():
            lowest_port = 0 if self.kind in _LISTENERS else 1
            if not self.host or not lowest_port <= self.port <= 65535 or self.device or self.baud:
                raise LinkError(
                    f"bad {self.kind} endpoint {self!r}: needs a host and a port in "
                    f"{lowest_port}..65535"
                )
        else:
            raise LinkError(f"bad endpoint kind {self.kind!r}: expected one of {_KINDS_TEXT}")

    @property
    def url(self) -> str:
        """The pymavlink form of this endpoint; `parse_url(e.url) == e`."""
        if self.kind == "serial":
            return f"{self.device},{self.baud}"
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"{self.kind}:{host}:{self.port}"

    def __str__(self) -> str:
        return self.url

    @property
    def is_loopback(self) -> bool:
        """Whether the link stays on this machine: a network endpoint whose host is a loopback
        address or ``localhost``. A listener on 0.0.0.0 or ``::`` (every interface), any other
        host name (not resolved: it may be another machine) and a serial port are not."""
        if self.kind == "serial":
            return False
        if self.host.lower() == "localhost":
            return True
        try:
            return ipaddress.ip_address(self.host).is_loopback
        except ValueError:
            return False


def parse_url(url: str) -> Endpoint:
    """Parse a pymavlink or MAVSDK connection string into an `Endpoint`.

    pymavlink: ``udpin:HOST:PORT``, ``udpout:HOST:PORT``, ``udp:HOST:PORT`` (= udpin),
    ``tcp:HOST:PORT``, ``tcpin:HOST:PORT``, ``/dev/ttyUSB0,921600`` or ``/dev/ttyUSB0``
    (57600 baud). MAVSDK: ``udp://`` (= udpout, as MAVSDK 4), ``udpin://``, ``udpout://``,
    ``tcp://`` / ``tcpout://`` (client), ``tcpin://``, ``serial:///dev/ttyUSB0:57600``.
    An IPv6 host goes in brackets (``udpin:[::1]:14550``). Port 0 (any free port) is allowed for
    the listeners (udpin, tcpin) only. Raises `LinkError` with a one-line message otherwise.
    """
    if not isinstance(url, str):
        raise LinkError(f"bad connection string {url!r}: not a string; {_EXPECTED}")
    text = url.strip()
    if "://" in text:
        scheme, _, rest = text.partition("://")
        kind = _MAVSDK_SCHEMES.get(scheme.lower())
        if kind is None:
            raise LinkError(
                f"bad connection string {url!r}: unknown scheme {scheme!r}; {_EXPECTED}"
            )
        if kind == "serial":
            return _parse_serial(url, rest, ":", "serial:///dev/DEVICE[:BAUD]")
        return _parse_network(url, kind, rest, f"{scheme.lower()}://HOST:PORT")
    if text.startswith("/"):
        return _parse_serial(url, text, ",", "/dev/DEVICE[,BAUD]")
    prefix, sep, rest = text.partition(":")
    kind = _PYMAVLINK_PREFIXES.get(prefix.lower())
    if kind is None or not sep:
        raise LinkError(f"bad connection string {url!r}: {_EXPECTED}")
    return _parse_network(url, kind, rest, f"{prefix.lower()}:HOST:PORT")


def _parse_network(url: str, kind: EndpointKind, rest: str, form: str) -> Endpoint:
    def bad(why: str) -> LinkError:
        return LinkError(f"bad connection string {url!r}: {why}; expected {form}")

    if rest.startswith("["):  # [IPv6]:PORT
        host, closing, tail = rest[1:].partition("]")
        if not closing or not tail.startswith(":"):
            raise bad("unclosed '[' or no ':PORT' after the IPv6 address")
        port_text = tail[1:]
    else:
        host, sep, port_text = rest.rpartition(":")
        if not sep:
            raise bad("no ':PORT'")
        if ":" in host:
            raise bad("put an IPv6 host in brackets, e.g. [::1]")
    if not host:
        raise bad("HOST is missing")
    if not port_text.isdigit() or not 0 <= int(port_text) <= 65535:
        raise bad(f"PORT {port_text!r} is not a number in 0..65535")
    port = int(port_text)
    if port == 0 and kind not in _LISTENERS:
        raise bad("PORT 0 (any free port) only makes sense for udpin and tcpin")
    return Endpoint(kind=kind, host=host, port=port)


def _parse_serial(url: str, rest: str, separator: str, form: str) -> Endpoint:
    def bad(why: str) -> LinkError:
        return LinkError(f"bad connection string {url!r}: {why}; expected {form}")

    if separator == ",":
        device, sep, baud_text = rest.partition(",")
        if sep and not baud_text:
            raise bad("BAUD is missing after ','")
    else:
        device, sep, baud_text = rest.rpartition(":")
        if sep and not baud_text:
            raise bad("BAUD is missing after ':'")
        if not sep or not baud_text.isdigit():
            # no baud given: a ':' inside a by-path device name is not a baud
            device, baud_text = rest, ""
    if not device.startswith("/") or device == "/":
        raise bad("DEVICE must be a path such as /dev/ttyUSB0")
    if not baud_text:
        return Endpoint(kind="serial", device=device, baud=DEFAULT_BAUD)
    if not baud_text.isdigit() or int(baud_text) <= 0:
        raise bad(f"BAUD {baud_text!r} is not a positive number")
    return Endpoint(kind="serial", device=device, baud=int(baud_text))
