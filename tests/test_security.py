"""`ohsn certs init`: a CA and one certificate per role; the checks that turn a wrong
directory into one line; the router's ACL (its behaviour: tests/integration/test_secure.py)."""

import ipaddress
import shutil
import stat

import pytest
from cryptography import x509

from ohsn_common import security
from ohsn_common.cli import main
from ohsn_common.errors import ConfigError, OhsnError


def test_init_writes_a_ca_and_a_certificate_per_role(tmp_path):
    written = security.init_certs(tmp_path / "c", "r1", ["10.1.2.3", "robot1.lan"])
    assert len(written) == 2 + 2 * len(security.ROLES)
    certs = security.CertDir(tmp_path / "c")
    ca = x509.load_pem_x509_certificate(certs.ca.read_bytes())
    for role in security.ROLES:
        assert stat.S_IMODE(certs.key(role).stat().st_mode) == 0o600
        cert = x509.load_pem_x509_certificate(certs.cert(role).read_bytes())
        cn = cert.subject.get_attributes_for_oid(x509.NameOID.COMMON_NAME)[0].value
        assert cn == f"{role}.r1.ohsn"
        cert.verify_directly_issued_by(ca)
        certs.check(role, "r1")
    robot = x509.load_pem_x509_certificate(certs.cert("robot").read_bytes())
    san = robot.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    assert set(san.get_values_for_type(x509.DNSName)) == {"localhost", "robot1.lan"}
    ips = {ipaddress.ip_address("127.0.0.1"), ipaddress.ip_address("10.1.2.3")}
    assert set(san.get_values_for_type(x509.IPAddress)) == ips
    with pytest.raises(OhsnError, match="exists"):
        security.init_certs(tmp_path / "c", "r1", [])


def test_a_wrong_directory_is_one_line(tmp_path):
    security.init_certs(tmp_path / "a", "r1", [])
    security.init_certs(tmp_path / "b", "r1", [])
    with pytest.raises(ConfigError, match="missing"):
        security.CertDir(tmp_path / "none").check("robot", "r1")
    with pytest.raises(ConfigError, match=r"not 'workstation\.r2\.ohsn'"):
        security.CertDir(tmp_path / "a").check("workstation", "r2")
    shutil.copy(tmp_path / "b" / "ca.pem", tmp_path / "a" / "ca.pem")  # two sets mixed
    with pytest.raises(ConfigError, match="was not issued by"):
        security.CertDir(tmp_path / "a").check("robot", "r1")


def test_acl_denies_by_default_and_off_board_stays_within_the_robot(tmp_path):
    acl = security.router_acl("r1")
    assert acl["enabled"] and acl["default_permission"] == "deny"
    off_board = [r for r in acl["rules"] if not r["id"].startswith("onboard")]
    assert all(k.startswith("ohsn/r1/") for r in off_board for k in r["key_exprs"])
    assert all(r["permission"] == "allow" for r in acl["rules"])
    rules = {r["id"]: r for r in acl["rules"]}
    ws = next(p for p in acl["policies"] if p["id"] == "workstation")
    ws_puts = {k for rid in ws["rules"] for k in rules[rid]["key_exprs"]
               if "put" in rules[rid]["messages"] and rules[rid]["flows"] == ["ingress"]}  # fmt: skip
    assert ws_puts == {"ohsn/r1/coop/probs", "ohsn/r1/horizon/h",
                       "ohsn/r1/health/coop_inference", "ohsn/r1/health/horizon_policy"}  # fmt: skip


def test_certs_cli_mistakes_exit_2(tmp_path, capsys):
    assert main(["certs", "init", str(tmp_path / "c"), "--robot-id", "a/b"]) == 2
    assert main(["certs", "init", str(tmp_path / "c"), "--robot-id", "r1"]) == 0
    assert main(["certs", "init", str(tmp_path / "c"), "--robot-id", "r1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2 and "robot id" in err[0] and "exists" in err[1]


def test_the_viewer_may_receive_every_topic_and_send_nothing():
    acl = security.router_acl("r1")
    policy = next(p for p in acl["policies"] if p["id"] == "viewer")
    rules = {r["id"]: r for r in acl["rules"]}
    mine = [rules[i] for i in policy["rules"]]
    ingress = {msg for r in mine if "ingress" in r["flows"] for msg in r["messages"]}
    egress = {msg for r in mine if "egress" in r["flows"] for msg in r["messages"]}
    assert ingress == {"declare_subscriber"} and egress == {"put"}  # no put, token, query in
    assert all(r["key_exprs"] == ["ohsn/r1/**"] for r in mine)
    subject = next(s for s in acl["subjects"] if s["id"] == "viewer")
    assert subject["cert_common_names"] == ["viewer.r1.ohsn"]
