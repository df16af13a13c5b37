"""What every transport under a link offers (`Port`), and the limits they share."""

from __future__ import annotations

import asyncio
from typing import TypeAlias

Address: TypeAlias = tuple[str, int]

MAX_WRITE_BUFFER_BYTES = 1 << 20  # per transport; beyond it a send is dropped, never queued


class Port:
    """A transport under a link: writes bytes out, feeds what it reads to the link."""

    def write(self, data: bytes) -> int:
        """Hand `data` to every destination; returns the bytes accepted (0 = dropped)."""
        raise NotImplementedError

    def close(self) -> None:
        raise NotImplementedError

    @property
    def local_address(self) -> Address | None:
        return None

    @property
    def remote_addresses(self) -> tuple[Address, ...]:
        return ()


def sockname(transport: asyncio.BaseTransport | None) -> Address | None:
    if transport is None:
        return None
    name = transport.get_extra_info("sockname")
    return (str(name[0]), int(name[1])) if name else None
