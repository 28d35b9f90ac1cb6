"""Credentials and Zenoh configurations for a secure rgx team. This module only writes files
(it never imports zenoh).

:func:`make_secure_setup` writes into a new folder: a certificate authority, a TLS certificate
for the router, one client certificate per identity (mutual TLS), a random password per
identity, and one JSON5 Zenoh configuration per identity:

- ``router.json5``: TLS-only listening, client certificates required (mTLS), the
  user/password dictionary and the access-control rules below;
- ``sim.json5``, ``center.json5``, ``team.json5`` (the supervising ``rgx team`` process and
  the CLI commands) and ``<robot>.json5`` for each robot's client.

A session can open only with a certificate signed by the team's CA *and* the right
password, and only if it trusts the CA for the router's certificate. At the router, an
identity's subject is its username *and* its certificate's common name (both are the
identity's name), so mixing one identity's certificate with another's password grants
nothing. Everything is denied unless :data:`ROLE_GRANTS`, :data:`ROBOT_GRANT` or
:data:`EVERYONE` allows it (Zenoh ``access_control``, ``default_permission: "deny"``,
checked on what the router receives); an explicit deny wins over an allow. A denied
message or declaration is dropped silently at the router.

Each generated configuration is a ``//`` comment header followed by plain JSON (valid JSON5)
and composes with :class:`rgx.transport.bus.ZenohConfig`: ``ZenohConfig(config_file=...)`` keeps the
TLS, authentication and access-control sections and only writes the mode, endpoints, lease,
scouting and queue settings over them. Every file names its certificates by absolute path.

``python -m rgx.transport.secure FOLDER --robots r1,r2 --port 7447 --host 192.168.1.10`` writes the
same files for a deployment on several machines (see deploy/README.md).
"""

from __future__ import annotations

import argparse
import datetime as dt
import ipaddress
import json
import os
import secrets
import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType
from typing import Any, Final

from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

from rgx.protocol import valid_robot_id

ROLES: Final = ("sim", "center", "team")
"""The identities besides the robots: the simulator (every robot's body), the center, and
the supervising team process with the CLI commands."""

RESERVED: Final = (*ROLES, "router")
"""Names that cannot be robot ids in a secure setup (they name identities or files)."""


@dataclass(frozen=True)
class Grant:
    """What one identity may send through the router, as Zenoh key expressions.

    ``put``: keys it may publish on; ``subscribe``: key expressions it may subscribe to (a
    subscription is accepted only if its key expression is *included* in one of these, so a
    grant of ``maps/*`` accepts ``maps/r1`` and ``maps/*`` but not ``**``); ``tokens``:
    liveliness tokens it may hold; ``deny_put``: keys it may never publish on (nor answer
    queries on), even where ``put`` or ``serve`` would allow them; ``serve``: keys whose
    queries it may answer (a map's sender answers with the whole map); ``ask``: keys it
    may query. In :data:`ROBOT_GRANT`, ``{robot}`` stands for the robot id.
    """

    put: tuple[str, ...] = ()
    subscribe: tuple[str, ...] = ()
    tokens: tuple[str, ...] = ()
    deny_put: tuple[str, ...] = ()
    serve: tuple[str, ...] = ()
    ask: tuple[str, ...] = ()

    def for_robot(self, robot: str) -> Grant:
        def fill(keys: tuple[str, ...]) -> tuple[str, ...]:
            return tuple(k.format(robot=robot) for k in keys)

        return Grant(
            fill(self.put), fill(self.subscribe), fill(self.tokens), fill(self.deny_put),
            fill(self.serve), fill(self.ask),
        )  # fmt: skip


ROBOT_GRANT: Final = Grant(
    # Its own reports, and what a real robot's body would publish about itself.
    put=(
        "progress/{robot}",
        "nav/goal/{robot}",
        "pose/{robot}",
        "maps/{robot}",
        "nav/result/{robot}",
    ),
    subscribe=(
        "subtask/{robot}",
        "maps/*",  # the merged map (maps/global) and every robot's local map
        "pose/*",
        "nav/goal/*",
        "nav/result/{robot}",
        "cmd",
        "clock",
    ),
    tokens=("alive/client/{robot}",),
    serve=("maps/{robot}",),  # a real robot's body sends its own map
    ask=("maps/*",),
)
"""The grant of each robot's client (identity = the robot id, e.g. ``r1``)."""

