"""The zenform contract: keys, messages, Zenoh configuration, MCAP schemas."""

from .errors import BadInput, ProtocolError, ZenformError
from .events import EventKind
from .keys import Keys, message_type_of_topic
from .messages import (
    DECODERS,
    VERSION,
    Cmd,
    Event,
    Goal,
    Sense,
    WorldState,
    decode_event,
    payload_as,
    peek_time_ns,
    typed,
)
from .session import check_endpoint, open_session, zenoh_config

__all__ = [
    "BadInput", "DECODERS", "VERSION", "Cmd", "Event", "EventKind", "Goal", "Keys", "ProtocolError", "Sense",
    "WorldState", "ZenformError", "check_endpoint", "decode_event", "message_type_of_topic", "open_session",
    "payload_as", "peek_time_ns", "typed", "zenoh_config",
]
