"""Secure mode: a CA, one certificate and password per role, and the router's access control.

`init_secure_dir` writes a DIR once (`zenform secure init`); `SecureProfile.load` reads the
files one identity needs and checks them (present, parseable, issued by DIR's CA, in date,
naming that identity) so a wrong file is one line, not a TLS failure deep inside Zenoh.
`access_control` is the router's rule set: each identity may put, subscribe, query and
declare exactly what its role does on the bus (see the README, "Secure mode").

Identities are certificate common names and usrpwd user names at once: `router`, `world`,
`recorder`, `operator`, `relay`, `supervisor`, `robot-<i>`. A policy subject requires both, so a stolen
key without the password (or the reverse) does not connect.
"""

from __future__ import annotations

import datetime as dt
import json
import os
import re
import secrets
from collections.abc import Sequence
from dataclasses import dataclass
from ipaddress import ip_address
from pathlib import Path

from .errors import BadInput
from .keys import Keys

PROFILE_FILE = "profile.json"
DICTIONARY_FILE = "usrpwd.txt"
ACL_FILE = "acl.json5"
FIXED_ROLES = ("router", "world", "recorder", "operator", "relay", "supervisor")
_ROBOT_RE = re.compile(r"^robot-(\d+)$")
_WRITTEN_RE = re.compile(r"^(ca|router|world|recorder|operator|relay|supervisor|robot-\d+)\.(crt|key|password)$")
VALID_DAYS = 825


def robot_identity(robot_id: int) -> str:
    """The certificate common name and user name of robot slot `robot_id`."""
    return f"robot-{robot_id}"


# --- writing a DIR ---------------------------------------------------------------------------


def _write(path: Path, data: bytes, private: bool = False) -> None:
    # A private file is created 0600 from the start: never readable by others, not even briefly.
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600 if private else 0o644)
    with os.fdopen(fd, "wb") as f:
        f.write(data)
    os.chmod(path, 0o600 if private else 0o644)


def _san(hosts: Sequence[str]):
    from cryptography import x509

    names: list[x509.GeneralName] = []
    for host in hosts:
        try:
            names.append(x509.IPAddress(ip_address(host)))
        except ValueError:
            names.append(x509.DNSName(host))
    return x509.SubjectAlternativeName(names)


def _new_key():
    from cryptography.hazmat.primitives.asymmetric import ec

    return ec.generate_private_key(ec.SECP256R1())


def _key_pem(key) -> bytes:
    from cryptography.hazmat.primitives import serialization

    return key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                             serialization.NoEncryption())


def _cert(subject_cn: str, key, issuer_cert, issuer_key, *, ca: bool, hosts: Sequence[str] = (),
          now: dt.datetime | None = None, days: int = VALID_DAYS):
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes
    from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

    now = now or dt.datetime.now(dt.timezone.utc)
    name = x509.Name([x509.NameAttribute(NameOID.ORGANIZATION_NAME, "zenform"),
                      x509.NameAttribute(NameOID.COMMON_NAME, subject_cn)])
    builder = (x509.CertificateBuilder()
               .subject_name(name)
               .issuer_name(issuer_cert.subject if issuer_cert is not None else name)
               .public_key(key.public_key())
               .serial_number(x509.random_serial_number())
               .not_valid_before(now - dt.timedelta(hours=1))  # hosts' clocks are never quite equal
               .not_valid_after(now + dt.timedelta(days=days))
               .add_extension(x509.BasicConstraints(ca=ca, path_length=0 if ca else None), critical=True)
               .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()), critical=False))
    if ca:
        builder = builder.add_extension(
            x509.KeyUsage(digital_signature=True, key_cert_sign=True, crl_sign=True, content_commitment=False,
                          key_encipherment=False, data_encipherment=False, key_agreement=False,
                          encipher_only=False, decipher_only=False), critical=True)
    else:
        builder = (builder
                   .add_extension(x509.KeyUsage(digital_signature=True, key_encipherment=False,
                                                content_commitment=False, data_encipherment=False,
                                                key_agreement=False, key_cert_sign=False, crl_sign=False,
                                                encipher_only=False, decipher_only=False), critical=True)
                   .add_extension(x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH,
                                                         ExtendedKeyUsageOID.CLIENT_AUTH]), critical=False)
                   .add_extension(x509.AuthorityKeyIdentifier.from_issuer_public_key(issuer_key.public_key()),
                                  critical=False)
                   # Every identity gets a SAN: rustls wants one, and a router also dials routers.
                   .add_extension(_san(list(hosts) or [subject_cn]), critical=False))
    return builder.sign(issuer_key if issuer_key is not None else key, hashes.SHA256())