ROLE_GRANTS: Final[Mapping[str, Grant]] = MappingProxyType(
    {
        "sim": Grant(
            # The simulator stands in for every robot's body and sensors.
            put=("clock", "pose/*", "maps/*", "nav/result/*"),
            deny_put=("maps/global",),  # only the center publishes the merged map
            subscribe=("nav/goal/*", "cmd", "maps/global"),
            tokens=("alive/sim",),
            serve=("maps/*",),
            ask=("maps/global",),
        ),
        "center": Grant(
            put=("subtask/*", "maps/global", "status/center", "log/center"),
            subscribe=("maps/*", "pose/*", "progress/*", "cmd", "clock"),
            tokens=("alive/center",),
            serve=("maps/global",),
            ask=("maps/*",),
        ),
        "team": Grant(put=("cmd",), subscribe=("**",), tokens=("alive/team",), ask=("maps/*",)),
    }
)
"""The grants of the identities that are not robots."""

EVERYONE: Final = ("alive/**",)
"""Every identity may watch liveliness tokens here (and ask for the current ones)."""

_ALL_MESSAGES: Final = (
    "put",
    "delete",
    "declare_subscriber",
    "declare_queryable",
    "query",
    "reply",
    "liveliness_token",
    "declare_liveliness_subscriber",
    "liveliness_query",
)


_SERVE: Final = ("declare_queryable", "reply")


def permissions(robots: Sequence[str]) -> dict[str, Grant]:
    """Every identity's grant for a team of ``robots`` (identity name -> grant)."""
    table = dict(ROLE_GRANTS)
    for robot in robots:
        table[robot] = ROBOT_GRANT.for_robot(robot)
    return table


def access_control(table: Mapping[str, Grant]) -> dict[str, Any]:
    """The router's Zenoh ``access_control`` section enforcing ``table``.

    Checks are on what the router receives (``ingress``); what it forwards (``egress``) is
    allowed, since a session only receives what its accepted subscriptions select.
    """
    ids = list(table)
    rules: list[dict[str, Any]] = [
        _rule("everyone: forward", "allow", "egress", _ALL_MESSAGES, ["**"]),
        _rule(
            "everyone: watch liveliness",
            "allow",
            "ingress",
            ("declare_liveliness_subscriber", "liveliness_query"),
            EVERYONE,
        ),
    ]
    policies: list[dict[str, Any]] = [
        {"id": "everyone", "rules": [r["id"] for r in rules], "subjects": ids}
    ]
    for who, grant in table.items():
        mine = [
            _rule(f"{who}: put", "allow", "ingress", ("put",), grant.put),
            _rule(f"{who}: deny put", "deny", "ingress", ("put",), grant.deny_put),
            _rule(
                f"{who}: subscribe", "allow", "ingress", ("declare_subscriber",), grant.subscribe
            ),
            _rule(f"{who}: token", "allow", "ingress", ("liveliness_token",), grant.tokens),
            _rule(f"{who}: serve", "allow", "ingress", _SERVE, grant.serve),
            _rule(f"{who}: deny serve", "deny", "ingress", _SERVE, grant.deny_put),
            _rule(f"{who}: ask", "allow", "ingress", ("query",), grant.ask),
        ]
        mine = [r for r in mine if r["key_exprs"]]  # Zenoh refuses a rule without keys
        rules += mine
        policies.append({"id": who, "rules": [r["id"] for r in mine], "subjects": [who]})
    subjects = [{"id": who, "usernames": [who], "cert_common_names": [who]} for who in ids]
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    }


def _rule(
    rule_id: str, permission: str, flow: str, messages: Sequence[str], keys: Sequence[str]
) -> dict[str, Any]:
    return {
        "id": rule_id,
        "permission": permission,
        "flows": [flow],
        "messages": list(messages),
        "key_exprs": list(keys),
    }


@dataclass(frozen=True)
class SecureSetup:
    """The files :func:`make_secure_setup` wrote."""

    folder: Path
    endpoint: str
    """Where the router listens and every other process connects: ``tls/127.0.0.1:PORT``."""
    router_config: Path
    ca_certificate: Path
    identities: tuple[str, ...]
    """``sim``, ``center``, ``team``, then the robot ids."""

    def config_for(self, identity: str) -> Path:
        """The Zenoh configuration of ``identity`` (KeyError if there is none)."""
        if identity not in self.identities:
            raise KeyError(f"no identity {identity!r} in {self.folder} ({self.identities})")
        return self.folder / f"{identity}.json5"


