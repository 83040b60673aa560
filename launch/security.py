"""Login, access control and TLS for a swarm's Zenoh router and its clients.

Three layers, each optional, all enforced by the router (clients cannot bypass them):

* **Login** (``--secure``): every process logs in with its own user name and a random password
  (``transport/auth/usrpwd``).  A client without a valid login cannot connect at all.
* **Access control** (``--secure``): the router drops, silently, every message a principal is not allowed
  to send.  A robot may publish (and answer queries) only under ``swarm/<swarm>/robot/<id>/**`` and hold only
  the liveliness token ``swarm/<swarm>/alive/<id>``; only the operator and the dashboard may publish
  ``swarm/<swarm>/control/**``; only the clock (the launcher) may publish ``swarm/<swarm>/clock``; every
  logged-in principal may subscribe to ``swarm/<swarm>/**``, query it (a robot's past) and query liveliness.
  Nothing outside ``swarm/<swarm>/**`` is routed.
* **TLS** (``--tls``): the router listens on ``tls/<host>:<port>`` with a certificate signed by a CA of the run
  (or the user's own certificate, key and CA); clients trust only that CA.  Passwords then never cross the
  network in clear.

Files (all written mode 0600 in folders of mode 0700):

* ``<run_dir>/secrets/router_users.txt``: the router's dictionary, ``user:password`` a line.  It holds every
  password: it stays on the router's host.
* ``<run_dir>/secrets/<principal>.json5``: one principal's login as a standard Zenoh JSON5 config fragment;
  copy it only to the host that runs that principal.  It can be given as ``--zenoh-config`` as it is.
* ``<run_dir>/tls/ca.pem`` (public, copy to every host), ``server.pem`` and ``server.key`` (router host only).

Certificates are made with the ``cryptography`` package rather than the ``openssl`` command: it needs no
program on the PATH, behaves the same on every platform and OpenSSL/LibreSSL version (subjectAltName,
key usages), and writes the private key straight into a file of mode 0600 instead of under the umask.
"""

from __future__ import annotations

import datetime
import ipaddress
import json
import os
import re
import secrets
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

DASHBOARD = "dashboard"
OPERATOR = "operator"
CLOCK = "clock"
SERVICE_PRINCIPALS = (DASHBOARD, OPERATOR, CLOCK)

DICTIONARY_NAME = "router_users.txt"
SECRETS_DIR = "secrets"
TLS_DIR = "tls"

# A user name goes into the router's ``user:password`` file and into key expressions: keep it plain.
_NAME_RE = re.compile(r"^[A-Za-z0-9_.-]{1,64}$")


class SecurityError(ValueError):
    """A bad principal name, an unreadable or missing credential or certificate file."""


# --- files --------------------------------------------------------------------------------------------


def _private_dir(path: Path) -> Path:
    path.mkdir(mode=0o700, parents=True, exist_ok=True)
    os.chmod(path, 0o700)  # mkdir's mode is reduced by the umask, and an existing folder keeps its own
    return path


def _write_private(path: Path, data: bytes) -> Path:
    """Write ``data`` to ``path`` readable by the owner only; the file never exists with wider rights."""
    tmp = path.with_name(f".{path.name}.{secrets.token_hex(4)}.tmp")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    try:
        os.fchmod(fd, 0o600)
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return path


def _check_name(name: str) -> str:
    if not isinstance(name, str) or not _NAME_RE.match(name):
        raise SecurityError(f"principal name {name!r}: use 1-64 letters, digits, '_', '-' or '.'")
    return name


# --- credentials --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Credentials:
    """The logins of one run: ``passwords`` maps each principal (robot id or a service) to its password."""

    swarm: str
    robots: tuple[str, ...]
    secrets_dir: Path
    dictionary_file: Path
    client_files: dict[str, Path]
    passwords: dict[str, str] = field(repr=False)

    @property
    def principals(self) -> tuple[str, ...]:
        return (*self.robots, *SERVICE_PRINCIPALS)

    def password(self, principal: str) -> str:
        try:
            return self.passwords[principal]
        except KeyError:
            raise SecurityError(f"no credential for {principal!r}") from None


