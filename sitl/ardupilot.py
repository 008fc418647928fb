"""The real ArduPilot Rover SITL firmware (``ardurover``) as a process, and a ground station for it.

Not a stand-in: this starts the firmware binary from ``../shared/ardupilot/`` (or
``$ROVERNAV_ARDUPILOT_DIR``) with its own physics (``--model rover`` is a car with Ackermann
steering, ``--model rover-skid`` a skid-steer vehicle), so tests, the probe and benchmarks can
hold rovernav and the stub against the real thing.

- :class:`Firmware` copies the binary into a scratch folder (it writes ``eeprom.bin`` and logs
  there, and CI lays ``shared/`` without write or run bits), picks an instance number whose TCP
  ports are free (``-I N`` moves SERIAL0/1/2 to 5760/5762/5763 + 10 N), starts it and waits
  until SERIAL0 listens. The firmware listens on every address; connect on loopback only.
- :class:`GroundStation` talks to it over pymavlink as a GCS would on SERIAL0: the firmware
  does not boot before a client connects there. It waits for the EKF, arms and sets GUIDED.

Waiting is on events (messages, acknowledgements) with wall-clock bounds only as time-outs.
"""

from __future__ import annotations

import math
import os
import shutil
import signal
import socket
import subprocess
import tempfile
import time
from pathlib import Path

from pymavlink import mavutil

FRAMES = {"car": ("rover", ("rover.parm",)), "skid": ("rover-skid", ("rover.parm", "rover-skid.parm"))}
GUIDED, HOLD = 15, 4
HOME = "-35.363261,149.165230,584,353"


def firmware_dir() -> Path | None:
    """Where ``ardurover`` and its parameter files are, or None when they are absent."""
    env = os.environ.get("ROVERNAV_ARDUPILOT_DIR")
    cands = [Path(env)] if env else []
    cands.append(Path(__file__).resolve().parents[2] / "shared" / "ardupilot")
    for d in cands:
        if (d / "ardurover").is_file():
            return d
    return None


def _port_free(port: int) -> bool:
    for host in ("0.0.0.0", "127.0.0.1"):
        s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        try:
            s.bind((host, port))
        except OSError:
            return False
        finally:
            s.close()
    return True


class FirmwareError(RuntimeError):
    pass