def make_secure_setup(
    folder: Path,
    robots: Sequence[str],
    port: int,
    host: str = "127.0.0.1",
    *,
    valid_days: int = 30,
) -> SecureSetup:
    """Write fresh credentials and Zenoh configurations for a team into ``folder``.

    ``folder`` must be new or empty (it is created with mode 0700); private keys, the
    password dictionary and the identity configurations (they hold passwords) get mode
    0600. ``host`` is the router's address as the other processes reach it: the router
    listens on ``tls/{host}:{port}`` and its certificate names ``host``, ``localhost`` and
    ``127.0.0.1``. The CA's private key is not kept: to add a robot, make a new setup.
    ValueError for a bad robot id, port or host.
    """
    robots = list(robots)
    bad = [r for r in robots if not valid_robot_id(r) or r in RESERVED]
    if bad or len(set(robots)) != len(robots):
        raise ValueError(
            f"robot ids must be unique valid ids other than {', '.join(RESERVED)}: {robots}"
        )
    if not 1 <= port <= 65535:
        raise ValueError(f"port must be in 1..65535, not {port}")
    if not host or any(c in host for c in "/[]#? "):
        raise ValueError(f"host {host!r} must be a host name or an IP address")
    if valid_days < 1:
        raise ValueError(f"valid_days must be >= 1, not {valid_days}")
    folder = Path(folder).resolve()
    if folder.exists() and (not folder.is_dir() or any(folder.iterdir())):
        raise FileExistsError(f"{folder} exists and is not an empty folder")
    folder.mkdir(mode=0o700, parents=True, exist_ok=True)

    identities = (*ROLES, *robots)
    table = permissions(robots)
    endpoint = f"tls/{_bracketed(host)}:{port}"
    ca = _Authority(valid_days)
    ca_pem = folder / "ca.pem"
    _write(ca_pem, ca.cert_pem(), secret=False)

    router_names = ["localhost", "127.0.0.1", host]
    cert, key = ca.issue("router", server_names=router_names)
    router_cert, router_key = folder / "router.pem", folder / "router-key.pem"
    _write(router_cert, cert, secret=False)
    _write(router_key, key, secret=True)

    passwords = {who: secrets.token_urlsafe(24) for who in identities}
    users = folder / "users.txt"
    _write(users, "".join(f"{u}:{p}\n" for u, p in passwords.items()).encode(), secret=True)

    router = router_config(endpoint, router_cert, router_key, ca_pem, users, table)
    router_path = folder / "router.json5"
    _write(router_path, _json5(router, "the router of a secure rgx team"), secret=False)

    for who in identities:
        cert, key = ca.issue(who)
        cert_path, key_path = folder / f"{who}.pem", folder / f"{who}-key.pem"
        _write(cert_path, cert, secret=False)
        _write(key_path, key, secret=True)
        conf = client_config(endpoint, ca_pem, cert_path, key_path, who, passwords[who])
        what = f"identity {who!r} of a secure rgx team; holds its password: keep it private"
        _write(folder / f"{who}.json5", _json5(conf, what), secret=True)

    return SecureSetup(folder, endpoint, router_path, ca_pem, identities)


def router_config(
    endpoint: str,
    cert: Path,
    key: Path,
    ca_pem: Path,
    users: Path,
    table: Mapping[str, Grant],
) -> dict[str, Any]:
    """The router's Zenoh configuration: TLS only, with client certificates checked
    against the CA (mTLS), user names and passwords from ``users``, and the access rules
    of ``table`` (see :func:`permissions`)."""
    return {
        "mode": "router",
        "listen": {"endpoints": [endpoint]},
        "scouting": {"multicast": {"enabled": False}},
        "transport": {
            "link": {
                "protocols": ["tls"],  # a --listen tcp/... fails instead of opening plain TCP
                "tls": {
                    "listen_certificate": str(cert),
                    "listen_private_key": str(key),
                    "root_ca_certificate": str(ca_pem),  # verifies the client certificates
                    "enable_mtls": True,
                },
            },
            "auth": {"usrpwd": {"dictionary_file": str(users)}},
        },
        "access_control": access_control(table),
    }


def client_config(
    endpoint: str, ca: Path, cert: Path, key: Path, user: str, password: str
) -> dict[str, Any]:
    """The Zenoh configuration of a client session of one identity."""
    return {
        "mode": "client",
        "connect": {"endpoints": [endpoint]},
        "scouting": {"multicast": {"enabled": False}},
        "transport": {
            "link": {
                "protocols": ["tls"],
                "tls": {
                    "root_ca_certificate": str(ca),  # the only CA trusted for the router
                    "verify_name_on_connect": True,
                    "enable_mtls": True,
                    "connect_certificate": str(cert),
                    "connect_private_key": str(key),
                },
            },
            "auth": {"usrpwd": {"user": user, "password": password}},
        },
    }


