"""The authenticated off-board link: certificates, TLS settings and the router's ACL, once.

`ohsn certs init DIR --robot-id ID` makes a certificate authority for one
robot and a certificate for each role, whose common name encodes the role
and the robot id (`<role>.<robot_id>.ohsn`):

- robot:       the robot's router (the mTLS listener the workstation and the operator reach);
- workstation: the off-board inference services (publish coop/probs and horizon/h only);
- operator:    someone who sends goals (`ohsn goal X Y --secure DIR --connect tls/...`);
- viewer:      someone who watches (`ohsn view --secure DIR --connect tls/...`): receives
               every topic of the robot, publishes nothing.

The router enforces a deny-by-default access control list by those names
(`router_acl`); onboard services reach the router over a plain-text listener
on 127.0.0.1, which nothing off the robot can reach. The threat model is in
docs/deployment.md ("Two machines, authenticated"). This module builds plain dicts;
ohsn_common.bus turns them into a Zenoh config (the only zenoh import).
"""

from __future__ import annotations

import datetime as dt
import ipaddress
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ohsn_common import topics
from ohsn_common.errors import ConfigError, OhsnError

ROLES = ("robot", "workstation", "operator", "viewer")
CA = "ca"
VALID_DAYS = 825  # about two years: `ohsn certs init` again renews (and revokes) the whole set
DEFAULT_HOSTS = ("localhost", "127.0.0.1")  # the robot's router is always reachable as these

# What each off-board role may do on the robot's router (topics of ohsn_common.topics).
# Everything else is denied. Onboard services (plain TCP on loopback) may do anything.
WORKSTATION_SERVICES = ("coop_inference", "horizon_policy")
WORKSTATION_PUBLISHES = (topics.COOP, topics.HORIZON)
# What Stage I and Stage II read: tracks, odometry, the goal (Stage II) and Stage I's output.
WORKSTATION_SUBSCRIBES = (topics.TRACKS, topics.ODOM, topics.GOAL, topics.COOP)
OPERATOR_PUBLISHES = (topics.GOAL,)


def common_name(role: str, robot_id: str) -> str:
    if role not in ROLES:
        raise ConfigError(f"unknown certificate role {role!r} (one of {', '.join(ROLES)})")
    return f"{role}.{topics.check_robot_id(robot_id)}.ohsn"


@dataclass(frozen=True)
class CertDir:
    """DIR/ca.pem, DIR/<role>.pem and DIR/<role>.key, as `ohsn certs init` writes them."""

    path: Path

    @property
    def ca(self) -> Path:
        return self.path / f"{CA}.pem"

    def cert(self, role: str) -> Path:
        return self.path / f"{role}.pem"

    def key(self, role: str) -> Path:
        return self.path / f"{role}.key"

    def check(self, role: str, robot_id: str) -> None:
        """One clear line if DIR cannot serve `role` of robot `robot_id`."""
        for f in (self.ca, self.cert(role), self.key(role)):
            if not f.is_file():
                raise ConfigError(
                    f"{f}: missing (create the certificates with "
                    f"`ohsn certs init {self.path} --robot-id {robot_id}`)"
                )
        x509 = _x509()
        try:
            cert = x509.load_pem_x509_certificate(self.cert(role).read_bytes())
        except ValueError:
            raise ConfigError(f"{self.cert(role)}: not a PEM certificate") from None
        cn = cert.subject.get_attributes_for_oid(x509.NameOID.COMMON_NAME)
        got = str(cn[0].value) if cn else ""
        want = common_name(role, robot_id)
        if got != want:
            raise ConfigError(
                f"{self.cert(role)} is for {got!r}, not {want!r} (wrong --robot-id or directory?)"
            )
        from cryptography.exceptions import InvalidSignature

        try:  # files of two different `certs init` runs would fail the handshake, obscurely
            cert.verify_directly_issued_by(x509.load_pem_x509_certificate(self.ca.read_bytes()))
        except (ValueError, TypeError, InvalidSignature):
            raise ConfigError(f"{self.cert(role)} was not issued by {self.ca}") from None
        if cert.not_valid_after_utc < dt.datetime.now(dt.UTC):
            raise ConfigError(f"{self.cert(role)} expired on {cert.not_valid_after_utc:%Y-%m-%d}")


def tls_settings(certs: CertDir, role: str, listener: bool) -> dict[str, Any]:
    """transport/link/tls for a node of `role`: mutual TLS, server names checked."""
    # enable_mtls: a listener refuses a client without a certificate of our CA; a client sends
    # its own (without it, zenoh's client sends none).
    tls: dict[str, Any] = {"root_ca_certificate": str(certs.ca), "enable_mtls": True}
    if listener:
        tls |= {
            "listen_certificate": str(certs.cert(role)),
            "listen_private_key": str(certs.key(role)),
        }
    else:
        tls |= {
            "connect_certificate": str(certs.cert(role)),
            "connect_private_key": str(certs.key(role)),
            "verify_name_on_connect": True,  # the robot's certificate names its hosts
        }
    return tls


