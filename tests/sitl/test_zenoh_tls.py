"""Zenoh secured with mutual TLS and access control (docs/zenoh/*.json5), on 127.0.0.1.

Throw-away certificates are made with the ``openssl`` command line at test time: a CA,
the companion's (CN companion) and a ground station's (CN ground), and a self-signed
one that claims to be a ground station.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import time
from pathlib import Path

import pytest

from companion import telemetry as tm
from mavwire import zenoh_session as zs
from mavwire.errors import TelemetryError
from tests.sitl.test_zenoh_flight import MISSION, ROOT, free_port, procs, step_sample

__all__ = ["procs"]

pytestmark = [pytest.mark.sitl,
              pytest.mark.skipif(shutil.which("openssl") is None, reason="needs the openssl command")]


def _openssl(*args: str, cwd: Path) -> None:
    subprocess.run(["openssl", *args], cwd=cwd, check=True, capture_output=True, timeout=60)


def make_certs(d: Path) -> Path:
    """The README's certificate recipe, in ``d``: ca, companion, ground (CA-signed) and rogue (self-signed)."""
    d.mkdir(parents=True)
    _openssl("req", "-x509", "-newkey", "rsa:2048", "-nodes", "-keyout", "ca.key", "-out", "ca.pem", "-days", "2",
             "-subj", "/CN=uav-ca", cwd=d)
    for name in ("companion", "ground"):
        (d / f"{name}.ext").write_text("subjectAltName=DNS:localhost,IP:127.0.0.1\n")
        _openssl("req", "-newkey", "rsa:2048", "-nodes", "-keyout", f"{name}.key", "-out", f"{name}.csr",
                 "-subj", f"/CN={name}", cwd=d)
        _openssl("x509", "-req", "-in", f"{name}.csr", "-CA", "ca.pem", "-CAkey", "ca.key", "-CAcreateserial",
                 "-out", f"{name}.pem", "-days", "2", "-extfile", f"{name}.ext", cwd=d)
    _openssl("req", "-x509", "-newkey", "rsa:2048", "-nodes", "-keyout", "rogue.key", "-out", "rogue.pem",
             "-days", "2", "-subj", "/CN=ground", "-addext", "subjectAltName=DNS:localhost,IP:127.0.0.1", cwd=d)
    return d


def config_file(name: str, certs: Path, tmp: Path, **replace: str) -> str:
    """docs/zenoh/<name>.json5 with its certificate paths pointing into ``certs``."""
    text = (ROOT / "docs" / "zenoh" / f"{name}.json5").read_text().replace('"certs/', f'"{certs}/')
    for old, new in replace.items():
        text = text.replace(old, new)
    out = tmp / f"{name}-{len(replace)}.json5"
    out.write_text(text)
    return str(out)


def _flight_samples(n: int):
    from companion.control import flight
    from companion.control.common import Reference

    gains = flight.FlightGains.default("itsmc3")
    ref = flight.FlightReference(Reference(1.0), Reference(0.0))
    for k in range(n):
        meas = flight.VehicleState(min(1.0, k / 100.0), 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
        cmd, _ = flight.step(gains, flight.VehicleModel(), flight.initial_state(gains), meas, ref, 0.004)
        yield step_sample(k, 1000 + 4 * k, 0.004 * k, "mission", meas, ref, cmd, 0.004, 150.0)


def test_only_certified_sessions_subscribe_and_only_the_companion_publishes(procs, tmp_path):
    certs = make_certs(tmp_path / "certs")
    companion_conf = config_file("companion", certs, tmp_path)
    ground_conf = config_file("ground", certs, tmp_path)
    rogue_conf = config_file("ground", certs, tmp_path, **{"/ground.pem": "/rogue.pem", "/ground.key": "/rogue.key"})
    ep = f"tls/127.0.0.1:{free_port()}"
    tel = tm.ZenohTelemetry(1, listen=[ep], config_file=companion_conf)
    at_companion: list[str] = []
    local = tel._session.declare_subscriber("uav/**", lambda s: at_companion.append(s.payload.to_bytes().decode()))
    out = tmp_path / "analysis.json"
    ana = procs(MISSION + ["analyze", "--until-mission-end", "--out", str(out), "--timeout", "90",
                           "--zenoh-config", ground_conf, "--zenoh-connect", ep], "analyze")
    ana.wait_line(r"^analyzing uav/1", 30)
    deadline = time.monotonic() + 30
    while not any("/analyze/" in k for k in tel.monitors(0.5)):
        assert time.monotonic() < deadline, "the certified subscriber never appeared"

    # Without a certificate, or with one the CA did not sign, no session reaches the companion.
    for conf in (zs.session_config([ep]), zs.session_config([ep], config_file=rogue_conf)):
        with pytest.raises(TelemetryError, match="cannot open zenoh session"):
            zs.open_session(conf)
    anonymous = zs.open_session(zs.session_config([ep], ["tcp/127.0.0.1:0"]))  # a peer opens, but links nowhere
    heard_by_anonymous: list[bytes] = []
    anonymous_sub = anonymous.declare_subscriber("uav/1/companion/step",
                                                 lambda s: heard_by_anonymous.append(s.payload.to_bytes()))
    anonymous.put("uav/1/companion/event", json.dumps({"seq": 50, "t_boot_ms": 1, "kind": "mission_end",
                                                       "detail": "forged"}))

    # A ground station's certificate lets a session subscribe, not publish: the forged end is denied.
    forger = zs.open_session(zs.session_config([ep], config_file=ground_conf))
    heard_by_forger: list[bytes] = []
    forger_sub = forger.declare_subscriber("uav/1/companion/step", lambda s: heard_by_forger.append(s.payload.to_bytes()))

    n = 400
    tel.event("mission_start", 1000, scenario="tls", controller="itsmc3", warmup_s=0.4, duration_s=0.8,
              control_rate_hz=250.0)
    for k, sample in enumerate(_flight_samples(n)):
        tel.step(sample)
        if k == 100:
            forger.put("uav/1/companion/event", json.dumps({"seq": 9, "t_boot_ms": 1400, "kind": "mission_end",
                                                             "detail": "forged", "last_step_seq": 100}))
            forger.put("uav/1/companion/step", json.dumps(dict(sample, seq=10_000)))
        time.sleep(0.002)
    tel.event("mission_end", 1000 + 4 * n, last_step_seq=n - 1)
    assert ana.finish(60) == 0
    doc = json.loads(out.read_text())
    assert doc["reason"] == "mission_end" and doc["samples"] == {"step": n, "event": 2, "truth": 0}
    (run,) = doc["runs"]
    assert run["scenario"] == "tls" and run["window"]["complete"] and run["metrics_estimate"] is not None
    assert all(v == 0 for v in doc["refused"].values())  # nothing forged even arrived
    assert heard_by_forger  # its certificate lets it subscribe
    assert not heard_by_anonymous  # without a certificate: nothing to hear...
    # ...and nothing it or the certified forger published reached the companion (or anyone through it).
    assert at_companion and not any("forged" in p or '"seq": 10000,' in p for p in at_companion)
    for handle in (forger_sub, anonymous_sub, local):
        handle.undeclare()
    forger.close()
    anonymous.close()
    tel.close()
