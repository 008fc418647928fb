"""MAVLink 2 signing: key files compatible with MAVProxy's ``signing setup``, the SITL stub and the
service signing both sides, and unsigned or wrongly signed traffic rejected and counted."""

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest
from pymavlink import mavutil

from rovernav.demo import _stop, _wait_port, free_port, write_service_config
from rovernav.service.config import ConfigError, load_config
from rovernav.signing import SigningKeyError, load_key, passphrase_to_key, timestamp_now

ROOT = Path(__file__).resolve().parents[1]
SCN = ROOT / "configs" / "scenarios" / "head_on.toml"


def key_file(path: Path, text: str | bytes, mode: int = 0o600) -> Path:
    path.write_bytes(text if isinstance(text, bytes) else text.encode())
    path.chmod(mode)
    return path


def test_key_formats_and_mavproxy_compatibility(tmp_path):
    from MAVProxy.modules.mavproxy_signing import SigningModule
    k = load_key(key_file(tmp_path / "p", "correct-horse\n"))
    assert k == passphrase_to_key("correct-horse") == SigningModule.passphrase_to_key(None, "correct-horse")
    assert load_key(key_file(tmp_path / "h", k.hex()), "hex") == k
    assert load_key(key_file(tmp_path / "r", k), "raw") == k
    with pytest.raises(SigningKeyError, match="readable by others"):
        load_key(key_file(tmp_path / "w", "pass", 0o644))
    with pytest.raises(SigningKeyError, match="64 hex digits"):
        load_key(key_file(tmp_path / "h2", "abcd"), "hex")
    with pytest.raises(SigningKeyError, match="exactly 32 bytes"):
        load_key(key_file(tmp_path / "r2", b"short"), "raw")
    with pytest.raises(SigningKeyError, match="one word"):
        load_key(key_file(tmp_path / "p2", "two words"))


def test_config_refuses_a_bad_key_file(tmp_path):
    cfg = write_service_config(tmp_path / "a.toml", "tcp:127.0.0.1:5760", 7447,
                               vehicle={"signing_key_file": str(key_file(tmp_path / "k", "pass", 0o644))})
    with pytest.raises(ConfigError, match="vehicle.signing_key_file.*readable by others"):
        load_config(cfg)
    cfg = write_service_config(tmp_path / "b.toml", "tcp:127.0.0.1:5760", 7447,
                               vehicle={"signing_key_file": str(tmp_path / "missing")})
    with pytest.raises(ConfigError, match="vehicle.signing_key_file.*no such key file"):
        load_config(cfg)


def _status(session, name="rover1"):
    replies = list(session.get(f"rovernav/{name}/status", timeout=3.0))
    return json.loads(replies[0].ok.payload.to_string()) if replies and replies[0].ok else None


def _service(tmp_path, tag, mport, zport, key: Path | None):
    veh = {"signing_key_file": str(key)} if key else {}
    cfg = write_service_config(tmp_path / f"{tag}.toml", f"tcp:127.0.0.1:{mport}", zport, vehicle=veh)
    return subprocess.Popen([sys.executable, "-m", "rovernav", "run", "--config", str(cfg), "--goal", "26,23"],
                            stdout=open(tmp_path / f"{tag}.log", "w"), stderr=subprocess.STDOUT)