def make_ca(common_name: str = "zenform CA", days: int = VALID_DAYS):
    """A fresh self-signed CA: (certificate, key)."""
    key = _new_key()
    return _cert(common_name, key, None, None, ca=True, days=days), key


def write_identity(directory: Path, identity: str, ca_cert, ca_key, *, hosts: Sequence[str] = (),
                   days: int = VALID_DAYS, password: str | None = None) -> str:
    """`<identity>.crt`, `<identity>.key` (0600) and `<identity>.password` (0600); returns the password."""
    from cryptography.hazmat.primitives import serialization

    key = _new_key()
    cert = _cert(identity, key, ca_cert, ca_key, ca=False, hosts=hosts, days=days)
    _write(directory / f"{identity}.key", _key_pem(key), private=True)
    _write(directory / f"{identity}.crt", cert.public_bytes(serialization.Encoding.PEM))
    password = password or secrets.token_urlsafe(24)
    _write(directory / f"{identity}.password", (password + "\n").encode(), private=True)
    return password


def init_secure_dir(directory: str | Path, *, robots: int, hosts: Sequence[str] = ("127.0.0.1", "localhost"),
                    swarm: str = "default", force: bool = False) -> Path:
    """Write a complete secure-mode DIR for `robots` robot slots of one swarm."""
    from cryptography.hazmat.primitives import serialization

    d = Path(directory)
    keys = Keys(swarm)
    if robots < 1:
        raise BadInput(f"--robots {robots}: expected at least 1 robot slot")
    hosts = [h.strip() for h in hosts if h.strip()]
    if not hosts:
        raise BadInput("--hosts: expected at least one host name or address the router is dialled at")
    for h in hosts:
        if not re.match(r"^[A-Za-z0-9_.:-]+$", h):
            raise BadInput(f"--hosts {h!r}: expected a host name or an IP address")
    if d.exists() and not d.is_dir():
        raise BadInput(f"{d}: exists and is not a directory")
    if d.exists() and any(d.iterdir()) and not force:
        raise BadInput(f"{d}: exists and is not empty (use --force to replace its keys and certificates)")
    d.mkdir(parents=True, exist_ok=True)
    os.chmod(d, 0o700)
    if force:  # only what init writes: other files in DIR are the user's
        for old in d.iterdir():
            if old.is_file() and (_WRITTEN_RE.match(old.name) or old.name in (PROFILE_FILE, DICTIONARY_FILE, ACL_FILE)):
                old.unlink()
    ca_cert, ca_key = make_ca(f"zenform CA ({swarm})")
    _write(d / "ca.crt", ca_cert.public_bytes(serialization.Encoding.PEM))
    _write(d / "ca.key", _key_pem(ca_key), private=True)
    identities = [*FIXED_ROLES, *(robot_identity(i) for i in range(robots))]
    passwords = {}
    for ident in identities:
        passwords[ident] = write_identity(d, ident, ca_cert, ca_key, hosts=hosts if ident == "router" else ())
    _write(d / DICTIONARY_FILE, "".join(f"{u}:{p}\n" for u, p in passwords.items()).encode(), private=True)
    _write(d / ACL_FILE, (json.dumps(access_control(keys, robots), indent=2) + "\n").encode())
    _write(d / PROFILE_FILE, (json.dumps({"version": 1, "swarm": swarm, "robots": robots, "hosts": hosts},
                                         indent=2) + "\n").encode())
    return d


# --- the access-control rules ----------------------------------------------------------------

# Declarations the router passes on to a client (who subscribes, who answers queries, who is
# alive). A client needs them: a declared publisher drops at the source what it believes no one
# subscribes to. They carry key names only, never data, and only within the swarm.
_DECLARATIONS = ["declare_subscriber", "declare_queryable", "liveliness_token"]
_ALL_MESSAGES = ["put", "delete", "declare_subscriber", "query", "reply", "declare_queryable",
                 "liveliness_token", "liveliness_query", "declare_liveliness_subscriber"]


