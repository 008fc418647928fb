"""A fault-injecting UDP proxy for a MAVLink link (loopback only), seeded and bounded in time.

    python -m sitl.faultproxy --listen 127.0.0.1:14551 --upstream 127.0.0.1:14560 \
        --loss 0.2 --delay-ms 100 --jitter-ms 50 [--dup 0.01] [--reorder 0.01] \
        [--outage START:DURATION ...] [--seed 1] [--duration S]

The client side (e.g. the service with ``udpout:127.0.0.1:14551``) talks to ``--listen``; the
proxy forwards each datagram to ``--upstream`` (e.g. the SITL with ``udpin:127.0.0.1:14560``)
from its own socket and sends the replies back to the last client address. Both directions get
the same faults: each datagram is dropped with probability ``loss``, otherwise delivered after
``delay +- jitter`` (uniform), duplicated with probability ``dup``, and held back behind the
next one with probability ``reorder``; during an outage window (seconds since the proxy
started) everything is dropped. Counters are printed at exit.

``--tcp``: the same between a TCP client and a TCP server (e.g. the service with
``tcp:127.0.0.1:P`` and the SITL with ``tcp:127.0.0.1:Q``), one upstream connection per client.
TCP loses nothing and keeps order, so the faults are what a lossy link does to a TCP stream:
each chunk is delayed by ``delay +- jitter`` (never overtaking the one before), a "lost" one
waits a retransmission timeout (``--rto-ms``, 200) more, an outage holds the stream until it
ends, and ``--reset AT`` (seconds, repeatable) cuts every connection (the client must reconnect).
"""

from __future__ import annotations

import argparse
import heapq
import random
import selectors
import signal
import socket
import sys
import time
from dataclasses import dataclass, field


@dataclass
class Faults:
    loss: float = 0.0
    delay_s: float = 0.0
    jitter_s: float = 0.0
    dup: float = 0.0
    reorder: float = 0.0
    outages: list = field(default_factory=list)      # [(start_s, duration_s)]

    def __post_init__(self) -> None:
        for k in ("loss", "dup", "reorder"):
            v = getattr(self, k)
            if not 0.0 <= v <= 1.0:
                raise ValueError(f"{k} must be in [0, 1], got {v}")
        if self.delay_s < 0 or self.jitter_s < 0 or self.jitter_s > self.delay_s:
            raise ValueError("need 0 <= jitter <= delay")


class FaultProxy:
    def __init__(self, listen: tuple[str, int], upstream: tuple[str, int], faults: Faults, seed: int = 0,
                 clock=time.monotonic) -> None:
        self.f = faults
        self.rng = random.Random(seed)
        self.clock = clock
        self.t0 = clock()
        self.down = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)     # faces the client
        self.down.bind(listen)
        self.up = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)       # faces the upstream
        self.up.bind((listen[0], 0))
        self.upstream = upstream
        self.client: tuple | None = None
        self.sel = selectors.DefaultSelector()
        self.sel.register(self.down, selectors.EVENT_READ, "down")
        self.sel.register(self.up, selectors.EVENT_READ, "up")
        self.queue: list = []                   # (due, seq, sock, data, addr)
        self.seq = 0
        self.held: dict[str, tuple] = {}
        self.stats = {"in": 0, "dropped": 0, "outage_dropped": 0, "duplicated": 0, "reordered": 0, "sent": 0}
        self.stop = False

    @property
    def port(self) -> int:
        return self.down.getsockname()[1]

    def in_outage(self) -> bool:
        t = self.clock() - self.t0
        return any(s <= t < s + d for s, d in self.f.outages)

    def _schedule(self, sock, data: bytes, addr, direction: str) -> None:
        self.stats["in"] += 1
        if self.in_outage():
            self.stats["outage_dropped"] += 1
            return
        if self.rng.random() < self.f.loss:
            self.stats["dropped"] += 1
            return
        copies = 2 if self.rng.random() < self.f.dup else 1
        self.stats["duplicated"] += copies - 1
        for _ in range(copies):
            if direction not in self.held and self.rng.random() < self.f.reorder:
                self.held[direction] = (sock, data, addr)       # goes out after the next one
                self.stats["reordered"] += 1
                continue
            due = self.clock() + self.f.delay_s + self.rng.uniform(-self.f.jitter_s, self.f.jitter_s)
            self.seq += 1
            heapq.heappush(self.queue, (due, self.seq, sock, data, addr))
            if direction in self.held:
                s2, d2, a2 = self.held.pop(direction)
                self.seq += 1
                heapq.heappush(self.queue, (due + 1e-4, self.seq, s2, d2, a2))

    def run(self, duration_s: float | None = None) -> None:
        end = None if duration_s is None else self.t0 + duration_s
        while not self.stop and (end is None or self.clock() < end):
            now = self.clock()
            while self.queue and self.queue[0][0] <= now:
                _, _, sock, data, addr = heapq.heappop(self.queue)
                if addr is not None:
                    try:
                        sock.sendto(data, addr)
                        self.stats["sent"] += 1
                    except OSError:
                        pass
            timeout = 0.05 if not self.queue else max(0.0, min(0.05, self.queue[0][0] - now))
            for key, _ in self.sel.select(timeout):
                try:
                    data, addr = key.fileobj.recvfrom(65536)
                except OSError:
                    continue
                if key.data == "down":
                    self.client = addr
                    self._schedule(self.up, data, self.upstream, "up")
                else:
                    self._schedule(self.down, data, self.client, "down")

    def close(self) -> None:
        self.sel.close()
        self.down.close()
        self.up.close()


