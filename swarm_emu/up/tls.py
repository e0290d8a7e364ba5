"""TLS for a swarm across hosts: the core router, on a network address, speaks only TLS (docs/hosts.md).

    RunTls.make(ip)   a certificate authority of the run's own, made in memory, and the core's certificate
                      from it for ``ip`` (its subject alternative name); the authority's private key is
                      dropped once it has signed, so nothing else can ever be issued under it
    listen_config()   the core router's config entries: its certificate and key (base64, in memory: never
                      on disk)
    connect_config()  a host router's: the run's authority, so it checks it reaches the core and no other
                      (the certificate is public; it goes to the hosts with their tasks and is in
                      endpoints.json for anyone who wants to check it)

Beneath TLS every session still authenticates with its own user and password (swarm_emu.up.access).
"""

from __future__ import annotations

import base64
import datetime
import ipaddress
from dataclasses import dataclass

__all__ = ["RunTls"]

VALID_DAYS = 7  # a run's certificates (a campaign of long runs stays inside it)


@dataclass(frozen=True)
class RunTls:
    ca_b64: str  # the run's authority's certificate (PEM, base64): public
    cert_b64: str  # the core's certificate (PEM, base64)
    key_b64: str  # the core's private key (PEM, base64): the orchestrator's only

    @classmethod
    def make(cls, ip: str) -> "RunTls":
        from cryptography import x509
        from cryptography.hazmat.primitives import hashes, serialization
        from cryptography.hazmat.primitives.asymmetric import ec
        from cryptography.x509.oid import NameOID

        now = datetime.datetime.now(datetime.timezone.utc)
        start, end = now - datetime.timedelta(minutes=5), now + datetime.timedelta(days=VALID_DAYS)
        ca_key = ec.generate_private_key(ec.SECP256R1())
        ca_name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, "swarm-emu run authority")])
        ca = (
            x509.CertificateBuilder()
            .subject_name(ca_name)
            .issuer_name(ca_name)
            .public_key(ca_key.public_key())
            .serial_number(x509.random_serial_number())
            .not_valid_before(start)
            .not_valid_after(end)
            .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
            .sign(ca_key, hashes.SHA256())
        )
        key = ec.generate_private_key(ec.SECP256R1())
        cert = (
            x509.CertificateBuilder()
            .subject_name(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, ip)]))
            .issuer_name(ca_name)
            .public_key(key.public_key())
            .serial_number(x509.random_serial_number())
            .not_valid_before(start)
            .not_valid_after(end)
            .add_extension(x509.SubjectAlternativeName([x509.IPAddress(ipaddress.ip_address(ip))]), critical=False)
            .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
            .sign(ca_key, hashes.SHA256())
        )
        del ca_key  # (nothing more is signed under this authority)

        def b64(data: bytes) -> str:
            return base64.b64encode(data).decode()

        pem = serialization.Encoding.PEM
        return cls(
            b64(ca.public_bytes(pem)),
            b64(cert.public_bytes(pem)),
            b64(key.private_bytes(pem, serialization.PrivateFormat.PKCS8, serialization.NoEncryption())),
        )

    def listen_config(self) -> dict[str, object]:
        return {
            "transport/link/tls/listen_certificate_base64": self.cert_b64,
            "transport/link/tls/listen_private_key_base64": self.key_b64,
        }

    def connect_config(self) -> dict[str, object]:
        return connect_config(self.ca_b64)


def connect_config(ca_b64: str) -> dict[str, object]:
    """A session's config entries to reach a TLS router whose authority is ``ca_b64``."""
    return {"transport/link/tls/root_ca_certificate_base64": ca_b64}
