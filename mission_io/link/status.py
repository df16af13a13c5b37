"""What a link knows while it runs: the peers it heard (`PeerInfo`) and its counters
(`LinkStats`)."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from mission_io.link.settings import Heartbeat


@dataclass(slots=True)
class PeerInfo:
    """What we know of one (system_id, component_id) heard on the link; updated in place.

    Times are `time.monotonic()` seconds. `heartbeat` is the last HEARTBEAT's content.
    """

    system_id: int
    component_id: int
    first_heard_s: float
    last_heard_s: float
    messages: int = 0
    last_heartbeat_s: float | None = None
    heartbeat: Heartbeat | None = None


@dataclass(slots=True)
class LinkStats:
    """Live counters of a link (copy with `snapshot()`).

    - `messages_out` counts each message once, however many destinations it went to;
      `bytes_out` counts bytes handed to transports (per destination).
    - `send_drops`: sends that went nowhere (no remote heard yet, TCP disconnected, a full
      transport buffer, a dead serial port).
    - `filtered`: received messages addressed to another system/component, not delivered.
    - `queue_drops`: messages a full subscription queue discarded.
    """

    messages_in: int = 0
    messages_out: int = 0
    bytes_in: int = 0
    bytes_out: int = 0
    parse_errors: int = 0
    signing_rejects: int = 0
    queue_drops: int = 0
    filtered: int = 0
    send_drops: int = 0
    transport_errors: int = 0

    def snapshot(self) -> LinkStats:
        return dataclasses.replace(self)