def router_acl(robot_id: str) -> dict[str, Any]:
    """The robot router's access control: deny by default, allow by certificate name.

    Checked on loopback (tests/integration/test_secure.py): these rules are all the
    workstation needs, and a denied put or token is dropped at the router, never delivered.
    """

    def keys(ts) -> list[str]:
        return [topics.key(robot_id, t) for t in ts]

    def rule(rid: str, flow: str, messages: list[str], key_exprs: list[str]) -> dict[str, Any]:
        return {"id": rid, "permission": "allow", "flows": [flow], "messages": messages,
                "key_exprs": key_exprs}  # fmt: skip

    ws_health = [topics.health_key(robot_id, s) for s in WORKSTATION_SERVICES]
    ws_alive = [topics.alive_key(robot_id, s) for s in WORKSTATION_SERVICES]
    alive_any = [topics.alive_key(robot_id, "*")]
    onboard_rules = [
        # Onboard services (plain TCP on loopback): every key, every operation; the host is
        # trusted, and zenoh-bridge-ros2dds's keys (people, odom, cmd_vel) are not ours.
        rule("onboard_in", "ingress", ALL_MESSAGES, ["**"]),
        rule("onboard_out", "egress", ALL_MESSAGES, ["**"]),
    ]
    ws_rules = [
        # The workstation: its outputs, heartbeats and liveliness tokens in; inference inputs
        # and the liveliness of services (Stage II watches Stage I's) out.
        rule("ws_put", "ingress", ["put"], keys(WORKSTATION_PUBLISHES) + ws_health),
        rule("ws_token", "ingress", ["liveliness_token"], ws_alive),
        rule("ws_sub", "ingress", ["declare_subscriber"], keys(WORKSTATION_SUBSCRIBES)),
        rule("ws_watch", "ingress", ["declare_liveliness_subscriber"], alive_any),
        rule("ws_recv", "egress", ["put"], keys(WORKSTATION_SUBSCRIBES)),
        rule("ws_tokens", "egress", ["liveliness_token"], alive_any),
        # A declared publisher sends only while it knows of a subscriber: tell it who listens.
        rule(
            "ws_listeners",
            "egress",
            ["declare_subscriber"],
            keys(WORKSTATION_PUBLISHES) + ws_health,
        ),
    ]
    op_rules = [
        # The operator: goals in (and who listens to them), nothing else.
        rule("op_put", "ingress", ["put"], keys(OPERATOR_PUBLISHES)),
        rule("op_listeners", "egress", ["declare_subscriber"], keys(OPERATOR_PUBLISHES)),
    ]
    viewer_rules = [
        # The viewer: subscribes to every key of the robot and receives it; it sends nothing
        # (no put, no token, no query), so a stolen viewer certificate cannot move the robot.
        rule("viewer_sub", "ingress", ["declare_subscriber"], [topics.all_keys(robot_id)]),
        rule("viewer_recv", "egress", ["put"], [topics.all_keys(robot_id)]),
    ]
    subjects = [
        # Only the router's 127.0.0.1 listener speaks plain TCP; "lo" is defence in depth.
        {"id": "onboard", "link_protocols": ["tcp"], "interfaces": ["lo"]},
        {"id": "workstation", "cert_common_names": [common_name("workstation", robot_id)]},
        {"id": "operator", "cert_common_names": [common_name("operator", robot_id)]},
        {"id": "viewer", "cert_common_names": [common_name("viewer", robot_id)]},
    ]
    policies = [
        {"id": "onboard", "subjects": ["onboard"], "rules": [r["id"] for r in onboard_rules]},
        {"id": "workstation", "subjects": ["workstation"], "rules": [r["id"] for r in ws_rules]},
        {"id": "operator", "subjects": ["operator"], "rules": [r["id"] for r in op_rules]},
        {"id": "viewer", "subjects": ["viewer"], "rules": [r["id"] for r in viewer_rules]},
    ]
    rules = onboard_rules + ws_rules + op_rules + viewer_rules
    return {"enabled": True, "default_permission": "deny", "rules": rules,
            "subjects": subjects, "policies": policies}  # fmt: skip


def zenoh_settings(certs: CertDir, role: str, robot_id: str, listener: bool) -> dict[str, Any]:
    """Zenoh config entries (path -> value) for a node of `role`; the router also gets the ACL."""
    certs.check(role, robot_id)
    out: dict[str, Any] = {"transport/link/tls": tls_settings(certs, role, listener)}
    if listener:
        out["access_control"] = router_acl(robot_id)
    return out


ALL_MESSAGES = [
    "put", "delete", "declare_subscriber", "query", "reply", "declare_queryable",
    "liveliness_token", "liveliness_query", "declare_liveliness_subscriber",
]  # fmt: skip