def role_permissions(keys: Keys, identity: str) -> dict[str, dict[str, list[str]]]:
    """What `identity` may do: {"ingress" | "egress": {message kind: [key expressions]}}.

    Ingress is what the client sends the router (its puts, subscriptions, queries, replies,
    tokens); egress is what the router hands it (samples, queries for its queryables, replies).
    """
    ns = keys.ns
    liveliness_watch = {"declare_liveliness_subscriber": [keys.alive_all], "liveliness_query": [keys.alive_all]}
    m = _ROBOT_RE.match(identity)
    if m:
        i = int(m.group(1))
        return {
            # Its RobotReport is put and answered (to supervisors and chaos); it acknowledges the kill
            # it carries out on itself; its babbler (the slot's identity) puts its count.
            "ingress": {"put": [keys.cmd(i), keys.events, keys.fault_acks, keys.robot_report(i), keys.babble_report(i)],
                        "declare_subscriber": [keys.sense(i), keys.goal(i), keys.fault_announcements],
                        "declare_queryable": [keys.robot_report(i)],
                        "reply": [keys.robot_report(i)],
                        "query": [keys.goal(i)],
                        "liveliness_token": [keys.alive_robot(i), keys.alive_host_robot("*", i)]},
            "egress": {"put": [keys.sense(i), keys.goal(i), keys.fault_announcements],
                       "query": [keys.robot_report(i)],
                       "reply": [keys.goal(i)]},
        }
    if identity == "world":
        # Goals (and slots for --join, the scenario for relays) are asked of the world.
        # `zenform run` holds this identity too: it hears the announcements and acknowledges them.
        served = [keys.all_goals, f"{ns}/world/faults", keys.slots, keys.world_scenario, keys.world_sensing,
                  keys.fault_announcements]
        return {
            "ingress": {"put": [f"{ns}/robot/*/sense", keys.all_goals, keys.world_state, keys.events,
                                keys.fault_announcements, keys.fault_acks],
                        "declare_subscriber": [keys.all_cmds, keys.events, keys.fault_acks, keys.fault_announcements],
                        "declare_queryable": served,
                        "reply": served,
                        "query": [keys.fault_announcements],
                        "liveliness_token": [keys.alive_world],
                        **liveliness_watch},
            "egress": {"put": [keys.all_cmds, keys.events, keys.fault_acks, keys.fault_announcements],
                       "query": served, "reply": [keys.fault_announcements]},
        }
    if identity == "recorder":
        # Its one put: its own events (recorder_failed), so that the world can act on
        # `[recorder] on_failure = "stop"`; nothing else it could send moves a robot.
        return {
            "ingress": {"put": [keys.events],
                        "declare_subscriber": [keys.all],
                        "liveliness_token": [keys.alive_recorder],
                        **liveliness_watch},
            "egress": {"put": [keys.all]},
        }
    if identity == "relay":
        # Reads the state (and asks the world which scenario runs, and for its robots' sensing),
        # computes its robots' sensing; watches the world's and its host's robots' tokens.
        return {
            "ingress": {"declare_subscriber": [keys.world_state],
                        "put": [f"{ns}/robot/*/sense", keys.events],
                        "query": [keys.world_scenario, keys.world_sensing],
                        "liveliness_token": [f"{ns}/alive/relay/*"],
                        **liveliness_watch},
            "egress": {"put": [keys.world_state], "reply": [keys.world_scenario, keys.world_sensing]},
        }
    if identity == "supervisor":
        # A `zenform robots` supervisor: hears the world's process-fault announcements (and asks for
        # their history), learns its robots' slots from their reports, and acknowledges what it did
        # to its own robots. It never commands or senses a robot.
        heard = [keys.fault_announcements, keys.robot_reports]
        return {
            "ingress": {"put": [keys.fault_acks], "declare_subscriber": heard, "query": heard},
            "egress": {"put": heard, "reply": heard},
        }
    if identity == "operator":
        # Watches (monitor) and asks the world for faults (chaos); it never commands a robot.
        # Chaos carries out its share of process faults (robots found by their reports) and acknowledges it.
        asked = [keys.all_goals, f"{ns}/world/faults", keys.fault_announcements, keys.robot_reports]
        return {
            "ingress": {"declare_subscriber": [keys.all], "query": asked, "put": [keys.fault_acks],
                        **liveliness_watch},
            "egress": {"put": [keys.all], "reply": asked},
        }
    if identity == "router":
        # A router dialling another router carries every role's traffic: the rules bind clients.
        return {"ingress": {k: [keys.all] for k in _ALL_MESSAGES},
                "egress": {k: [keys.all] for k in _ALL_MESSAGES}}
    raise BadInput(f"identity {identity!r}: expected one of {', '.join(FIXED_ROLES)} or robot-<id>")