def _client_file_text(principal: str, password: str) -> str:
    doc = {"transport": {"auth": {"usrpwd": {"user": principal, "password": password}}}}
    return f"// Zenoh login of {principal!r}: keep it secret, on the host that runs it only.\n" + json.dumps(
        doc, indent=2
    )


def make_credentials(run_dir: Path, swarm: str, robot_ids: list[str]) -> Credentials:
    """Make a fresh random password for each robot, the dashboard, the operator and the clock.

    Writes the router's dictionary and one client file per principal under ``run_dir/secrets/`` (replacing
    those of an earlier run, so old passwords stop working once the router restarts).
    """
    _check_name(swarm)
    robots = tuple(_check_name(r) for r in robot_ids)
    if len(set(robots)) != len(robots):
        raise SecurityError("robot ids must be unique")
    clash = set(robots) & set(SERVICE_PRINCIPALS)
    if clash:
        raise SecurityError(f"robot ids {sorted(clash)} are reserved for the services {SERVICE_PRINCIPALS}")
    sdir = _private_dir(Path(run_dir) / SECRETS_DIR)
    passwords = {p: secrets.token_urlsafe(24) for p in (*robots, *SERVICE_PRINCIPALS)}  # no ':' in urlsafe
    dictionary = _write_private(sdir / DICTIONARY_NAME, "".join(f"{u}:{pw}\n" for u, pw in passwords.items()).encode())
    files = {p: _write_private(sdir / f"{p}.json5", _client_file_text(p, pw).encode()) for p, pw in passwords.items()}
    return Credentials(
        swarm=swarm,
        robots=robots,
        secrets_dir=sdir,
        dictionary_file=dictionary,
        client_files=files,
        passwords=passwords,
    )


def load_credentials(secrets_dir: Path, swarm: str) -> Credentials:
    """Read back the credentials made by ``make_credentials`` (on the router's host: needs the dictionary)."""
    sdir = Path(secrets_dir)
    dictionary = sdir / DICTIONARY_NAME
    try:
        lines = dictionary.read_text().splitlines()
    except OSError as exc:
        raise SecurityError(f"cannot read the router's user file {dictionary}: {exc.strerror}") from None
    passwords: dict[str, str] = {}
    for line in lines:
        if line.strip():
            user, sep, pw = line.partition(":")
            if not sep:
                raise SecurityError(f"{dictionary}: a line without 'user:password'")
            passwords[_check_name(user)] = pw
    missing = [s for s in SERVICE_PRINCIPALS if s not in passwords]
    if missing:
        raise SecurityError(f"{dictionary}: no user {missing}")
    robots = tuple(u for u in passwords if u not in SERVICE_PRINCIPALS)
    files = {p: sdir / f"{p}.json5" for p in passwords}
    return Credentials(swarm, robots, sdir, dictionary, files, passwords)


def client_security_extra(creds: Credentials, principal: str) -> dict[str, Any]:
    """The ``extra=`` values for ``client_config`` of one principal: its login."""
    return {"transport/auth/usrpwd/user": principal, "transport/auth/usrpwd/password": creds.password(principal)}


def client_extra_from_file(path: Path) -> dict[str, Any]:
    """The login ``extra=`` values read from one principal's ``<principal>.json5`` (on a robot's own host)."""
    import zenoh

    if not Path(path).is_file():
        raise SecurityError(f"no credential file {path}")
    try:
        cfg = zenoh.Config.from_file(str(path))
        user = json.loads(cfg.get_json("transport/auth/usrpwd/user"))
        password = json.loads(cfg.get_json("transport/auth/usrpwd/password"))
    except Exception:  # zenoh raises its own error type for unreadable or malformed files
        raise SecurityError(f"{path} is not a readable Zenoh config with a login") from None
    if not isinstance(user, str) or not isinstance(password, str):
        raise SecurityError(f"{path} has no transport/auth/usrpwd user and password")
    out: dict[str, Any] = {"transport/auth/usrpwd/user": _check_name(user), "transport/auth/usrpwd/password": password}
    # A file of write_client_file also carries the CA that the client must trust: keep it.
    for name in ("root_ca_certificate", "root_ca_certificate_base64"):
        value = json.loads(cfg.get_json(f"transport/link/tls/{name}"))
        if isinstance(value, str) and value:
            if name == "root_ca_certificate" and not Path(value).is_absolute():
                value = str(Path(path).resolve().parent / value)  # relative to the file, not to the cwd
            out[f"transport/link/tls/{name}"] = value
    return out


