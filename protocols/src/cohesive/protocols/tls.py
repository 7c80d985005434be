"""mTLS for a Zenoh session: the Zenoh settings that use an identity's PEM files, and the
one-line reason when a TLS link is refused.

Zenoh tells Python only "Unable to connect"; the reason (an unknown CA, no certificate, an
expired one, the wrong host) reaches its log at warning level alone. So after a refusal the
client repeats the TLS handshake with the standard library's ``ssl``, with the same files, and
names what failed. Robot side: the standard library only, and the PEM files ``cohesive keys``
made on the operator's computer.
"""

from __future__ import annotations

import socket
import ssl
from collections.abc import Mapping

from cohesive.protocols.credentials import Identity
from cohesive.protocols.endpoints import address
from cohesive.protocols.errors import UserError

PROBE_TIMEOUT = 3.0
"""Seconds a refusal's diagnosis waits for the router's TLS verdict."""


def tls_settings(files: Identity, router: bool) -> dict[str, object]:
    """The Zenoh config keys (key → JSON value) for mTLS as the identity ``files``: a router
    serves TLS only and demands a client certificate; a client presents its certificate."""
    tls = "transport/link/tls/"
    settings: dict[str, object] = {
        f"{tls}root_ca_certificate": str(files.ca),
        f"{tls}enable_mtls": True,
        f"{tls}connect_certificate": str(files.certificate),
        f"{tls}connect_private_key": str(files.key),
    }
    if router:
        settings[f"{tls}listen_certificate"] = str(files.certificate)
        settings[f"{tls}listen_private_key"] = str(files.key)
        settings["transport/link/protocols"] = ["tls"]
    return settings


def require_tls(endpoints: tuple[str, ...], flag: str) -> None:
    """UserError unless every endpoint is ``tls/``: a secured session has no plain links."""
    for endpoint in endpoints:
        if not endpoint.startswith("tls/"):
            host = endpoint.split("/", 1)[-1]
            raise UserError(f"{flag} {endpoint}: --secure links are TLS; use tls/{host}")


_VERIFY = {
    "certificate has expired": "the router's certificate has expired",
    "unable to get local issuer certificate": "the router's certificate is not from this CA",
    "self-signed certificate in certificate chain": "the router's certificate is not from this CA",
    "mismatch": "the router's certificate does not name {host}; issue it with --host {host}",
}
_ALERTS = {
    "CERTIFICATE_REQUIRED": "the router requires a client certificate (give --secure DIR)",
    "UNKNOWN_CA": "the router does not know the CA of this certificate (another fleet's?)",
    "CERTIFICATE_EXPIRED": "this certificate has expired; issue a new one (cohesive keys add)",
    "BAD_CERTIFICATE": "the router refused this certificate",
    "CERTIFICATE_REVOKED": "this certificate was revoked",
}


def refusal(endpoint: str, settings: Mapping[str, object]) -> str:
    """Why the router at ``tls/HOST:PORT`` refuses a TLS link with the CA and certificate in
    ``settings`` (Zenoh config key → value); empty when the handshake succeeds or the reason is
    not TLS (nothing listens there, say). Blocks up to about 2 PROBE_TIMEOUT."""
    host, port = address(endpoint)
    tls = "transport/link/tls/"
    context = ssl.SSLContext(ssl.PROTOCOL_TLS_CLIENT)
    try:
        if ca := settings.get(f"{tls}root_ca_certificate"):
            context.load_verify_locations(str(ca))
        else:
            context.load_default_certs()
        certificate = settings.get(f"{tls}connect_certificate")
        if certificate and (key := settings.get(f"{tls}connect_private_key")):
            context.load_cert_chain(str(certificate), str(key))
    except (OSError, ssl.SSLError) as exc:
        return f"cannot use the TLS files: {exc}"
    try:
        with (
            socket.create_connection((host, int(port)), timeout=PROBE_TIMEOUT) as raw,
            context.wrap_socket(raw, server_hostname=host) as link,
        ):
            link.recv(1)  # TLS 1.3: the router's verdict on our certificate follows the handshake
    except ssl.SSLCertVerificationError as exc:
        message = exc.verify_message or ""
        for known, reason in _VERIFY.items():
            if known in message:
                return reason.format(host=host) + ("" if ca else " (give --secure DIR)")
        return f"the router's certificate fails verification: {message}"
    except ssl.SSLError as exc:
        alert = exc.reason or ""
        for known, reason in _ALERTS.items():
            if alert.endswith(known):
                return reason
        return f"TLS refused: {alert.lower()}" if alert else ""
    except (OSError, ValueError):  # nothing listens there, or no port: not a TLS refusal
        return ""
    return ""