class Firmware:
    """One ``ardurover`` process. ``frame``: "car" or "skid". Use as a context manager."""

    def __init__(self, frame: str = "car", *, speedup: float = 5.0, home: str = HOME,
                 directory: Path | None = None, instance: int | None = None) -> None:
        if frame not in FRAMES:
            raise ValueError(f"frame must be one of {', '.join(FRAMES)}, got {frame!r}")
        self.frame = frame
        self.speedup = speedup
        self.home = home
        self.src = directory or firmware_dir()
        if self.src is None:
            raise FirmwareError("ardurover not found (../shared/ardupilot or $ROVERNAV_ARDUPILOT_DIR)")
        self.instance = instance
        self.proc: subprocess.Popen | None = None
        self.work: Path | None = None
        self._tmp = None

    # ports of SERIAL0 (the GCS), SERIAL1 and SERIAL2
    def port(self, serial: int) -> int:
        return 5760 + 10 * self.instance + (0 if serial == 0 else serial + 1)

    def url(self, serial: int) -> str:
        return f"tcp:127.0.0.1:{self.port(serial)}"

    def _pick_instance(self) -> int:
        import random
        rnd = random.Random(os.getpid() ^ time.monotonic_ns())
        for n in rnd.sample(range(1, 200), 199):
            ports = [5760 + 10 * n + k for k in (0, 2, 3)] + [5501 + 10 * n]
            if all(_port_free(p) for p in ports):
                return n
        raise FirmwareError("no free instance number for ardurover's ports")

    def start(self, attempts: int = 2) -> "Firmware":
        self._tmp = tempfile.TemporaryDirectory(prefix=f"ardurover-{self.frame}-")
        self.work = Path(self._tmp.name)
        exe = self.work / "ardurover"
        shutil.copy(self.src / "ardurover", exe)
        exe.chmod(0o755)
        model, parms = FRAMES[self.frame]
        for p in parms:
            shutil.copy(self.src / p, self.work / p)
        last = ""
        for _ in range(attempts):
            if self.instance is None or not _port_free(self.port(0)):
                self.instance = self._pick_instance()
            cmd = [str(exe), "--model", model, "--speedup", f"{self.speedup:g}", f"-I{self.instance}", "-w",
                   "--home", self.home, "--defaults", ",".join(parms)]
            log = open(self.work / "firmware.log", "w")
            self.proc = subprocess.Popen(cmd, cwd=self.work, stdout=log, stderr=subprocess.STDOUT,
                                         stdin=subprocess.DEVNULL, start_new_session=True)
            log.close()
            deadline = time.monotonic() + 20.0
            while time.monotonic() < deadline and self.proc.poll() is None:
                if not _port_free(self.port(0)):     # SERIAL0 listens (no client yet: no boot yet)
                    return self
                time.sleep(0.05)
            last = (self.work / "firmware.log").read_text(errors="replace")[-2000:]
            self.stop()
            self.instance = None
        raise FirmwareError(f"ardurover ({self.frame}) did not start: {last}")

    def alive(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def stop(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)          # its own pid only
            try:
                self.proc.wait(10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5)
        self.proc = None

    def close(self) -> None:
        self.stop()
        if self._tmp is not None:
            self._tmp.cleanup()
            self._tmp = None

    def __enter__(self) -> "Firmware":
        return self.start() if self.proc is None else self

    def __exit__(self, *exc) -> None:
        self.close()


class GroundStation:
    """A minimal GCS on one MAVLink link (pymavlink): what an operator's ground station does
    before a companion computer may drive: wait for the autopilot, its position estimate, arm,
    GUIDED. Also reads LOCAL_POSITION_NED and ATTITUDE for judging a run."""

    def __init__(self, url: str, *, source_system: int = 255, timeout_s: float = 60.0) -> None:
        deadline = time.monotonic() + timeout_s
        last = None
        while True:
            try:
                self.m = mavutil.mavlink_connection(url, source_system=source_system, source_component=190,
                                                    autoreconnect=False, retries=0)
                break
            except OSError as e:
                last = e
                if time.monotonic() > deadline:
                    raise FirmwareError(f"cannot connect to {url}: {last}") from None
                time.sleep(0.1)
        hb = self.m.wait_heartbeat(timeout=timeout_s)
        if hb is None:
            raise FirmwareError(f"no heartbeat on {url}")
        self.sys, self.comp = self.m.target_system, self.m.target_component or 1
        self.texts: list[str] = []

    def close(self) -> None:
        try:
            self.m.close()
        except Exception:
            pass

    def heartbeat(self) -> None:
        self.m.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_GCS, mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)

    def stream(self, msg_id: int, hz: float) -> None:
        self.m.mav.command_long_send(self.sys, self.comp, mavutil.mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                     msg_id, int(1e6 / hz), 0, 0, 0, 0, 0)

    def recv(self, types=None, timeout: float = 1.0):
        msg = self.m.recv_match(type=types, blocking=True, timeout=timeout)
        if msg is not None and msg.get_type() == "STATUSTEXT":
            self.texts.append(msg.text)
        return msg

    def command(self, cmd: int, *params, timeout_s: float = 3.0) -> int | None:
        p = list(params) + [0.0] * (7 - len(params))
        self.m.mav.command_long_send(self.sys, self.comp, cmd, 0, *p)
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            a = self.recv(["COMMAND_ACK", "STATUSTEXT"], timeout=0.5)
            if a is not None and a.get_type() == "COMMAND_ACK" and a.command == cmd:
                return a.result
        return None

    def arm_guided(self, timeout_s: float = 120.0) -> None:
        """Arm (retried while the firmware's pre-arm checks wait for the EKF) and set GUIDED."""
        deadline = time.monotonic() + timeout_s
        while True:
            self.heartbeat()
            if self.command(mavutil.mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == 0:
                break
            if time.monotonic() > deadline:
                raise FirmwareError(f"arming refused for {timeout_s} s: {self.texts[-5:]}")
            self.recv(["STATUSTEXT"], timeout=1.0)          # paced by the firmware's messages
        while self.command(mavutil.mavlink.MAV_CMD_DO_SET_MODE, 1, GUIDED) != 0:
            if time.monotonic() > deadline:
                raise FirmwareError(f"GUIDED refused: {self.texts[-5:]}")
            self.recv(["STATUSTEXT"], timeout=1.0)

    def ekf_origin(self, timeout_s: float = 10.0):
        """(lat, lon, alt) of the autopilot's EKF origin (GPS_GLOBAL_ORIGIN, asked for)."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            self.m.mav.command_long_send(self.sys, self.comp, mavutil.mavlink.MAV_CMD_REQUEST_MESSAGE, 0,
                                         49, 0, 0, 0, 0, 0, 0)
            end = time.monotonic() + 1.0
            while time.monotonic() < end:
                msg = self.recv(["GPS_GLOBAL_ORIGIN"], timeout=0.5)
                if msg is not None and msg.get_type() == "GPS_GLOBAL_ORIGIN":
                    return msg.latitude / 1e7, msg.longitude / 1e7, msg.altitude / 1000.0
        raise FirmwareError("no GPS_GLOBAL_ORIGIN from the autopilot")

    def upload_fence(self, items, timeout_s: float = 20.0) -> None:
        """Upload a fence (MAV_MISSION_TYPE_FENCE); see :meth:`upload`."""
        self.upload(items, mavutil.mavlink.MAV_MISSION_TYPE_FENCE, timeout_s)

    def upload_mission(self, waypoints, timeout_s: float = 20.0) -> None:
        """Upload a mission of NAV_WAYPOINTs at (lat, lon), with item 0 the home placeholder (as
        Mission Planner and QGroundControl send it)."""
        items = [(16, 0.0, lat, lon) for lat, lon in [waypoints[0]] + list(waypoints)]
        self.upload(items, mavutil.mavlink.MAV_MISSION_TYPE_MISSION, timeout_s)

    def upload(self, items, kind: int, timeout_s: float = 20.0) -> None:
        """Upload with the mission protocol, as a ground station does: MISSION_COUNT, then each
        item the autopilot asks for, until its ACK. ``items``: (command, param1, lat, lon) per
        MISSION_ITEM_INT."""
        FENCE = kind
        frame = mavutil.mavlink.MAV_FRAME_GLOBAL if kind == mavutil.mavlink.MAV_MISSION_TYPE_FENCE \
            else mavutil.mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT
        self.m.mav.mission_count_send(self.sys, self.comp, len(items), FENCE)
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            msg = self.recv(["MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"], timeout=1.0)
            if msg is None:
                continue
            if msg.get_type() == "MISSION_ACK" and getattr(msg, "mission_type", 0) == FENCE:
                if msg.type != mavutil.mavlink.MAV_MISSION_ACCEPTED:
                    raise FirmwareError(f"upload refused: MISSION_ACK {msg.type}")
                return
            if msg.get_type() in ("MISSION_REQUEST_INT", "MISSION_REQUEST") and getattr(msg, "mission_type", 0) == FENCE:
                cmd, p1, lat, lon = items[msg.seq]
                self.m.mav.mission_item_int_send(self.sys, self.comp, msg.seq, frame,
                                                 cmd, 0, 1, p1, 0, 0, 0, int(round(lat * 1e7)),
                                                 int(round(lon * 1e7)), 0.0, FENCE)
        raise FirmwareError("upload: no MISSION_ACK")

    def set_mode(self, mode: int) -> int | None:
        return self.command(mavutil.mavlink.MAV_CMD_DO_SET_MODE, 1, mode)

    def local_position(self, timeout: float = 2.0):
        """The next LOCAL_POSITION_NED: (t_vehicle_s, north, east, vn, ve), or None."""
        msg = self.recv(["LOCAL_POSITION_NED"], timeout=timeout)
        if msg is None or msg.get_type() != "LOCAL_POSITION_NED":
            return None
        return msg.time_boot_ms / 1000.0, msg.x, msg.y, msg.vx, msg.vy


def wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi
