"""DENSO b-CAP: packet codec, TCP client, the slave-mode backend and ``bcap-sim``."""

from .backend import BcapBackend
from .client import BcapClient, BcapConnectionError
from .protocol import BcapError, FramingError, Packet, ProtocolError, Variant

__all__ = ["BcapBackend", "BcapClient", "BcapConnectionError", "BcapError", "FramingError",
           "Packet", "ProtocolError", "Variant"]