def add_client_options(p: Any) -> None:
    """``--credentials FILE`` and ``--tls-ca FILE`` of every client command (robot, clock, ``swarm fault``)."""
    p.add_argument("--credentials", type=Path, metavar="FILE",
                   help="this process's login: a principal's <principal>.json5 of a secured run "
                   "(RUN/secrets/ or RUN/hosts/; a hosts/ file also carries the CA)")
    p.add_argument("--tls-ca", type=Path, metavar="FILE",
                   help="trust this CA certificate (PEM) when connecting to a tls/... router")


def client_options_extra(credentials: Path | None, tls_ca: Path | None, principals: Sequence[str] = (),
                         zenoh_config: Path | None = None, robots: Sequence[str] = ()) -> dict[str, Any]:
    """The ``extra=`` values of ``--credentials`` and ``--tls-ca`` (empty when neither is given). A login not
    among ``principals`` (when given) is refused: the router would drop, silently, everything sent under it.
    A ``--zenoh-config`` file may carry a login too (a hosts/ file is a complete client config): when no
    ``--credentials`` replaces it, it is refused if it is another process's of the swarm (a service's, or one of
    ``robots``, the swarm's robot ids where known); any other login is the user's own router's to judge."""
    out: dict[str, Any] = {}
    if credentials is not None:
        out.update(client_extra_from_file(credentials))
        _check_login(f"--credentials {credentials}", out["transport/auth/usrpwd/user"], principals)
    elif zenoh_config is not None and principals:
        from launch.zenoh_config import load_config_file

        user = json.loads(load_config_file(zenoh_config).get_json("transport/auth/usrpwd/user"))
        if user in (*robots, *SERVICE_PRINCIPALS):
            _check_login(f"--zenoh-config {zenoh_config}", str(user), principals)
    if tls_ca is not None:
        TlsFiles.from_paths(tls_ca)  # readable PEM, or a clear error
        # A PEM key or request would pass Zenoh's loading and fail the handshake, which reads as a refused login.
        pem_certificate(Path(tls_ca), "--tls-ca ")
        # It replaces the CA a hosts/ file carries: Zenoh refuses a config with both keys.
        for name in ("root_ca_certificate", "root_ca_certificate_base64"):
            out.pop(f"transport/link/tls/{name}", None)
        out.update(client_tls_extra(tls_ca))
    return out


def _check_login(source: str, user: str, principals: Sequence[str]) -> None:
    if principals and user not in principals:
        whose = " or ".join(f'"{p}"' for p in principals)
        raise SecurityError(f'{source}: the login of "{user}", not of {whose}: the router would drop everything '
                            "this process sends")


def write_client_file(
    creds: Credentials,
    principal: str,
    out: Path,
    connect: Sequence[str] = (),
    tls: TlsFiles | Path | str | None = None,
) -> Path:
    """Write one self-contained client config for another host: the principal's login, the router endpoints
    and (if given) the CA certificate inline, so that this one file (mode 0600) is all that host needs.

    Use it as ``--zenoh-config FILE``; a ``--connect`` given on the command line still wins over its endpoints.
    """
    import base64

    doc: dict[str, Any] = {
        "mode": "client",
        "transport": {"auth": {"usrpwd": {"user": principal, "password": creds.password(principal)}}},
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
    }
    if connect:
        doc["connect"] = {"endpoints": list(connect)}
    if tls is not None:
        ca = tls.ca_certificate if isinstance(tls, TlsFiles) else Path(tls)
        try:
            pem = ca.read_bytes()
        except OSError as exc:
            raise SecurityError(f"cannot read the CA certificate {ca}: {exc.strerror}") from None
        # Zenoh takes the base64 of the PEM text here (not of the DER).
        doc["transport"]["link"] = {"tls": {"root_ca_certificate_base64": base64.b64encode(pem).decode()}}
    head = f"// Zenoh client config of {principal!r} for swarm {creds.swarm!r}: secret, for its own host only.\n"
    out = Path(out)
    _private_dir(out.parent)
    return _write_private(out, (head + json.dumps(doc, indent=2) + "\n").encode())