# -- `ohsn certs init` ---------------------------------------------------------------------


def _x509():
    try:
        from cryptography import x509
    except ImportError:  # a dependency of ours; only a broken install lacks it
        raise OhsnError("the `cryptography` package is missing: pip install cryptography") from None
    return x509


def _host_name(host: str):
    x509 = _x509()
    try:
        return x509.IPAddress(ipaddress.ip_address(host))
    except ValueError:
        return x509.DNSName(host)


def init_certs(
    path: Path, robot_id: str, hosts: list[str], days: int = VALID_DAYS, force: bool = False
) -> list[Path]:
    """A fresh CA and one certificate per role in `path`; returns the files written."""
    from cryptography.hazmat.primitives import hashes
    from cryptography.hazmat.primitives.asymmetric import ec

    x509 = _x509()
    topics.check_robot_id(robot_id)
    certs = CertDir(path)
    targets = [certs.ca, path / f"{CA}.key"] + [
        f(r) for r in ROLES for f in (certs.cert, certs.key)
    ]
    existing = [f for f in targets if f.exists()]
    if existing and not force:
        raise OhsnError(f"{existing[0]} exists: pick an empty directory (or pass --force)")
    path.mkdir(parents=True, exist_ok=True)
    now = dt.datetime.now(dt.UTC) - dt.timedelta(minutes=5)  # clocks of two hosts differ a little
    until = now + dt.timedelta(days=days)

    def name(cn: str):
        return x509.Name([x509.NameAttribute(x509.NameOID.COMMON_NAME, cn),
                          x509.NameAttribute(x509.NameOID.ORGANIZATION_NAME, "OHSN")])  # fmt: skip

    ca_key = ec.generate_private_key(ec.SECP256R1())
    ca_name = name(f"ca.{robot_id}.ohsn")
    ca_cert = (
        x509.CertificateBuilder().subject_name(ca_name).issuer_name(ca_name)
        .public_key(ca_key.public_key()).serial_number(x509.random_serial_number())
        .not_valid_before(now).not_valid_after(until)
        .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
        .add_extension(_key_usage(x509, ca=True), critical=True)
        .add_extension(x509.SubjectKeyIdentifier.from_public_key(ca_key.public_key()), critical=False)
        .sign(ca_key, hashes.SHA256())
    )  # fmt: skip
    written = [_write_key(path / f"{CA}.key", ca_key), _write_pem(certs.ca, ca_cert)]
    ski = ca_cert.extensions.get_extension_for_class(x509.SubjectKeyIdentifier).value
    for role in ROLES:
        key = ec.generate_private_key(ec.SECP256R1())
        usages = [x509.ExtendedKeyUsageOID.CLIENT_AUTH]
        builder = (
            x509.CertificateBuilder().subject_name(name(common_name(role, robot_id)))
            .issuer_name(ca_name).public_key(key.public_key())
            .serial_number(x509.random_serial_number()).not_valid_before(now).not_valid_after(until)
            .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
            .add_extension(_key_usage(x509, ca=False), critical=True)
            .add_extension(x509.AuthorityKeyIdentifier.from_issuer_subject_key_identifier(ski), critical=False)
        )  # fmt: skip
        if role == "robot":  # the listener: the names a workstation dials must be in it
            usages.append(x509.ExtendedKeyUsageOID.SERVER_AUTH)
            names = list(dict.fromkeys([*DEFAULT_HOSTS, *hosts]))
            builder = builder.add_extension(
                x509.SubjectAlternativeName([_host_name(h) for h in names]), critical=False
            )
        builder = builder.add_extension(x509.ExtendedKeyUsage(usages), critical=False)
        cert = builder.sign(ca_key, hashes.SHA256())
        written += [_write_key(certs.key(role), key), _write_pem(certs.cert(role), cert)]
    return written


def _key_usage(x509, ca: bool):
    return x509.KeyUsage(
        digital_signature=not ca, content_commitment=False, key_encipherment=False,
        data_encipherment=False, key_agreement=False, key_cert_sign=ca, crl_sign=ca,
        encipher_only=False, decipher_only=False,
    )  # fmt: skip


def _write_pem(path: Path, cert) -> Path:
    from cryptography.hazmat.primitives import serialization

    path.write_bytes(cert.public_bytes(serialization.Encoding.PEM))
    return path


def _write_key(path: Path, key) -> Path:
    from cryptography.hazmat.primitives import serialization

    data = key.private_bytes(
        serialization.Encoding.PEM,
        serialization.PrivateFormat.PKCS8,
        serialization.NoEncryption(),  # services start unattended; the file mode protects it
    )
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "wb") as fh:
        fh.write(data)
    os.chmod(path, 0o600)  # O_CREAT's mode does not apply to a file that already existed
    return path
