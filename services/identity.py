"""``ilosa keys init``: a certificate authority, one certificate per service, and Zenoh configs with ACLs.

Two authenticated deployments are generated (Zenoh 1.x access control and TLS; the option names are
those of ``DEFAULT_CONFIG.json5`` in eclipse-zenoh/zenoh at commit 98fc88118c5c31f695d94f47d74bcc545c3009b4,
sections ``access_control`` and ``transport.link.tls`` / ``transport.auth.usrpwd``):

- **mTLS** (``<id>.mtls.json5``): every process holds a certificate signed by the CA whose common name
  is its identity; links are TLS only (``transport.link.protocols: ["tls"]``), both ends present a
  certificate (``enable_mtls``), and every process filters what it receives by the sender's
  certificate common name (``access_control`` subjects ``cert_common_names``). Works as a peer mesh
  (every process listens and enforces) and as clients of a router (the router enforces).
- **router + user/password over TLS** (``router.usrpwd.json5`` and ``<id>.usrpwd.json5``): the services
  are clients of one router that checks ``transport.auth.usrpwd`` against a dictionary file and filters by
  ``usernames``. Links are TLS only: the router shows its certificate (``router.pem``), each client
  verifies it against the CA and its name (no client certificate), so the password and every message are
  encrypted and integrity-protected on the wire. User/password authenticates only the side that connects,
  so a peer mesh with it never comes up; use the router.

The access-control list (:func:`acl`), per key under ``ilosa/<robot>/``, with default deny:

=============  ==================================================================================
identity       may publish / declare (every identity may subscribe and watch liveliness)
=============  ==================================================================================
``plant``      ``state``, ``plant/status``, ``events/plant``; token ``alive/plant``; serves ``sim/ctl/*``,
               ``plant/ctl/*``
``policy``     ``cmd/impedance``, ``policy/status``, ``events/policy``; tokens ``alive/policy``,
               ``lockstep/policy``; serves ``policy/ctl/*``; asks ``plant/ctl/resume``
``teleop``     ``teleop/*``, ``sim/hand``, ``events/teacher``; tokens ``alive/teacher``, ``alive/teleop``,
               ``lockstep/teacher``; asks ``sim/ctl/info``
``logger``     ``metrics``, ``events/logger``; tokens ``alive/logger``, ``lockstep/logger``; serves ``logger/ctl/*``
``operator``   asks ``policy/ctl/*``, ``sim/ctl/*``, ``plant/ctl/*``, ``logger/ctl/*`` (the launcher of ``ilosa demo``/``up``);
               token ``alive/launcher``
``viz``        ``teleop/feedback`` (the Teleop panel); token ``alive/viz``; asks ``policy/ctl/`` ``record``, ``train``,
               ``execute``, ``stop``, ``goal``, ``save``, ``configure``, ``status`` and ``sim/ctl/reset`` (its services)
``viewer``     nothing: it reads only
``router``     relays everything (its clients hear the others through it; it filters by the sender)
=============  ==================================================================================

Certificates use ECDSA P-256 and SHA-256 from the ``cryptography`` package; each names its identity,
``localhost`` and 127.0.0.1 (plus ``--san`` names) so that ``verify_name_on_connect`` holds on loopback
and behind compose's service names. The CA key signs nothing after ``init``: keep it off the robot.
"""

from __future__ import annotations

import argparse
import datetime
import ipaddress
import json
import logging
import os
import secrets
from pathlib import Path

from ilosa.errors import ConfigError

from .keys import EVERY_KEY, Keys

log = logging.getLogger("ilosa.keys")

IDENTITIES = ("router", "plant", "policy", "teleop", "logger", "operator", "viz", "viewer")
#: the identity each service name of the launcher joins as
SERVICE_IDENTITY = {"plant": "plant", "policy": "policy", "logger": "logger", "teacher": "teleop", "teleop": "teleop",
                    "launcher": "operator", "viz": "viz"}