class TcpFaultProxy:
    """TCP variant: see the module docstring."""

    def __init__(self, listen: tuple[str, int], upstream: tuple[str, int], faults: Faults, seed: int = 0,
                 rto_s: float = 0.2, resets: list | None = None, clock=time.monotonic) -> None:
        if faults.dup or faults.reorder:
            raise ValueError("--dup and --reorder do not apply to TCP (a TCP stream has neither)")
        self.f = faults
        self.rng = random.Random(seed)
        self.clock = clock
        self.t0 = clock()
        self.rto = rto_s
        self.resets = sorted(resets or [])
        self.ls = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.ls.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.ls.bind(listen)
        self.ls.listen(4)
        self.ls.setblocking(False)
        self.upstream = upstream
        self.sel = selectors.DefaultSelector()
        self.sel.register(self.ls, selectors.EVENT_READ, None)
        self.peer: dict[socket.socket, socket.socket] = {}
        self.queue: list = []                 # (due, seq, dst socket, data)
        self.last_due: dict[socket.socket, float] = {}
        self.outbuf: dict[socket.socket, bytearray] = {}
        self.seq = 0
        self.stats = {"in": 0, "rto_delayed": 0, "outage_held": 0, "resets": 0, "connections": 0, "sent": 0}
        self.stop = False

    @property
    def port(self) -> int:
        return self.ls.getsockname()[1]

    def _outage_end(self, t: float) -> float | None:
        for s, d in self.f.outages:
            if s <= t < s + d:
                return self.t0 + s + d
        return None

    def _accept(self) -> None:
        try:
            c, _ = self.ls.accept()
        except OSError:
            return
        try:
            u = socket.create_connection(self.upstream, timeout=2.0)
        except OSError:
            c.close()
            return
        for s in (c, u):
            s.setblocking(False)
            s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            self.sel.register(s, selectors.EVENT_READ, "data")
            self.outbuf[s] = bytearray()
        self.peer[c], self.peer[u] = u, c
        self.stats["connections"] += 1

    def _close_pair(self, s: socket.socket) -> None:
        for x in (s, self.peer.get(s)):
            if x is None or x not in self.peer:
                continue
            try:
                self.sel.unregister(x)
            except (KeyError, ValueError):
                pass
            try:
                x.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, b"\x01\x00\x00\x00\x00\x00\x00\x00")
            except OSError:
                pass
            x.close()
            self.peer.pop(x, None)
            self.outbuf.pop(x, None)
            self.last_due.pop(x, None)
        self.queue = [q for q in self.queue if q[2] in self.peer]
        heapq.heapify(self.queue)

    def _schedule(self, dst: socket.socket, data: bytes) -> None:
        now = self.clock()
        self.stats["in"] += 1
        due = now + self.f.delay_s + self.rng.uniform(-self.f.jitter_s, self.f.jitter_s)
        if self.rng.random() < self.f.loss:
            due += self.rto
            self.stats["rto_delayed"] += 1
        end = self._outage_end(now - self.t0)
        if end is not None:
            due = max(due, end)
            self.stats["outage_held"] += 1
        due = max(due, self.last_due.get(dst, 0.0))       # a stream keeps its order
        self.last_due[dst] = due
        self.seq += 1
        heapq.heappush(self.queue, (due, self.seq, dst, data))

    def _flush(self, s: socket.socket) -> None:
        buf = self.outbuf.get(s)
        if not buf:
            return
        try:
            n = s.send(buf)
            del buf[:n]
            self.stats["sent"] += n
        except BlockingIOError:
            pass
        except OSError:
            self._close_pair(s)

    def run(self, duration_s: float | None = None) -> None:
        end = None if duration_s is None else self.t0 + duration_s
        while not self.stop and (end is None or self.clock() < end):
            now = self.clock()
            while self.resets and now - self.t0 >= self.resets[0]:
                self.resets.pop(0)
                for s in list(self.peer):
                    self._close_pair(s)
                self.stats["resets"] += 1
            while self.queue and self.queue[0][0] <= now:
                _, _, dst, data = heapq.heappop(self.queue)
                if dst in self.outbuf:
                    self.outbuf[dst] += data
            for s in list(self.outbuf):
                self._flush(s)
            timeout = 0.02 if not self.queue else max(0.0, min(0.02, self.queue[0][0] - now))
            for key, _ in self.sel.select(timeout):
                if key.data is None:
                    self._accept()
                    continue
                s = key.fileobj
                try:
                    data = s.recv(65536)
                except BlockingIOError:
                    continue
                except OSError:
                    data = b""
                if not data:
                    self._close_pair(s)
                    continue
                if s in self.peer:
                    self._schedule(self.peer[s], data)

    def close(self) -> None:
        for s in list(self.peer):
            self._close_pair(s)
        self.sel.close()
        self.ls.close()


