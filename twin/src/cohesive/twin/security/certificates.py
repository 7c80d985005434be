"""X.509 for a fleet: a certificate authority and one certificate per identity (``cryptography``).

Keys are ECDSA P-256. Every certificate's common name is its identity, which the router's ACL
matches (``cert_common_names``). The router's certificate is for serving (extended key usage
serverAuth) and names the addresses it serves (SubjectAltName); every other identity's is for
connecting (clientAuth), as rustls, Zenoh's TLS, checks. Pure: nothing here touches files.
"""

from __future__ import annotations

import datetime as dt
import ipaddress
from collections.abc import Sequence
from dataclasses import dataclass

from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

CA_NAME = "cohesive fleet CA"
CLOCK_SKEW = dt.timedelta(minutes=5)
"""A certificate is valid from this long before it is issued, so that a machine whose clock is
a little behind the operator's accepts it at once."""


@dataclass(frozen=True)
class Issued:
    """A certificate and its private key."""

    certificate: x509.Certificate
    key: ec.EllipticCurvePrivateKey

    def certificate_pem(self) -> bytes:
        """The certificate, PEM."""
        return self.certificate.public_bytes(serialization.Encoding.PEM)

    def key_pem(self) -> bytes:
        """The private key, unencrypted PKCS#8 PEM (the file's mode protects it)."""
        return self.key.private_bytes(
            serialization.Encoding.PEM,
            serialization.PrivateFormat.PKCS8,
            serialization.NoEncryption(),
        )


def load_issued(certificate_pem: bytes, key_pem: bytes) -> Issued:
    """An Issued read back from its PEM files (the CA's, to issue more)."""
    key = serialization.load_pem_private_key(key_pem, password=None)
    if not isinstance(key, ec.EllipticCurvePrivateKey):
        raise ValueError("not an EC private key")
    return Issued(x509.load_pem_x509_certificate(certificate_pem), key)


def expiry(certificate: x509.Certificate) -> dt.datetime:
    """When ``certificate`` stops being valid (UTC)."""
    return certificate.not_valid_after_utc


def make_ca(now: dt.datetime, days: int) -> Issued:
    """A self-signed CA valid for ``days`` from ``now`` (UTC); it signs identities only."""
    key = ec.generate_private_key(ec.SECP256R1())
    name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, CA_NAME)])
    public = key.public_key()
    builder = (
        _validity(x509.CertificateBuilder(), now, now + dt.timedelta(days=days))
        .subject_name(name)
        .issuer_name(name)
        .public_key(public)
        .serial_number(x509.random_serial_number())
        .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
        .add_extension(_key_usage(signs_certificates=True), critical=True)
        .add_extension(x509.SubjectKeyIdentifier.from_public_key(public), critical=False)
    )
    return Issued(builder.sign(key, hashes.SHA256()), key)


def issue(
    ca: Issued,
    name: str,
    not_before: dt.datetime,
    not_after: dt.datetime,
    server_hosts: Sequence[str] = (),
) -> Issued:
    """A certificate for identity ``name`` (CN) signed by ``ca``, valid from ``not_before`` to
    ``not_after`` (UTC). With ``server_hosts`` (IP addresses or DNS names) it is a server's
    certificate for those names; without, a client's."""
    key = ec.generate_private_key(ec.SECP256R1())
    public = key.public_key()
    usage = ExtendedKeyUsageOID.SERVER_AUTH if server_hosts else ExtendedKeyUsageOID.CLIENT_AUTH
    builder = (
        _validity(x509.CertificateBuilder(), not_before, not_after)
        .subject_name(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, name)]))
        .issuer_name(ca.certificate.subject)
        .public_key(public)
        .serial_number(x509.random_serial_number())
        .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
        .add_extension(_key_usage(signs_certificates=False), critical=True)
        .add_extension(x509.ExtendedKeyUsage([usage]), critical=False)
        .add_extension(x509.SubjectKeyIdentifier.from_public_key(public), critical=False)
        .add_extension(
            x509.AuthorityKeyIdentifier.from_issuer_public_key(ca.key.public_key()),
            critical=False,
        )
    )
    if server_hosts:
        builder = builder.add_extension(
            x509.SubjectAlternativeName([host_name(host) for host in server_hosts]),
            critical=False,
        )
    return Issued(builder.sign(ca.key, hashes.SHA256()), key)


def _key_usage(signs_certificates: bool) -> x509.KeyUsage:
    """A CA's key signs certificates (and revocation lists) only; an identity's key signs its
    TLS handshakes only."""
    return x509.KeyUsage(
        digital_signature=not signs_certificates,
        content_commitment=False,
        key_encipherment=False,
        data_encipherment=False,
        key_agreement=False,
        key_cert_sign=signs_certificates,
        crl_sign=signs_certificates,
        encipher_only=False,
        decipher_only=False,
    )


def host_name(host: str) -> x509.GeneralName:
    """A SubjectAltName entry: an IP address when ``host`` is one, else a DNS name."""
    try:
        return x509.IPAddress(ipaddress.ip_address(host))
    except ValueError:
        return x509.DNSName(host)


def _validity(
    builder: x509.CertificateBuilder, start: dt.datetime, end: dt.datetime
) -> x509.CertificateBuilder:
    return builder.not_valid_before(start - CLOCK_SKEW).not_valid_after(end)