_K = Keys.any_robot()
#: ingress rights per identity: message kind -> key expressions (every robot's, ``ilosa/*/...``)
RIGHTS: dict[str, dict[str, tuple[str, ...]]] = {
    "plant": {"put": (_K.state, _K.plant_status, _K.events("plant")), "liveliness_token": (_K.alive("plant"),),
              "declare_queryable": (_K.sim_ctl_all, _K.plant_ctl_all), "reply": (_K.sim_ctl_all, _K.plant_ctl_all)},
    "policy": {"put": (_K.cmd_impedance, _K.policy_status, _K.events("policy")),
               "liveliness_token": (_K.alive("policy"), _K.lockstep("policy")),
               "declare_queryable": (_K.policy_ctl_all,), "reply": (_K.policy_ctl_all,),
               "query": (_K.plant_ctl("resume"),)},
    "teleop": {"put": (_K.teleop_all, _K.sim_hand, _K.events("teacher")),
               "liveliness_token": (_K.alive("teacher"), _K.alive("teleop"), _K.lockstep("teacher")),
               # the scripted teacher asks the logger to flush before it exits, so its last events are recorded
               "query": (_K.sim_ctl("info"), _K.logger_ctl("flush"))},
    "logger": {"put": (_K.metrics, _K.events("logger")), "liveliness_token": (_K.alive("logger"), _K.lockstep("logger")),
               "declare_queryable": (_K.logger_ctl_all,), "reply": (_K.logger_ctl_all,)},
    "operator": {"query": (_K.policy_ctl_all, _K.sim_ctl_all, _K.plant_ctl_all, _K.logger_ctl_all),
                 "liveliness_token": (_K.alive("launcher"),)},
    # ilosa viz: what its Foxglove services and Teleop panel need (services/foxglove/live.py SERVICES), no load, reset or
    # plant/ctl: a web client of it can never name a file or resume the arm
    "viz": {"put": (_K.teleop_feedback,), "liveliness_token": (_K.alive("viz"),),
            "query": tuple(_K.policy_ctl(v) for v in ("record", "train", "execute", "stop", "goal", "save",
                                                       "configure", "status")) + (_K.sim_ctl("reset"),)},
    "viewer": {},
}
_READ = ("declare_subscriber", "declare_liveliness_subscriber", "liveliness_query")
_ALL = ("put", "delete", "declare_subscriber", "query", "reply", "declare_queryable", "liveliness_token",
        "liveliness_query", "declare_liveliness_subscriber")


def identity_of(service: str) -> str:
    """The identity (certificate, user) a launched service joins as; ConfigError for an unknown one."""
    if service not in SERVICE_IDENTITY:
        raise ConfigError(f"service {service!r} has no identity; known: {', '.join(SERVICE_IDENTITY)}")
    return SERVICE_IDENTITY[service]


def acl(subject_field: str) -> dict:
    """The ``access_control`` section; subjects by ``cert_common_names`` or ``usernames``."""
    members = [i for i in IDENTITIES if i != "router"]
    rules = [
        {"id": "read", "messages": list(_READ), "flows": ["ingress"], "permission": "allow", "key_exprs": [EVERY_KEY]},
        {"id": "deliver", "messages": list(_ALL), "flows": ["egress"], "permission": "allow", "key_exprs": [EVERY_KEY]},
        {"id": "relay", "messages": list(_ALL), "flows": ["ingress"], "permission": "allow", "key_exprs": [EVERY_KEY]},
    ]
    # a client hears everything through the router, which has filtered it already by the sender's identity
    policies = [{"id": "everyone", "rules": ["read", "deliver"], "subjects": members + ["router"]},
                {"id": "router", "rules": ["relay"], "subjects": ["router"]}]
    for ident in members:
        ids = []
        for kind, keys in RIGHTS[ident].items():
            rid = f"{ident}-{kind}"
            rules.append({"id": rid, "messages": [kind], "flows": ["ingress"], "permission": "allow",
                          "key_exprs": list(keys)})
            ids.append(rid)
        if ids:
            policies.append({"id": ident, "rules": ids, "subjects": [ident]})
    return {"enabled": True, "default_permission": "deny", "rules": rules,
            "subjects": [{"id": i, subject_field: [i]} for i in IDENTITIES], "policies": policies}


