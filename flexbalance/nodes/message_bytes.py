"""The bytes of a serialized message that rcl took into its take buffer."""

from __future__ import annotations

import ctypes


class MessageBytes:
    """The bytes of a serialized message as rmw left them in its take buffer."""

    def __init__(self, message):
        self._message = message
        self._buffer_at, self._buffer = None, None

    def __call__(self) -> bytes:
        """Return the message's bytes (a ctypes view of the buffer, rebuilt when rmw moved it)."""
        message = self._message
        where = (message.buffer, message.buffer_capacity)
        if where != self._buffer_at:
            self._buffer_at = where
            self._buffer = (ctypes.c_char * where[1]).from_address(where[0])
        return self._buffer[:message.buffer_length]