def access_control(keys: Keys, robots: int) -> dict:
    """Zenoh's `access_control` section for one swarm: deny by default, allow each role its own."""
    rules, subjects, policies = [], [], []
    for ident in [*FIXED_ROLES, *(robot_identity(i) for i in range(robots))]:
        perms = role_permissions(keys, ident)
        perms["egress"] = {**perms["egress"]}
        for kind in _DECLARATIONS:
            perms["egress"].setdefault(kind, [keys.all])
        rule_ids = []
        for flow in ("ingress", "egress"):
            for kind, exprs in perms[flow].items():
                rid = f"{ident} {flow} {kind}"
                rules.append({"id": rid, "permission": "allow", "flows": [flow], "messages": [kind],
                              "key_exprs": sorted(set(exprs))})
                rule_ids.append(rid)
        subject = {"id": ident, "cert_common_names": [ident], "usernames": [ident]}
        if ident == "router":
            # A router that dialled another one holds that router's certificate but no user name
            # (usrpwd authenticates the dialling side only): router links match on the CN alone.
            del subject["usernames"]
        subjects.append(subject)
        policies.append({"id": ident, "rules": rule_ids, "subjects": [ident]})
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects,
            "policies": policies}


# --- reading a DIR ---------------------------------------------------------------------------