def mtls_config(ident: str, keys_dir: str, mode: str = "peer") -> dict:
    """Zenoh config of ``ident`` for the mTLS deployment; key files are named under ``keys_dir``."""
    k = keys_dir.rstrip("/")
    return {
        "mode": mode,
        "transport": {"link": {
            "protocols": ["tls"],
            "tls": {"root_ca_certificate": f"{k}/ca.pem", "enable_mtls": True, "verify_name_on_connect": True,
                    "listen_private_key": f"{k}/{ident}.key", "listen_certificate": f"{k}/{ident}.pem",
                    "connect_private_key": f"{k}/{ident}.key", "connect_certificate": f"{k}/{ident}.pem"},
        }},
        "access_control": acl("cert_common_names"),
    }


def usrpwd_router_config(keys_dir: str) -> dict:
    """The user/password router: TLS links with the router's certificate (server side only, no client
    certificates), the passwords checked against ``passwords.txt``, the ACL by user name."""
    k = keys_dir.rstrip("/")
    return {"mode": "router",
            "transport": {"link": {"protocols": ["tls"],
                                   "tls": {"listen_private_key": f"{k}/router.key",
                                           "listen_certificate": f"{k}/router.pem", "enable_mtls": False}},
                          "auth": {"usrpwd": {"dictionary_file": f"{k}/passwords.txt"}}},
            "access_control": acl("usernames")}


def usrpwd_client_config(ident: str, password: str, keys_dir: str) -> dict:
    """A user/password client: it checks the router's certificate against the CA (and its name), so the
    password and every message travel encrypted and an on-path proxy can neither read nor alter them."""
    k = keys_dir.rstrip("/")
    return {"mode": "client",
            "transport": {"link": {"protocols": ["tls"],
                                   "tls": {"root_ca_certificate": f"{k}/ca.pem", "verify_name_on_connect": True}},
                          "auth": {"usrpwd": {"user": ident, "password": password}}}}


def _json5(obj: dict, what: str) -> str:
    return (f"// {what}\n// Generated by 'ilosa keys init' (services/identity.py); regenerate rather than edit.\n"
            + json.dumps(obj, indent=2) + "\n")


def write_configs(out: Path, keys_dir: str, passwords: dict[str, str] | None = None) -> list[Path]:
    """Write every identity's mTLS config (and, given ``passwords``, the user/password ones) to ``out``."""
    out.mkdir(parents=True, exist_ok=True)
    written = []
    for ident in IDENTITIES:
        p = out / f"{ident}.mtls.json5"
        p.write_text(_json5(mtls_config(ident, keys_dir, "router" if ident == "router" else "peer"),
                            f"mTLS identity {ident!r}; certificates in {keys_dir}"))
        written.append(p)
    p = out / "router.usrpwd.json5"
    p.write_text(_json5(usrpwd_router_config(keys_dir), f"router with user/password and ACL; dictionary in {keys_dir}"))
    written.append(p)
    for ident, pw in (passwords or {}).items():
        p = out / f"{ident}.usrpwd.json5"
        _write_secret(p, _json5(usrpwd_client_config(ident, pw, keys_dir), f"user/password client {ident!r} (secret)"))
        written.append(p)
    return written


def _write_secret(path: Path, text: str | bytes) -> None:
    data = text.encode() if isinstance(text, str) else text
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "wb") as fh:
        fh.write(data)


def _name(cn: str):
    from cryptography import x509
    from cryptography.x509.oid import NameOID
    return x509.Name([x509.NameAttribute(NameOID.ORGANIZATION_NAME, "ILoSA"), x509.NameAttribute(NameOID.COMMON_NAME, cn)])


def _pem_key(key) -> bytes:
    from cryptography.hazmat.primitives import serialization
    return key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                             serialization.NoEncryption())