# --- access control -----------------------------------------------------------------------------------


def _rule(rid: str, flows: Sequence[str], messages: Sequence[str], key_exprs: Sequence[str]) -> dict[str, Any]:
    return {
        "id": rid,
        "permission": "allow",
        "flows": list(flows),
        "messages": list(messages),
        "key_exprs": list(key_exprs),
    }


def access_control(swarm: str, robots: Iterable[str]) -> dict[str, Any]:
    """The router's ``access_control`` section (default deny) for a swarm of ``robots``."""
    _check_name(swarm)
    robots = [_check_name(r) for r in robots]
    root = f"swarm/{swarm}"
    everyone = [*robots, *SERVICE_PRINCIPALS]
    rules = [
        # Reading is open to every logged-in principal.  Under "deny" the router must also be allowed to
        # deliver (egress) the samples and liveliness tokens, or no subscriber ever receives anything.
        _rule(
            "read",
            ["ingress", "egress"],
            ["declare_subscriber", "declare_liveliness_subscriber", "liveliness_query", "query"],
            [f"{root}/**"],
        ),
        _rule("deliver", ["egress"], ["put", "delete", "liveliness_token", "reply"], [f"{root}/**"]),
        _rule("control", ["ingress"], ["put", "delete"], [f"{root}/control/**"]),
        _rule("clock", ["ingress"], ["put", "delete"], [f"{root}/clock"]),
    ]
    subjects = [
        {"id": "everyone", "usernames": everyone},
        {"id": "commanders", "usernames": [OPERATOR, DASHBOARD]},
        {"id": "clock", "usernames": [CLOCK]},
    ]
    policies = [
        {"rules": ["read", "deliver"], "subjects": ["everyone"]},
        {"rules": ["control"], "subjects": ["commanders"]},
        {"rules": ["clock"], "subjects": ["clock"]},
    ]
    for r in robots:
        # Its poses, status and progress, and the answers to a grandchild's query of its past.
        rules.append(_rule(f"own:{r}", ["ingress"], ["put", "delete", "declare_queryable", "reply"],
                           [f"{root}/robot/{r}/**"]))
        rules.append(_rule(f"alive:{r}", ["ingress"], ["liveliness_token"], [f"{root}/alive/{r}"]))
        subjects.append({"id": f"robot:{r}", "usernames": [r]})
        policies.append({"rules": [f"own:{r}", f"alive:{r}"], "subjects": [f"robot:{r}"]})
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    }


def write_router_extra(run_dir: Path, extra: dict[str, Any]) -> Path:
    """``extra`` as the JSON file of ``python -m launch.router --extra``, private: ``run_dir/secrets/router.json``."""
    sdir = _private_dir(Path(run_dir) / SECRETS_DIR)
    return _write_private(sdir / "router.json", (json.dumps(extra, indent=1) + "\n").encode())


def router_security_config(creds: Credentials, swarm: str) -> dict[str, Any]:
    """The ``extra=`` values for ``router_config``: login against the dictionary, and the access rules."""
    return {
        "transport/auth/usrpwd/dictionary_file": str(Path(creds.dictionary_file).absolute()),
        "access_control": access_control(swarm, creds.robots),
    }


# --- TLS ----------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class TlsFiles:
    """PEM files: the CA that clients trust, and the router's certificate and private key."""

    ca_certificate: Path
    certificate: Path | None = None
    private_key: Path | None = None

    @classmethod
    def from_paths(
        cls, ca_certificate: Path | str, certificate: Path | str | None = None, private_key: Path | str | None = None
    ) -> TlsFiles:
        """The user's own files (a client needs the CA only; a router also needs its certificate and key)."""
        paths = [Path(ca_certificate), *(Path(p) for p in (certificate, private_key) if p is not None)]
        if (certificate is None) != (private_key is None):
            raise SecurityError("give both the certificate and its private key, or neither")
        for p in paths:
            try:
                head = p.read_bytes()[:4096]
            except OSError as exc:
                raise SecurityError(f"cannot read the TLS file {p}: {exc.strerror}") from None
            if b"-----BEGIN " not in head:
                raise SecurityError(f"{p} is not a PEM file")
        return cls(
            Path(ca_certificate),
            None if certificate is None else Path(certificate),
            None if private_key is None else Path(private_key),
        )


def pem_certificate(path: Path, option: str = "") -> Any:
    """The X.509 certificate in the PEM file ``path``, or SecurityError naming the file (after ``option``)."""
    from cryptography import x509

    try:
        return x509.load_pem_x509_certificate(path.read_bytes())
    except (OSError, ValueError):
        raise SecurityError(f"{option}{path} is not a PEM certificate") from None


def check_router_tls(tls: TlsFiles, hosts: Sequence[str]) -> None:
    """The user's own router certificate, checked before the router starts, as clients will check it: issued by
    the CA, valid now, naming every host clients connect to, and matching its key. A failure is one line naming
    the file; Zenoh would only say that no client could connect."""
    from cryptography import x509
    from cryptography.hazmat.primitives import serialization

    assert tls.certificate is not None and tls.private_key is not None
    ca, cert = pem_certificate(tls.ca_certificate), pem_certificate(tls.certificate)
    try:
        cert.verify_directly_issued_by(ca)
    except Exception:  # ValueError, TypeError or InvalidSignature: not this CA's
        raise SecurityError(f"{tls.certificate} is not signed by the CA {tls.ca_certificate}: clients that trust "
                            "that CA would refuse the router") from None
    now = datetime.datetime.now(datetime.UTC)
    for path, c in ((tls.certificate, cert), (tls.ca_certificate, ca)):
        if not c.not_valid_before_utc <= now <= c.not_valid_after_utc:
            raise SecurityError(f"{path} is valid from {c.not_valid_before_utc:%Y-%m-%d %H:%M} to "
                                f"{c.not_valid_after_utc:%Y-%m-%d %H:%M} UTC, not now")
    try:
        names = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
        named = {str(ip) for ip in names.get_values_for_type(x509.IPAddress)} | set(
            names.get_values_for_type(x509.DNSName))
    except x509.ExtensionNotFound:
        named = set()
    missing = [h for h in hosts if h not in named]
    if missing:
        raise SecurityError(f"{tls.certificate} does not name {', '.join(missing)} (it names "
                            f"{', '.join(sorted(named)) or 'no host'}): clients connecting there would refuse it")
    try:
        key = serialization.load_pem_private_key(tls.private_key.read_bytes(), password=None)
    except (OSError, ValueError, TypeError):
        raise SecurityError(f"{tls.private_key} is not an unencrypted PEM private key") from None
    pub = serialization.PublicFormat.SubjectPublicKeyInfo
    if key.public_key().public_bytes(serialization.Encoding.PEM, pub) != \
            cert.public_key().public_bytes(serialization.Encoding.PEM, pub):
        raise SecurityError(f"{tls.private_key} is not the key of {tls.certificate}")


def _key_usage(ca: bool) -> Any:
    """Signing only; a CA also signs certificates and revocation lists."""
    from cryptography import x509

    return x509.KeyUsage(
        digital_signature=True, key_cert_sign=ca, crl_sign=ca, content_commitment=False, key_encipherment=False,
        data_encipherment=False, key_agreement=False, encipher_only=False, decipher_only=False,
    )


def make_tls(
    run_dir: Path, hosts: Sequence[str] = ("127.0.0.1", "localhost"), days: int = 30, name: str = "swarm"
) -> TlsFiles:
    """Make a CA and a router certificate valid for ``hosts`` (IP addresses or DNS names) under ``run_dir/tls/``.

    The CA's private key is not kept: make a new set (and copy the new ``ca.pem``) to add a host.
    """
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

    if not hosts:
        raise SecurityError("make_tls needs at least one host name or address")
    sans: list[x509.GeneralName] = []
    for h in hosts:
        try:
            sans.append(x509.IPAddress(ipaddress.ip_address(h)))
        except ValueError:
            sans.append(x509.DNSName(h))
    now = datetime.datetime.now(datetime.UTC)
    start, end = now - datetime.timedelta(minutes=5), now + datetime.timedelta(days=days)

    ca_key = ec.generate_private_key(ec.SECP256R1())
    ca_name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, f"{name} run CA")])
    ca_ski = x509.SubjectKeyIdentifier.from_public_key(ca_key.public_key())
    ca_cert = (
        x509.CertificateBuilder()
        .subject_name(ca_name)
        .issuer_name(ca_name)
        .public_key(ca_key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(start)
        .not_valid_after(end)
        .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
        .add_extension(_key_usage(ca=True), critical=True)
        .add_extension(ca_ski, critical=False)
        .sign(ca_key, hashes.SHA256())
    )
    key = ec.generate_private_key(ec.SECP256R1())
    cert = (
        x509.CertificateBuilder()
        .subject_name(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, f"{name} router")]))
        .issuer_name(ca_name)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(start)
        .not_valid_after(end)
        .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
        .add_extension(_key_usage(ca=False), critical=True)
        .add_extension(x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH]), critical=False)
        .add_extension(x509.SubjectAlternativeName(sans), critical=False)
        .add_extension(x509.AuthorityKeyIdentifier.from_issuer_subject_key_identifier(ca_ski), critical=False)
        .sign(ca_key, hashes.SHA256())
    )
    tdir = _private_dir(Path(run_dir) / TLS_DIR)
    pem = serialization.Encoding.PEM
    ca_path = _write_private(tdir / "ca.pem", ca_cert.public_bytes(pem))
    os.chmod(ca_path, 0o644)  # public: the CA certificate is what every host must trust
    cert_path = _write_private(tdir / "server.pem", cert.public_bytes(pem))
    key_path = _write_private(
        tdir / "server.key",
        key.private_bytes(pem, serialization.PrivateFormat.PKCS8, serialization.NoEncryption()),
    )
    return TlsFiles(ca_path, cert_path, key_path)


def tls_endpoint(host: str, port: int) -> str:
    """``tls/<host>:<port>`` (an IPv6 address goes in brackets)."""
    try:
        if ipaddress.ip_address(host).version == 6:
            host = f"[{host}]"
    except ValueError:
        pass
    return f"tls/{host}:{port}"


def endpoint_address(endpoint: str) -> tuple[str, str]:
    """The host and the port (text, "" if none) of ``proto/host:port`` (brackets of an IPv6 address removed;
    ``#``/``?`` metadata ignored)."""
    addr = endpoint.split("/", 1)[-1].split("#", 1)[0].split("?", 1)[0]
    host, port = addr.rsplit(":", 1) if ":" in addr else (addr, "")
    return (host[1:-1] if host.startswith("[") and host.endswith("]") else host), port


def endpoint_host(endpoint: str) -> str:
    """The host of ``proto/host:port`` (``endpoint_address``)."""
    return endpoint_address(endpoint)[0]


def as_tls_endpoint(endpoint: str) -> str:
    """``tcp/H:P`` (or ``tls/H:P``) as ``tls/H:P``: TLS on the same address and port."""
    proto, sep, rest = endpoint.partition("/")
    if not sep or proto not in ("tcp", "tls"):
        raise SecurityError(f"--tls: {endpoint!r} is not a tcp/HOST:PORT or tls/HOST:PORT endpoint")
    return f"tls/{rest}"


def router_tls_extra(tls: TlsFiles) -> dict[str, Any]:
    """The ``extra=`` values for ``router_config`` listening on ``tls/...`` endpoints."""
    if tls.certificate is None or tls.private_key is None:
        raise SecurityError("a TLS router needs its certificate and private key")
    return {
        # Absolute: the router of a router.json may be started from another folder (docs/security.md, by hand).
        "transport/link/tls/listen_certificate": str(tls.certificate.absolute()),
        "transport/link/tls/listen_private_key": str(tls.private_key.absolute()),
        "transport/link/tls/root_ca_certificate": str(tls.ca_certificate.absolute()),
    }


def client_tls_extra(tls: TlsFiles | Path | str) -> dict[str, Any]:
    """The ``extra=`` values for ``client_config`` connecting to ``tls/...``: trust the run's CA only."""
    ca = tls.ca_certificate if isinstance(tls, TlsFiles) else Path(tls)
    return {"transport/link/tls/root_ca_certificate": str(ca)}
