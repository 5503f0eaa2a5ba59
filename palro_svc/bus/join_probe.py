"""Why a session could not join the bus, in one line for a person.

zenoh says only "Unable to connect to any of [...]" for a dead router, a
refused certificate and a plain client at a TLS port alike. After such a
failure `explain_join_failure` probes each endpoint (a TCP connect, then a
TLS handshake with the same CA and certificate as the session's config) and
says whether authentication is what failed; `bus.open_session` uses it.
"""

from __future__ import annotations

import base64
import json
import socket
import ssl
import tempfile
from pathlib import Path

import zenoh

from palro_svc.bus.secure import endpoint_host_port, load_own_config
from palro_svc.store_io import atomic_write_bytes


def _tls_material(config_file: Path | None) -> dict:
    """The TLS section of our own config file, else {}."""
    if not config_file:
        return {}
    own = load_own_config(config_file)
    try:
        if own is not None:
            return dict(own["transport"]["link"]["tls"])
        # Any other JSON5: zenoh reads it (inlined secrets read as null).
        tls = json.loads(zenoh.Config.from_file(str(config_file)).get_json("transport/link/tls"))
        return {k: v for k, v in tls.items() if v is not None}
    except Exception:  # unreadable: probe with what we have
        return {}


def explain_join_failure(endpoints: list[str], config_file: Path | None, timeout: float = 2.0) -> str | None:
    """After zenoh failed to connect: probe each endpoint and say whether
    authentication is what failed. None when the router is simply not
    reachable (nothing listens there), so the caller keeps its own hint.

    zenoh says only "Unable to connect to any of [...]" for a dead router,
    a refused certificate and a plain client at a TLS port alike.
    """
    tls = _tls_material(config_file)
    for endpoint in endpoints:
        hp = endpoint_host_port(endpoint)
        if hp is None:
            continue
        host, port = hp
        try:
            raw = socket.create_connection((host, port), timeout=timeout)
        except OSError:
            continue  # nothing listens: not an authentication problem
        with raw:
            if endpoint.startswith("tcp/"):
                if _speaks_tls(raw, host, timeout):
                    return (f"authentication failed: the router at {host}:{port} requires TLS with a client "
                            f"certificate; connect with tls/{host}:{port} and a role config from `palro secure init`")
                continue
            verdict = _tls_verdict(raw, host, port, tls, timeout)
            if verdict:
                return verdict
    return None


def _speaks_tls(raw: socket.socket, host: str, timeout: float) -> bool:
    ctx = ssl.SSLContext(ssl.PROTOCOL_TLS_CLIENT)
    ctx.check_hostname = False
    ctx.verify_mode = ssl.CERT_NONE
    try:
        raw.settimeout(timeout)
        with ctx.wrap_socket(raw, server_hostname=host, do_handshake_on_connect=False) as s:
            s.do_handshake()
        return True
    except (ssl.SSLError, OSError):
        return False


def _tls_verdict(raw: socket.socket, host: str, port: int, tls: dict, timeout: float) -> str | None:
    where = f"the router at {host}:{port}"
    none = (f"authentication failed: {where} requires a client certificate and this config has none; "
            "use a role config from `palro secure init` (--zenoh-config DIR/ROLE.json5)")
    if not any("certificate" in k or "key" in k for k in tls):
        return none  # no TLS material at all: neither its CA nor a certificate
    ctx = ssl.SSLContext(ssl.PROTOCOL_TLS_CLIENT)
    with tempfile.TemporaryDirectory(prefix="palro-probe-") as tmp:
        ca = tls.get("root_ca_certificate_base64")
        if ca:
            ctx.load_verify_locations(cadata=base64.b64decode(ca).decode("ascii"))
        elif tls.get("root_ca_certificate"):
            ctx.load_verify_locations(cafile=tls["root_ca_certificate"])
        else:
            ctx.load_default_certs()
        key, cert = tls.get("connect_private_key_base64"), tls.get("connect_certificate_base64")
        has_cert = bool((key and cert) or tls.get("connect_certificate"))
        if key and cert:
            kp, cp = Path(tmp) / "k.pem", Path(tmp) / "c.pem"
            atomic_write_bytes(kp, base64.b64decode(key))
            atomic_write_bytes(cp, base64.b64decode(cert))
            ctx.load_cert_chain(cp, kp)
        elif tls.get("connect_certificate") and tls.get("connect_private_key"):
            ctx.load_cert_chain(tls["connect_certificate"], tls["connect_private_key"])
        try:
            raw.settimeout(timeout)
            with ctx.wrap_socket(raw, server_hostname=host) as s:
                # TLS 1.3: the server judges the client's certificate after
                # the handshake; its verdict arrives as an alert on read.
                s.settimeout(0.5)
                try:
                    s.recv(1)
                except (socket.timeout, TimeoutError):
                    pass
        except ssl.SSLCertVerificationError as exc:
            return (f"authentication failed: {where} presented a certificate this config does not trust "
                    f"({exc.verify_message}); use a config from the same `palro secure init` as the router")
        except (ssl.SSLError, OSError) as exc:
            reason = getattr(exc, "reason", None) or type(exc).__name__
            if not has_cert or "CERTIFICATE_REQUIRED" in str(reason).upper():
                return none
            return (f"authentication failed: {where} refused this client's certificate ({reason}); "
                    "is it from another CA, or expired?")
    if not has_cert:
        return none
    return None  # the same handshake works now: not an authentication problem