def make_certificate(cn: str, issuer_key, issuer_name, key, days: int, ca: bool, sans: tuple[str, ...] = ()):
    """An X.509 certificate for ``key`` with common name ``cn`` signed by ``issuer_key``."""
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes
    from cryptography.x509.oid import ExtendedKeyUsageOID

    now = datetime.datetime.now(datetime.timezone.utc)
    b = (x509.CertificateBuilder().subject_name(_name(cn)).issuer_name(issuer_name or _name(cn))
         .public_key(key.public_key()).serial_number(x509.random_serial_number())
         .not_valid_before(now - datetime.timedelta(minutes=5)).not_valid_after(now + datetime.timedelta(days=days))
         .add_extension(x509.BasicConstraints(ca=ca, path_length=0 if ca else None), critical=True))
    if ca:
        b = b.add_extension(x509.KeyUsage(digital_signature=True, key_cert_sign=True, crl_sign=True,
                                          content_commitment=False, key_encipherment=False, data_encipherment=False,
                                          key_agreement=False, encipher_only=False, decipher_only=False), critical=True)
    else:
        alt = []
        for s in sans:
            try:
                alt.append(x509.IPAddress(ipaddress.ip_address(s)))
            except ValueError:
                alt.append(x509.DNSName(s))
        b = (b.add_extension(x509.SubjectAlternativeName(alt), critical=False)
             .add_extension(x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH]),
                            critical=False))
    return b.sign(issuer_key, hashes.SHA256())


def init(out: Path, days: int = 365, sans: tuple[str, ...] = (), force: bool = False) -> list[Path]:
    """Create ``out`` with ca.pem/ca.key, <id>.pem/<id>.key, passwords.txt and every config; returns the files."""
    from cryptography.hazmat.primitives import serialization
    from cryptography.hazmat.primitives.asymmetric import ec

    out = Path(out)
    if (out / "ca.key").exists() and not force:
        raise ConfigError(f"{out} already holds a CA (ca.key); pass --force to replace every key in it")
    out.mkdir(parents=True, exist_ok=True)
    os.chmod(out, 0o700)
    ca_key = ec.generate_private_key(ec.SECP256R1())
    ca = make_certificate("ilosa-ca", ca_key, None, ca_key, days, ca=True)
    _write_secret(out / "ca.key", _pem_key(ca_key))
    (out / "ca.pem").write_bytes(ca.public_bytes(serialization.Encoding.PEM))
    written = [out / "ca.key", out / "ca.pem"]
    for ident in IDENTITIES:
        key = ec.generate_private_key(ec.SECP256R1())
        cert = make_certificate(ident, ca_key, ca.subject, key, days, ca=False,
                                sans=(ident, "localhost", "127.0.0.1", *sans))
        _write_secret(out / f"{ident}.key", _pem_key(key))
        (out / f"{ident}.pem").write_bytes(cert.public_bytes(serialization.Encoding.PEM))
        written += [out / f"{ident}.key", out / f"{ident}.pem"]
    passwords = {i: secrets.token_urlsafe(24) for i in IDENTITIES if i != "router"}
    _write_secret(out / "passwords.txt", "".join(f"{i}:{pw}\n" for i, pw in passwords.items()))
    written.append(out / "passwords.txt")
    written += write_configs(out, str(out.resolve()), passwords)
    return written


def main(argv: list[str] | None = None) -> int:
    from .runtime import Parser  # a usage error is one line (exit 2), not the usage block

    parser = Parser(prog="ilosa keys", description=__doc__.split("\n\n")[0].replace("``", ""))
    sub = parser.add_subparsers(dest="action", required=True, metavar="init")
    p = sub.add_parser("init", help="create a CA, a certificate and key per service, and Zenoh configs")
    p.add_argument("--out", default="keys", help="folder for keys and configs (default %(default)s; keep it private)")
    p.add_argument("--days", type=int, default=365, help="validity of every certificate (default %(default)s)")
    p.add_argument("--san", action="append", default=[], metavar="NAME",
                   help="extra host name or IP address every certificate names (repeatable), e.g. the robot PC")
    p.add_argument("--force", action="store_true", help="replace the keys already in --out")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    try:
        if not 1 <= args.days <= 3650:
            raise ConfigError(f"--days {args.days} outside [1, 3650]")
        files = init(Path(args.out), args.days, tuple(args.san), args.force)
    except (ConfigError, OSError) as exc:
        log.error("%s", exc)
        return 2
    for f in files:
        print(f)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
