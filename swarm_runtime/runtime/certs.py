"""A throwaway certificate authority for a secure run: one CA, one certificate per process.

``swarm certs DIR`` (and ``swarm up --secure``) writes one directory per process identity,
holding what that process needs and nothing more:

    DIR/<name>/ca.pem                      the authority's certificate (the only one trusted)
    DIR/<name>/<name>.pem, <name>.key      the process's certificate and private key

so that each process (each container of the compose file) can be given its own directory
only. ``--secure`` takes that directory, or a flat one holding ca.pem and the pair.

The names are the identities the access-control rules match (``security.py``): ``world``,
``recorder``, ``router`` (only where a separate router runs), ``operator`` (``swarm up``'s
supervisor and ``swarm fault``) and ``agent-<i>`` for every agent. Each name is the
certificate's common name. Every certificate is valid for TLS server and client
authentication and names ``localhost``, ``127.0.0.1`` and its own name as the hosts it
serves (compose reaches a service by its name).

The CA's private key is not kept: the authority issues this set and nothing else.
"""

from __future__ import annotations

import datetime
import ipaddress
import os
from pathlib import Path

from cryptography import x509
from cryptography.exceptions import InvalidSignature
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

from ..core.errors import SwarmError

CA_FILE = "ca.pem"
VALID_DAYS = 30


class CertificateError(SwarmError, ValueError):
    """A certificate directory that cannot serve a secure run."""


def agent_name(i: int) -> str:
    return f"agent-{i}"


def identities(agent_ids, router: bool = True) -> list[str]:
    """Every process identity of a run with these agents; ``router``: a separate router
    runs (compose, several machines), not the world as the router."""
    return (["world", "recorder"] + (["router"] if router else []) + ["operator"]
            + [agent_name(i) for i in agent_ids])


def _name(cn: str) -> x509.Name:
    return x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, cn),
                      x509.NameAttribute(NameOID.ORGANIZATION_NAME, "swarm-runtime run")])


def _key_pem(key) -> bytes:
    return key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                             serialization.NoEncryption())


def create_authority(directory: str | os.PathLike, names: list[str],
                     days: int = VALID_DAYS, split: bool = False) -> Path:
    """Write a fresh CA certificate and one certificate and key per name into ``directory``;
    with ``split``, into one subdirectory per name, each with its own copy of ca.pem."""
    out = Path(directory)
    out.mkdir(parents=True, exist_ok=True)
    now = datetime.datetime.now(datetime.UTC)
    start, end = now - datetime.timedelta(minutes=5), now + datetime.timedelta(days=days)
    ca_key = ec.generate_private_key(ec.SECP256R1())
    ca_name = _name("swarm-runtime throwaway CA")
    ca = (x509.CertificateBuilder().subject_name(ca_name).issuer_name(ca_name)
          .public_key(ca_key.public_key()).serial_number(x509.random_serial_number())
          .not_valid_before(start).not_valid_after(end)
          .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
          .add_extension(x509.KeyUsage(digital_signature=True, key_cert_sign=True, crl_sign=True,
                                       content_commitment=False, key_encipherment=False,
                                       data_encipherment=False, key_agreement=False,
                                       encipher_only=False, decipher_only=False), critical=True)
          .sign(ca_key, hashes.SHA256()))
    ca_pem = ca.public_bytes(serialization.Encoding.PEM)
    if not split:
        (out / CA_FILE).write_bytes(ca_pem)
    for cn in names:
        key = ec.generate_private_key(ec.SECP256R1())
        hosts = [x509.DNSName(cn), x509.DNSName("localhost"),
                 x509.IPAddress(ipaddress.ip_address("127.0.0.1"))]
        cert = (x509.CertificateBuilder().subject_name(_name(cn)).issuer_name(ca_name)
                .public_key(key.public_key()).serial_number(x509.random_serial_number())
                .not_valid_before(start).not_valid_after(end)
                .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
                .add_extension(x509.SubjectAlternativeName(hosts), critical=False)
                .add_extension(x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH,
                                                      ExtendedKeyUsageOID.CLIENT_AUTH]),
                               critical=False)
                .sign(ca_key, hashes.SHA256()))
        own = out / cn if split else out
        own.mkdir(exist_ok=True)
        if split:
            (own / CA_FILE).write_bytes(ca_pem)
        key_path = own / f"{cn}.key"
        key_path.write_bytes(_key_pem(key))
        key_path.chmod(0o600)
        (own / f"{cn}.pem").write_bytes(cert.public_bytes(serialization.Encoding.PEM))
    return out


def own_directory(directory: str | os.PathLike, name: str) -> Path:
    """The directory with ``name``'s files: ``directory/name`` when it exists, else
    ``directory`` itself."""
    base = Path(directory)
    return base / name if (base / name).is_dir() else base


def identity_files(directory: str | os.PathLike, name: str) -> tuple[Path, Path, Path]:
    """(ca.pem, <name>.pem, <name>.key) for ``name`` in ``directory`` (see own_directory);
    CertificateError naming what is missing, or a certificate the CA did not issue."""
    base = own_directory(directory, name)
    files = (base / CA_FILE, base / f"{name}.pem", base / f"{name}.key")
    missing = [str(p) for p in files if not p.is_file()]
    if missing:
        raise CertificateError(f"certificate directory {str(base)!r} has no "
                               f"{', '.join(Path(m).name for m in missing)} for identity "
                               f"{name!r} (create them with: swarm certs {base})")
    cert = x509.load_pem_x509_certificate(files[1].read_bytes())
    cn = cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)
    if not cn or cn[0].value != name:
        raise CertificateError(f"{files[1]} is issued to {cn[0].value if cn else 'nobody'!r}, "
                               f"not to {name!r}")
    ca = x509.load_pem_x509_certificate(files[0].read_bytes())
    try:
        cert.verify_directly_issued_by(ca)
    except (ValueError, TypeError, InvalidSignature):
        raise CertificateError(f"{files[1]} was not issued by the CA of {files[0]} (a "
                               f"certificate of an older run?)") from None
    return files