@dataclass(frozen=True)
class SecureProfile:
    """The files one identity uses from a secure-mode DIR, checked at load."""

    directory: Path
    identity: str
    swarm: str
    robots: int

    @property
    def ca(self) -> Path:
        """The DIR's CA certificate, which every identity's certificate is checked against."""
        return self.directory / "ca.crt"

    @property
    def certificate(self) -> Path:
        """This identity's certificate (its common name is the identity)."""
        return self.directory / f"{self.identity}.crt"

    @property
    def private_key(self) -> Path:
        """This identity's private key (written 0600)."""
        return self.directory / f"{self.identity}.key"

    @property
    def password_file(self) -> Path:
        """The file holding this identity's usrpwd password (written 0600)."""
        return self.directory / f"{self.identity}.password"

    @property
    def dictionary(self) -> Path:
        """The router's usrpwd dictionary: every identity's user name and password."""
        return self.directory / DICTIONARY_FILE

    @property
    def acl(self) -> Path:
        """The router's access-control rules (see `access_control`)."""
        return self.directory / ACL_FILE

    def password(self) -> str:
        """This identity's usrpwd password, as Zenoh sends it when it connects."""
        return _read_text(self.password_file).strip()

    @classmethod
    def load(cls, directory: str | Path, identity: str, swarm: str) -> SecureProfile:
        """The profile of `identity` in DIR, refused with one line if DIR was made for another swarm or lacks the slot."""
        d = Path(directory)
        if not d.is_dir():
            raise BadInput(f"--secure {d}: no such directory (create one with `zenform secure init {d} --robots N`)")
        try:
            profile = json.loads(_read_text(d / PROFILE_FILE))
            made_for, robots = str(profile["swarm"]), int(profile["robots"])
        except (ValueError, KeyError, TypeError):
            raise BadInput(f"--secure {d}: {PROFILE_FILE} is not a zenform secure profile") from None
        if made_for != swarm:
            raise BadInput(f"--secure {d}: made for swarm {made_for!r}, not {swarm!r} "
                           f"(its access rules name zenform/{made_for}/...; use --swarm {made_for})")
        m = _ROBOT_RE.match(identity)
        if m and int(m.group(1)) >= robots:
            raise BadInput(f"--secure {d}: has robot slots 0-{robots - 1}, not {identity} "
                           f"(make a DIR with --robots {int(m.group(1)) + 1} or more)")
        prof = cls(d.absolute(), identity, made_for, robots)  # Zenoh opens the files, maybe from elsewhere
        prof.check()
        return prof

    def check(self) -> None:
        """Refuse missing, garbled, expired or foreign files with one line naming the file."""
        from cryptography.hazmat.primitives import serialization
        from cryptography.x509.oid import NameOID

        ca = _load_cert(self.ca)
        cert = _load_cert(self.certificate)
        try:
            key = serialization.load_pem_private_key(_read_bytes(self.private_key), password=None)
        except (ValueError, TypeError):
            raise BadInput(f"{self.private_key}: not a PEM private key") from None
        now = dt.datetime.now(dt.timezone.utc)
        for path, c in ((self.ca, ca), (self.certificate, cert)):
            if not c.not_valid_before_utc <= now <= c.not_valid_after_utc:
                raise BadInput(f"{path}: not valid now (valid {c.not_valid_before_utc:%Y-%m-%d} to "
                               f"{c.not_valid_after_utc:%Y-%m-%d})")
        cns = [a.value for a in cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)]
        if cns != [self.identity]:
            raise BadInput(f"{self.certificate}: certificate is for {', '.join(map(str, cns)) or 'nobody'}, "
                           f"not {self.identity}")
        try:
            cert.verify_directly_issued_by(ca)
        except Exception:  # issuer name mismatch (ValueError) or a bad signature (InvalidSignature)
            raise BadInput(f"{self.certificate}: not issued by {self.ca}") from None
        pub = serialization.PublicFormat.SubjectPublicKeyInfo
        enc = serialization.Encoding.DER
        if key.public_key().public_bytes(enc, pub) != cert.public_key().public_bytes(enc, pub):
            raise BadInput(f"{self.private_key}: does not belong to {self.certificate}")
        if not self.password():
            raise BadInput(f"{self.password_file}: empty")
        if self.identity == "router":
            _read_text(self.dictionary)
            _read_text(self.acl)

    def apply(self, put, mode: str) -> None:
        """Insert TLS (mutual), usrpwd and, for a router, the access control into a config."""
        tls = {"root_ca_certificate": str(self.ca), "enable_mtls": True,
               "connect_private_key": str(self.private_key), "connect_certificate": str(self.certificate),
               "verify_name_on_connect": True, "close_link_on_expiration": True}
        if mode != "client":
            tls.update(listen_private_key=str(self.private_key), listen_certificate=str(self.certificate))
        for key, value in tls.items():
            put(f"transport/link/tls/{key}", value)
        put("transport/link/protocols", ["tls"])
        usrpwd = {"user": self.identity, "password": self.password()}
        if mode == "router":
            usrpwd["dictionary_file"] = str(self.dictionary)
        put("transport/auth/usrpwd", usrpwd)
        if mode == "router":
            try:
                acl = _parse_json5(_read_text(self.acl))
            except ValueError as exc:
                raise BadInput(f"{self.acl}: {exc}") from None
            put("access_control", acl)


def _parse_json5(text: str) -> dict:
    # The generated file is plain JSON; a hand-edited one keeps to that.
    value = json.loads(text)
    if not isinstance(value, dict) or "rules" not in value:
        raise ValueError("expected an access_control object with rules, subjects and policies")
    return value


def _read_bytes(path: Path) -> bytes:
    try:
        return path.read_bytes()
    except FileNotFoundError:
        raise BadInput(f"{path}: missing (is this a DIR written by `zenform secure init`?)") from None
    except OSError as exc:
        raise BadInput(f"{path}: cannot read ({exc.strerror})") from None


def _read_text(path: Path) -> str:
    try:
        return _read_bytes(path).decode()
    except UnicodeDecodeError:
        raise BadInput(f"{path}: not text") from None


def _load_cert(path: Path):
    from cryptography import x509

    try:
        return x509.load_pem_x509_certificate(_read_bytes(path))
    except ValueError:
        raise BadInput(f"{path}: not a PEM certificate") from None