def _hostport(s: str) -> tuple[str, int]:
    host, port = s.rsplit(":", 1)
    if host not in ("127.0.0.1", "::1", "localhost"):
        raise argparse.ArgumentTypeError("loopback addresses only")
    return host, int(port)


def _outage(s: str) -> tuple[float, float]:
    a, b = s.split(":")
    return float(a), float(b)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m sitl.faultproxy", description=__doc__.split("\n")[0])
    ap.add_argument("--listen", type=_hostport, required=True)
    ap.add_argument("--upstream", type=_hostport, required=True)
    ap.add_argument("--loss", type=float, default=0.0)
    ap.add_argument("--delay-ms", type=float, default=0.0)
    ap.add_argument("--jitter-ms", type=float, default=0.0)
    ap.add_argument("--dup", type=float, default=0.0)
    ap.add_argument("--reorder", type=float, default=0.0)
    ap.add_argument("--outage", type=_outage, action="append", default=[], metavar="START:DURATION")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--duration", type=float, default=None)
    ap.add_argument("--tcp", action="store_true", help="proxy a TCP stream instead of UDP datagrams")
    ap.add_argument("--rto-ms", type=float, default=200.0, help="TCP: extra delay of a 'lost' chunk")
    ap.add_argument("--reset", type=float, action="append", default=[], metavar="AT",
                    help="TCP: cut every connection at this time (s since start); repeatable")
    a = ap.parse_args(argv)
    try:
        faults = Faults(a.loss, a.delay_ms / 1e3, a.jitter_ms / 1e3, a.dup, a.reorder, a.outage)
        if a.tcp:
            px = TcpFaultProxy(a.listen, a.upstream, faults, a.seed, a.rto_ms / 1e3, a.reset)
        elif a.reset:
            raise ValueError("--reset needs --tcp")
        else:
            px = FaultProxy(a.listen, a.upstream, faults, a.seed)
    except (ValueError, OSError) as e:
        print(f"faultproxy: {e}", file=sys.stderr)
        return 2

    def stop(*_):
        px.stop = True

    signal.signal(signal.SIGTERM, stop)
    signal.signal(signal.SIGINT, stop)
    print(f"faultproxy: {'tcp' if a.tcp else 'udp'} 127.0.0.1:{px.port} -> {a.upstream[0]}:{a.upstream[1]}", flush=True)
    try:
        px.run(a.duration)
    finally:
        print("faultproxy: " + ", ".join(f"{k} {v}" for k, v in px.stats.items()), flush=True)
        px.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