def test_signed_sitl_and_service_drive_unsigned_and_wrong_keys_are_rejected(tmp_path):
    import zenoh

    from rovernav.service.config import ZenohConfig
    from rovernav.service.zenoh_link import make_config
    good = key_file(tmp_path / "good.key", "rover-secret")
    wrong = key_file(tmp_path / "wrong.key", "not-the-secret")
    log = tmp_path / "truth.jsonl"
    sitl = subprocess.Popen([sys.executable, "-m", "sitl", "--scenario", str(SCN), "--mavlink", "tcp:127.0.0.1:0",
                             "--speedup", "2", "--signing-key", str(good), "--log", str(log), "--truth-hz", "5"],
                            stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    procs, session = [sitl], None
    try:
        mport = int(sitl.stdout.readline().strip().rsplit(":", 1)[1])
        # 1. an unsigned client hears the (signed) vehicle but cannot command it
        m = mavutil.mavlink_connection(f"tcp:127.0.0.1:{mport}", source_system=255)
        hb = m.recv_match(type="HEARTBEAT", blocking=True, timeout=5)
        assert hb is not None and hb.get_header().incompat_flags & mavutil.mavlink.MAVLINK_IFLAG_SIGNED, \
            "the vehicle signs what it sends"
        m.mav.command_long_send(1, 1, mavutil.mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
        assert m.recv_match(type="COMMAND_ACK", blocking=True, timeout=1.5) is None
        m.close()
        # 2. the service with the wrong key: every message rejected, the vehicle never seen
        z1 = free_port()
        svc = _service(tmp_path, "wrong", mport, z1, wrong)
        procs.append(svc)
        _wait_port(z1, svc)
        session = zenoh.open(make_config(ZenohConfig(connect=[f"tcp/127.0.0.1:{z1}"])))
        time.sleep(3.0)
        st = _status(session)
        session.close()
        session = None
        _stop(svc)
        assert st["state"] == "waiting_vehicle" and not st["vehicle"]["connected"], st
        assert st["mavlink"]["signature_rejected"] > 20, st["mavlink"]
        # 3. the service with the right key drives the rover
        z2 = free_port()
        svc = _service(tmp_path, "good", mport, z2, good)
        procs.append(svc)
        _wait_port(z2, svc)
        session = zenoh.open(make_config(ZenohConfig(connect=[f"tcp/127.0.0.1:{z2}"])))
        t0, st = time.monotonic(), None
        while time.monotonic() - t0 < 30:
            st = _status(session)
            if st and st["state"] == "driving" and st["signing"].get("good", 0) > 50:
                break
            time.sleep(0.5)
        time.sleep(2.0)
        assert st and st["state"] == "driving" and st["vehicle"]["armed"], st
        assert st["signing"]["good"] > 50 and st["mavlink"]["signature_rejected"] == 0, (st["signing"], st["mavlink"])
    finally:
        if session is not None:
            session.close()
        for p in reversed(procs):
            _stop(p)
    rows = [json.loads(x) for x in log.read_text().splitlines()]
    # the unsigned arm command and the wrong-keyed service's heartbeats
    assert rows[-1]["mavlink"]["signed"] and rows[-1]["mavlink"]["signature_rejected"] >= 3
    assert rows[-1]["x"] > 4.0, "the signed service moved the rover"
    # nothing was armed before the right key came: the first armed record follows the good service
    assert not any(r["armed"] for r in rows[:3])


def test_mavproxy_signing_setup_turns_signing_on_in_the_stub(tmp_path, monkeypatch):
    """MAVProxy's own ``signing setup PASSPHRASE`` (SETUP_SIGNING) switches the stub to signed
    MAVLink, as it does ArduPilot: a client keyed with the same passphrase is answered, an
    unsigned one is not."""
    mavproxy = Path(sys.executable).with_name("mavproxy.py")
    sitl = subprocess.Popen([sys.executable, "-m", "sitl", "--scenario", str(SCN), "--mavlink", "tcp:127.0.0.1:0"],
                            stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    mp = None
    try:
        port = int(sitl.stdout.readline().strip().rsplit(":", 1)[1])
        mp = subprocess.Popen([sys.executable, str(mavproxy), f"--master=tcp:127.0.0.1:{port}", "--daemon",
                               "--non-interactive", "--default-modules=signing", f"--state-basedir={tmp_path}",
                               "--cmd=signing setup s3cret"], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        monkeypatch.setenv("MAVLINK20", "1")   # else pymavlink's switch to MAVLink 2 drops the signing set-up
        keyed = mavutil.mavlink_connection(f"tcp:127.0.0.1:{port}", source_system=254, dialect="ardupilotmega")
        keyed.setup_signing(passphrase_to_key("s3cret"), sign_outgoing=True, initial_timestamp=timestamp_now(time.time()))
        t0 = time.monotonic()
        signed = None
        while time.monotonic() - t0 < 20 and signed is None:
            hb = keyed.recv_match(type="HEARTBEAT", blocking=True, timeout=1)
            if hb is not None and hb.get_signed():
                signed = hb
        assert signed is not None, "MAVProxy's signing setup did not reach the stub"
        keyed.mav.command_long_send(1, 1, mavutil.mavlink.MAV_CMD_REQUEST_MESSAGE, 0, 148, 0, 0, 0, 0, 0, 0)
        ack = keyed.recv_match(type="COMMAND_ACK", blocking=True, timeout=3)
        assert ack is not None and ack.result == 0
        plain = mavutil.mavlink_connection(f"tcp:127.0.0.1:{port}", source_system=253)
        assert plain.recv_match(type="HEARTBEAT", blocking=True, timeout=5) is not None
        plain.mav.command_long_send(1, 1, mavutil.mavlink.MAV_CMD_REQUEST_MESSAGE, 0, 148, 0, 0, 0, 0, 0, 0)
        late = plain.recv_match(type="COMMAND_ACK", blocking=True, timeout=1.5)
        assert late is None or late.get_srcSystem() != 1 or late.target_system != 253
        keyed.close()
        plain.close()
    finally:
        for p in (mp, sitl):
            if p is not None:
                _stop(p)
    assert "terrain" not in (mp.stdout.read() if mp else "").lower()


@pytest.fixture(autouse=True)
def _no_home_mavproxy(monkeypatch, tmp_path):
    monkeypatch.setenv("HOME", str(tmp_path))       # MAVProxy reads ~/.mavproxy/signing.keys
    yield
    assert os.environ["HOME"] == str(tmp_path)