class _Authority:
    """A throwaway self-signed CA that issues ECDSA P-256 certificates."""

    def __init__(self, valid_days: int) -> None:
        self.now = dt.datetime.now(dt.UTC)
        self.until = self.now + dt.timedelta(days=valid_days)
        self.key = ec.generate_private_key(ec.SECP256R1())
        name = _name(f"rgx team CA {secrets.token_hex(4)}")
        self.cert = (
            self._builder(name, self.key.public_key())
            .issuer_name(name)
            .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
            .add_extension(_key_usage(ca=True), critical=True)
            .add_extension(
                x509.SubjectKeyIdentifier.from_public_key(self.key.public_key()), critical=False
            )
            .sign(self.key, hashes.SHA256())
        )

    def _builder(
        self, subject: x509.Name, public: ec.EllipticCurvePublicKey
    ) -> x509.CertificateBuilder:
        return (
            x509.CertificateBuilder()
            .subject_name(subject)
            .public_key(public)
            .serial_number(x509.random_serial_number())
            .not_valid_before(self.now - dt.timedelta(minutes=5))  # some clock skew
            .not_valid_after(self.until)
        )

    def cert_pem(self) -> bytes:
        return self.cert.public_bytes(serialization.Encoding.PEM)

    def issue(self, common_name: str, server_names: Sequence[str] = ()) -> tuple[bytes, bytes]:
        """(certificate PEM, private key PEM): a server certificate for ``server_names``, or
        a client certificate whose common name is ``common_name``."""
        key = ec.generate_private_key(ec.SECP256R1())
        usage = ExtendedKeyUsageOID.SERVER_AUTH if server_names else ExtendedKeyUsageOID.CLIENT_AUTH
        names = [_general_name(n) for n in dict.fromkeys(server_names or [common_name])]
        cert = (
            self._builder(_name(common_name), key.public_key())
            .issuer_name(self.cert.subject)
            .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
            .add_extension(_key_usage(ca=False), critical=True)
            .add_extension(x509.ExtendedKeyUsage([usage]), critical=False)
            .add_extension(x509.SubjectAlternativeName(names), critical=False)
            .add_extension(
                x509.AuthorityKeyIdentifier.from_issuer_public_key(self.key.public_key()),
                critical=False,
            )
            .sign(self.key, hashes.SHA256())
        )
        key_pem = key.private_bytes(
            serialization.Encoding.PEM,
            serialization.PrivateFormat.PKCS8,
            serialization.NoEncryption(),
        )
        return cert.public_bytes(serialization.Encoding.PEM), key_pem


def _name(common_name: str) -> x509.Name:
    return x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, common_name)])


def _key_usage(*, ca: bool) -> x509.KeyUsage:
    return x509.KeyUsage(
        digital_signature=True,
        content_commitment=False,
        key_encipherment=False,
        data_encipherment=False,
        key_agreement=False,
        key_cert_sign=ca,
        crl_sign=ca,
        encipher_only=False,
        decipher_only=False,
    )


def _general_name(name: str) -> x509.GeneralName:
    try:
        return x509.IPAddress(ipaddress.ip_address(name))
    except ValueError:
        return x509.DNSName(name)


def _bracketed(host: str) -> str:
    """``host`` as it appears in an endpoint (an IPv6 address in brackets)."""
    try:
        return f"[{host}]" if ipaddress.ip_address(host).version == 6 else host
    except ValueError:
        return host


def _json5(conf: Mapping[str, Any], what: str) -> bytes:
    header = (
        f"// Zenoh configuration: {what}.\n"
        "// Written by rgx.transport.secure; see deploy/README.md.\n"
    )
    return (header + json.dumps(conf, indent=2) + "\n").encode()


def _write(path: Path, data: bytes, *, secret: bool) -> None:
    """Create ``path`` (it must not exist) with mode 0600 if ``secret``, else 0644; a secret
    is never readable by others, not even while it is written."""
    mode = 0o600 if secret else 0o644
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, mode)
    with os.fdopen(fd, "wb") as fh:
        fh.write(data)


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m rgx.transport.secure``: write a secure setup and say which process gets what."""
    parser = argparse.ArgumentParser(
        prog="python -m rgx.transport.secure",
        description="Write TLS credentials and Zenoh configs.",
    )
    parser.add_argument("folder", type=Path, help="new (or empty) folder for the files")
    parser.add_argument(
        "--robots", required=True, help="robot ids (r1,r2,...) or a count N for r1..rN"
    )
    parser.add_argument("--port", type=int, default=7447)
    parser.add_argument("--host", default="127.0.0.1", help="the router's address")
    parser.add_argument("--valid-days", type=int, default=365)
    args = parser.parse_args(argv)
    spec = str(args.robots).strip()
    robots = (
        [f"r{i + 1}" for i in range(int(spec))]
        if spec.isdigit()
        else [r.strip() for r in spec.split(",") if r.strip()]
    )
    try:
        setup = make_secure_setup(
            args.folder, robots, args.port, args.host, valid_days=args.valid_days
        )
    except (ValueError, OSError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    ep = setup.endpoint
    print(f"wrote {setup.folder}")
    print(f"rgx router --listen {ep} --zenoh-config {setup.router_config}")
    for who in setup.identities:
        cmd = {"sim": "sim", "center": "center", "team": "stop"}.get(who, f"client --robot {who}")
        print(f"rgx {cmd} --connect {ep} --zenoh-config {setup.config_for(who)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
