"""Secure mode's files and rules without a network: what `secure init` writes, what a role refuses."""

from __future__ import annotations

import datetime as dt
import json
import shutil
import stat
from pathlib import Path

import pytest
from cryptography import x509
from cryptography.hazmat.primitives import serialization

from protocol import BadInput, Keys, zenoh_config
from protocol.secure import (
    SecureProfile,
    _cert,
    _key_pem,
    _new_key,
    access_control,
    init_secure_dir,
    role_permissions,
)
from zenform.cli import main


@pytest.fixture(scope="module")
def secure_dir(tmp_path_factory) -> Path:
    return init_secure_dir(tmp_path_factory.mktemp("sec") / "d", robots=6, swarm="s1",
                           hosts=["127.0.0.1", "localhost", "10.0.0.7", "router-b.lan"])


def _copy(secure_dir: Path, tmp_path: Path) -> Path:
    d = tmp_path / "copy"
    shutil.copytree(secure_dir, d)
    return d


def test_layout_and_private_files(secure_dir):
    names = {p.name for p in secure_dir.iterdir()}
    identities = ["router", "world", "recorder", "operator", "relay", "supervisor", *(f"robot-{i}" for i in range(6))]
    for ident in identities:
        assert {f"{ident}.crt", f"{ident}.key", f"{ident}.password"} <= names
    assert {"ca.crt", "ca.key", "usrpwd.txt", "acl.json5", "profile.json"} <= names
    for p in secure_dir.iterdir():
        mode = stat.S_IMODE(p.stat().st_mode)
        if p.suffix in (".key", ".password") or p.name == "usrpwd.txt":
            assert mode == 0o600, p.name
        else:
            assert mode & 0o077 in (0o044, 0), p.name
    dictionary = dict(line.split(":", 1) for line in (secure_dir / "usrpwd.txt").read_text().splitlines())
    assert sorted(dictionary) == sorted(identities)
    assert dictionary["robot-3"] == (secure_dir / "robot-3.password").read_text().strip()
    assert json.loads((secure_dir / "profile.json").read_text())["swarm"] == "s1"


def test_router_certificate_names_every_host(secure_dir):
    cert = x509.load_pem_x509_certificate((secure_dir / "router.crt").read_bytes())
    san = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    assert {str(ip) for ip in san.get_values_for_type(x509.IPAddress)} == {"127.0.0.1", "10.0.0.7"}
    assert set(san.get_values_for_type(x509.DNSName)) == {"localhost", "router-b.lan"}
    robot = x509.load_pem_x509_certificate((secure_dir / "robot-4.crt").read_bytes())
    assert robot.subject.rfc4514_string() == "CN=robot-4,O=zenform"


def test_init_refuses_an_existing_directory_unless_forced(secure_dir, tmp_path):
    d = _copy(secure_dir, tmp_path)
    with pytest.raises(BadInput, match="exists and is not empty.*--force"):
        init_secure_dir(d, robots=2, swarm="s1")
    old = (d / "ca.crt").read_bytes()
    (d / "notes.txt").write_text("mine")
    init_secure_dir(d, robots=2, swarm="s1", force=True)
    assert (d / "ca.crt").read_bytes() != old
    assert not (d / "robot-5.crt").exists()  # the old slots do not linger with the old CA
    assert (d / "notes.txt").read_text() == "mine"
    for bad in ({"robots": 0}, {"robots": 2, "hosts": []}, {"robots": 2, "hosts": ["a b"]}):
        with pytest.raises(BadInput):
            init_secure_dir(tmp_path / "new", **{"swarm": "s1", **bad})


def test_every_identity_loads(secure_dir):
    for ident in ["router", "world", "recorder", "operator", "relay", "robot-0", "robot-5"]:
        assert SecureProfile.load(secure_dir, ident, "s1").identity == ident


@pytest.mark.parametrize("breakage, identity, message", [
    (lambda d: (d / "robot-1.key").unlink(), "robot-1", r"robot-1\.key: missing"),
    (lambda d: shutil.copy(d / "robot-2.crt", d / "robot-1.crt"), "robot-1",
     "certificate is for robot-2, not robot-1"),
    (lambda d: shutil.copy(d / "robot-2.key", d / "robot-1.key"), "robot-1", r"robot-1\.key: does not belong"),
    (lambda d: (d / "world.crt").write_text("-----BEGIN CERTIFICATE-----\ngarbage\n"), "world",
     r"world\.crt: not a PEM certificate"),
    (lambda d: (d / "world.key").write_bytes(b"\x00\x01"), "world", r"world\.key: not a PEM private key"),
    (lambda d: (d / "ca.crt").write_text(""), "recorder", r"ca\.crt: not a PEM certificate"),
    (lambda d: (d / "acl.json5").write_text("{rules: nope"), "router", r"acl\.json5"),
    (lambda d: (d / "profile.json").write_text("[]"), "world", "not a zenform secure profile"),
    (lambda d: (d / "operator.password").write_text("\n"), "operator", r"operator\.password: empty"),
])
def test_a_broken_directory_is_refused_in_one_line(secure_dir, tmp_path, breakage, identity, message):
    d = _copy(secure_dir, tmp_path)
    breakage(d)
    with pytest.raises(BadInput, match=message):
        prof = SecureProfile.load(d, identity, "s1")
        zenoh_config(mode="router" if identity == "router" else "client", secure=prof)


