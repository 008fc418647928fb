"""systemd notify protocol (sd_notify) over $NOTIFY_SOCKET, without a dependency."""

from __future__ import annotations

import os
import socket


class Notifier:
    def __init__(self, path: str | None = None) -> None:
        path = path if path is not None else os.environ.get("NOTIFY_SOCKET", "")
        self.sock = None
        self.addr = None
        if path:
            self.addr = "\0" + path[1:] if path.startswith("@") else path
            self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)

    def send(self, text: str) -> bool:
        if self.sock is None:
            return False
        try:
            self.sock.sendto(text.encode(), self.addr)
            return True
        except OSError:
            return False

    def ready(self) -> bool:
        return self.send("READY=1")

    def status(self, text: str) -> bool:
        return self.send("STATUS=" + text.replace("\n", " ")[:200])

    def watchdog(self) -> bool:
        return self.send("WATCHDOG=1")

    def stopping(self) -> bool:
        return self.send("STOPPING=1")
