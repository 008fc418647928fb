"""Zenoh with mutual TLS and access control (configs/zenoh/secure.json5): certificates are made
in the test; only a peer with a certificate from the fleet CA and the CN "operator" can set a
goal. A monitor may watch but its goal is dropped; a peer without a client certificate, or with
one from another CA, gets no session with the rover at all."""

import datetime
import ipaddress
import json
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from rovernav.demo import _wait_port, free_port, write_service_config

ROOT = Path(__file__).resolve().parents[1]
x509 = pytest.importorskip("cryptography.x509")


def _key():
    from cryptography.hazmat.primitives.asymmetric import ec
    return ec.generate_private_key(ec.SECP256R1())


def _pem_key(k) -> bytes:
    from cryptography.hazmat.primitives import serialization
    return k.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                           serialization.NoEncryption())


def _cert(cn, key, issuer=None, issuer_key=None, ca=False):
    from cryptography.hazmat.primitives import hashes
    from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID
    name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, cn)])
    now = datetime.datetime.now(datetime.timezone.utc)
    b = (x509.CertificateBuilder().subject_name(name).issuer_name(issuer.subject if issuer else name)
         .public_key(key.public_key()).serial_number(x509.random_serial_number())
         .not_valid_before(now - datetime.timedelta(minutes=5)).not_valid_after(now + datetime.timedelta(days=1))
         .add_extension(x509.BasicConstraints(ca=ca, path_length=None), critical=True))
    if ca:
        b = b.add_extension(x509.KeyUsage(True, False, False, False, False, True, True, False, False), critical=True)
    else:
        b = (b.add_extension(x509.SubjectAlternativeName([x509.DNSName("localhost"),
                                                          x509.IPAddress(ipaddress.ip_address("127.0.0.1"))]), False)
             .add_extension(x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH,
                                                   ExtendedKeyUsageOID.CLIENT_AUTH]), False))
    from cryptography.hazmat.primitives import serialization
    c = b.sign(issuer_key or key, hashes.SHA256())
    return c, c.public_bytes(serialization.Encoding.PEM)


def make_pki(d: Path) -> dict:
    """A fleet CA with leaf certificates (rover, operator, monitor) and a rogue CA's 'operator'."""
    out = {}
    ca_key = _key()
    ca, ca_pem = _cert("rovernav fleet CA", ca_key, ca=True)
    (d / "ca.pem").write_bytes(ca_pem)
    rogue_key = _key()
    rogue, _ = _cert("someone else's CA", rogue_key, ca=True)
    for name, cn, iss, iss_key in (("rover", "rover1", ca, ca_key), ("operator", "operator", ca, ca_key),
                                   ("monitor", "monitor", ca, ca_key), ("rogue", "operator", rogue, rogue_key)):
        k = _key()
        _, pem = _cert(cn, k, iss, iss_key)
        (d / f"{name}.pem").write_bytes(pem)
        (d / f"{name}.key").write_bytes(_pem_key(k))
        (d / f"{name}.key").chmod(0o600)
        out[name] = (d / f"{name}.pem", d / f"{name}.key")
    out["ca"] = d / "ca.pem"
    return out


def client_config(port: int, ca: Path, cert: tuple | None):
    import zenoh
    tls = {"root_ca_certificate": str(ca), "verify_name_on_connect": True}
    if cert:
        tls.update(connect_certificate=str(cert[0]), connect_private_key=str(cert[1]), enable_mtls=True)
    conf = {"mode": "peer", "connect": {"endpoints": [f"tls/127.0.0.1:{port}"]}, "listen": {"endpoints": []},
            "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
            "transport": {"link": {"tls": tls}}}
    return zenoh.Config.from_json5(json.dumps(conf))


def status_via(session):
    replies = list(session.get("rovernav/rover1/status", timeout=2.0))
    ok = [r.ok for r in replies if r.ok is not None]
    return json.loads(ok[0].payload.to_string()) if ok else None


def test_only_an_operator_certificate_can_send_a_goal(tmp_path):
    import zenoh
    pki = make_pki(tmp_path)
    port = free_port()
    text = (ROOT / "configs" / "zenoh" / "secure.json5").read_text()
    text = text.replace("tls/127.0.0.1:7448", f"tls/127.0.0.1:{port}")
    for n in ("ca.pem", "rover.key", "rover.pem"):
        text = text.replace(f"/etc/rovernav/tls/{n}", str(tmp_path / n))
    (tmp_path / "zenoh.json5").write_text(text)
    mport = free_port(socket.SOCK_DGRAM)
    cfg = write_service_config(tmp_path / "svc.toml", f"udpin:127.0.0.1:{mport}", free_port(),
                               zenoh={"config_file": str(tmp_path / "zenoh.json5")})
    svc = subprocess.Popen([sys.executable, "-m", "rovernav", "run", "--config", str(cfg)],
                           stdout=open(tmp_path / "svc.log", "w"), stderr=subprocess.STDOUT)
    sessions = []
    try:
        _wait_port(port, svc)

        def attempt(cert, x):
            s = zenoh.open(client_config(port, pki["ca"], cert))
            sessions.append(s)
            time.sleep(1.0)                      # let the declarations meet (or be refused)
            s.put("rovernav/rover1/goal", json.dumps({"x": x, "y": 23.0}))
            time.sleep(1.2)                      # more than the goal rate limit
            return status_via(s)

        # a monitor: may watch (its status query is answered), its goal is dropped by the ACL
        st = attempt(pki["monitor"], 26.0)      # the same valid goal each time
        assert st is not None and st["goal"] is None and st["counters"].get("goals", 0) == 0, st
        assert not any(k.startswith("goal") for k in st["dropped"]), st["dropped"]     # it never arrived
        # no client certificate, or one from another CA: no session with the rover at all
        assert attempt(None, 26.0) is None
        assert attempt(pki["rogue"], 26.0) is None
        # the operator's goal arrives (waiting for a pose: there is no vehicle in this test)
        st = attempt(pki["operator"], 26.0)
        assert st is not None and st["goal"] == [26.0, 23.0] and st["counters"]["goals"] == 1, st
        assert svc.poll() is None
    finally:
        for s in sessions:
            s.close()
        svc.terminate()
        svc.wait(10)
    log = (tmp_path / "svc.log").read_text()
    assert svc.returncode == 0, log[-2000:]