def test_a_foreign_or_expired_certificate_is_refused(secure_dir, tmp_path):
    d = _copy(secure_dir, tmp_path)
    other = init_secure_dir(tmp_path / "other", robots=2, swarm="s1")
    for suffix in (".crt", ".key"):
        shutil.copy(other / f"robot-1{suffix}", d / f"robot-1{suffix}")
    with pytest.raises(BadInput, match=r"robot-1\.crt: not issued by .*ca\.crt"):
        SecureProfile.load(d, "robot-1", "s1")
    ca_cert = x509.load_pem_x509_certificate((d / "ca.crt").read_bytes())
    ca_key = serialization.load_pem_private_key((d / "ca.key").read_bytes(), None)
    key = _new_key()
    long_ago = dt.datetime.now(dt.timezone.utc) - dt.timedelta(days=400)
    cert = _cert("robot-2", key, ca_cert, ca_key, ca=False, now=long_ago, days=30)
    (d / "robot-2.crt").write_bytes(cert.public_bytes(serialization.Encoding.PEM))
    (d / "robot-2.key").write_bytes(_key_pem(key))
    with pytest.raises(BadInput, match=r"robot-2\.crt: not valid now"):
        SecureProfile.load(d, "robot-2", "s1")


def test_wrong_swarm_slot_or_directory(secure_dir, tmp_path):
    with pytest.raises(BadInput, match="made for swarm 's1', not 'other'"):
        SecureProfile.load(secure_dir, "world", "other")
    with pytest.raises(BadInput, match="robot slots 0-5, not robot-6"):
        SecureProfile.load(secure_dir, "robot-6", "s1")
    with pytest.raises(BadInput, match="no such directory"):
        SecureProfile.load(tmp_path / "nowhere", "world", "s1")


def test_secure_mode_takes_tls_endpoints_only(secure_dir):
    prof = SecureProfile.load(secure_dir, "robot-1", "s1")
    with pytest.raises(BadInput, match="TLS only; use tls/127.0.0.1:7447"):
        zenoh_config(connect=["tcp/127.0.0.1:7447"], secure=prof)
    cfg = zenoh_config(connect=["tls/127.0.0.1:7447"], secure=prof)
    tls = json.loads(cfg.get_json("transport/link/tls"))
    assert tls["enable_mtls"] and tls["connect_certificate"].endswith("robot-1.crt")
    assert json.loads(cfg.get_json("transport/auth/usrpwd/user")) == "robot-1"
    router = zenoh_config(mode="router", listen=["tls/127.0.0.1:7447"],
                          secure=SecureProfile.load(secure_dir, "router", "s1"))
    assert json.loads(router.get_json("access_control/enabled")) is True  # Zenoh accepted the rules


def test_the_acl_gives_each_robot_only_its_own_keys():
    keys = Keys("s1")
    acl = access_control(keys, 6)
    assert acl["default_permission"] == "deny" and all(r["permission"] == "allow" for r in acl["rules"])
    robot3 = role_permissions(keys, "robot-3")
    assert robot3["ingress"] == {
        "put": [keys.cmd(3), keys.events, keys.fault_acks, keys.robot_report(3), keys.babble_report(3)],
        "declare_subscriber": [keys.sense(3), keys.goal(3), keys.fault_announcements],
        "declare_queryable": [keys.robot_report(3)], "reply": [keys.robot_report(3)],
        "query": [keys.goal(3)], "liveliness_token": [keys.alive_robot(3), keys.alive_host_robot("*", 3)]}
    # Besides its own keys, it hears only the world's process-fault announcements (to honour a kill),
    # and acknowledges the kill it carries out on itself.
    assert robot3["egress"] == {"put": [keys.sense(3), keys.goal(3), keys.fault_announcements],
                                "query": [keys.robot_report(3)], "reply": [keys.goal(3)]}
    declarations = {"declare_subscriber", "declare_queryable", "liveliness_token"}
    for rule in acl["rules"]:
        owner = rule["id"].split()[0]
        if not owner.startswith("robot-") or (rule["flows"] == ["egress"] and set(rule["messages"]) <= declarations):
            continue  # egress declarations (who subscribes) are all a robot hears beyond its own keys
        i = int(owner.split("-")[1])
        own = {keys.cmd(i), keys.sense(i), keys.goal(i), keys.alive_robot(i), keys.alive_host_robot("*", i), keys.events,
               keys.fault_announcements, keys.fault_acks, keys.robot_report(i), keys.babble_report(i)}
        assert set(rule["key_exprs"]) <= own, rule
    recorder = role_permissions(keys, "recorder")
    # its one put is its own events (recorder_failed reaches the world); it never queries
    assert recorder["ingress"]["put"] == [keys.events] and "query" not in recorder["ingress"]
    assert "delete" not in recorder["ingress"] and "reply" not in recorder["ingress"]
    subjects = {s["id"]: s for s in acl["subjects"]}
    assert subjects["robot-5"] == {"id": "robot-5", "cert_common_names": ["robot-5"], "usernames": ["robot-5"]}
    assert subjects["router"] == {"id": "router", "cert_common_names": ["router"]}  # a dialled router has no user


def test_cli_bad_secure_input_is_one_line_exit_2(secure_dir, tmp_path, capsys):
    assert main(["robot", "--id", "1", "--secure", str(tmp_path / "nowhere")]) == 2
    assert main(["robot", "--id", "1", "--swarm", "s1", "--secure", str(secure_dir),
                 "--connect", "tcp/127.0.0.1:7447"]) == 2
    assert main(["world", "scenarios/uniform_circle.toml", "--secure", str(secure_dir)]) == 2  # swarm default
    assert main(["secure", "init", str(secure_dir), "--robots", "3"]) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 4 and all(line.startswith("zenform: error: ") for line in lines), lines
    assert "made for swarm 's1', not 'default'" in lines[2]
    assert main(["secure", "init", str(tmp_path / "fresh"), "--robots", "2", "--swarm", "s9"]) == 0
    assert "robot-0..robot-1" in capsys.readouterr().out
