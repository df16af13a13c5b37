"""An asyncio MAVLink endpoint over pymavlink's generated codec.

One `Link` per connection string (`udpin:`, `udpout:`, `tcp:`, `tcpin:`, serial, and MAVSDK's
`udp://`-style forms). It owns one `pymavlink.dialects.v20.ardupilotmega.MAVLink` object
(`link.mav`) that builds, encodes and signs messages and parses what arrives; the bytes move
through asyncio transports (datagram endpoints for UDP, protocol callbacks for TCP, `add_reader`
on a raw tty for serial) — no `mavutil` connection and no thread per link. MAVLink 2 always
(`codec`); signing as the MAVLink 2 spec has it, with a safer check order than pymavlink's
(`signing`).

Hot path: a message is encoded once per send and the same bytes go to every destination; the
receive path does no logging and no per-message allocation beyond pymavlink's own.

The modules, by what they hold: `urls` (connection strings -> `Endpoint`), `settings`
(`LinkSettings`, `Heartbeat`), `status` (`PeerInfo`, `LinkStats`), `subscription`
(`Subscription`), `codec` and `signing` (pymavlink's parser as links use it), `port`, `udp`,
`tcp`, `serial` (the transports), `tlog` (recording), `link` (`Link`, `open_link`). Import the
public names from `mission_io.link` itself.
"""

from mission_io.link.codec import MAVLinkMessage
from mission_io.link.link import Link, open_link
from mission_io.link.port import Address
from mission_io.link.settings import Heartbeat, LinkSettings
from mission_io.link.signing import (
    KEY_BYTES,
    RADIO_UNSIGNED_TYPES,
    describe_frame,
    read_signing_key,
)
from mission_io.link.status import LinkStats, PeerInfo
from mission_io.link.subscription import OverflowPolicy, Subscription
from mission_io.link.urls import DEFAULT_BAUD, Endpoint, EndpointKind, parse_url

__all__ = [
    "DEFAULT_BAUD",
    "KEY_BYTES",
    "RADIO_UNSIGNED_TYPES",
    "Address",
    "Endpoint",
    "EndpointKind",
    "Heartbeat",
    "Link",
    "LinkSettings",
    "LinkStats",
    "MAVLinkMessage",
    "OverflowPolicy",
    "PeerInfo",
    "Subscription",
    "describe_frame",
    "open_link",
    "parse_url",
    "read_signing_key",
]
