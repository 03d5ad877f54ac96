"""A DDS Security test keystore made with the ``openssl`` CLI, laid out as sros2 lays one out.

What ``ros2 security create_keystore`` then ``ros2 security create_enclave``
would write, for tests where sros2 is not built: one self-signed ECDSA
(prime256v1) CA serves as identity CA and permissions CA; each enclave
directory ``<keystore>/enclaves/<enclave>/`` holds ``key.pem``, ``cert.pem``
(subject ``CN=<enclave>``, signed by the CA), both CA certificates,
``governance.p7s`` and ``permissions.p7s`` (S/MIME documents signed by the
CA). The governance refuses unauthenticated participants, controls joining,
reading and writing, and encrypts discovery, liveliness and data; the
permissions allow every topic on domains 0..230 (Cyclone's limit) to the enclave's subject.
"""
from __future__ import annotations

import datetime
import os
import shutil
import subprocess

__all__ = ['DOMAIN_MAX', 'create_keystore', 'create_enclave', 'have_openssl']

DOMAIN_MAX = 230
"""Largest domain id the documents name: Cyclone's governance parser refuses a larger one."""

_VALID_DAYS = 3650

_GOVERNANCE = """<?xml version="1.0" encoding="UTF-8"?>
<dds>
  <domain_access_rules>
    <domain_rule>
      <domains><id_range><min>0</min><max>{domain_max}</max></id_range></domains>
      <allow_unauthenticated_participants>false</allow_unauthenticated_participants>
      <enable_join_access_control>true</enable_join_access_control>
      <discovery_protection_kind>ENCRYPT</discovery_protection_kind>
      <liveliness_protection_kind>ENCRYPT</liveliness_protection_kind>
      <rtps_protection_kind>SIGN</rtps_protection_kind>
      <topic_access_rules>
        <topic_rule>
          <topic_expression>*</topic_expression>
          <enable_discovery_protection>true</enable_discovery_protection>
          <enable_liveliness_protection>true</enable_liveliness_protection>
          <enable_read_access_control>true</enable_read_access_control>
          <enable_write_access_control>true</enable_write_access_control>
          <metadata_protection_kind>ENCRYPT</metadata_protection_kind>
          <data_protection_kind>ENCRYPT</data_protection_kind>
        </topic_rule>
      </topic_access_rules>
    </domain_rule>
  </domain_access_rules>
</dds>
"""

_PERMISSIONS = """<?xml version="1.0" encoding="UTF-8"?>
<dds>
  <permissions>
    <grant name="{enclave}">
      <subject_name>CN={enclave}</subject_name>
      <validity>
        <not_before>{not_before}</not_before>
        <not_after>{not_after}</not_after>
      </validity>
      <allow_rule>
        <domains><id_range><min>0</min><max>{domain_max}</max></id_range></domains>
        <publish><topics><topic>*</topic></topics></publish>
        <subscribe><topics><topic>*</topic></topics></subscribe>
      </allow_rule>
      <default>DENY</default>
    </grant>
  </permissions>
</dds>
"""


def have_openssl() -> bool:
    """Whether the ``openssl`` CLI is on PATH."""
    return shutil.which('openssl') is not None


def _openssl(*args: str, cwd: str) -> None:
    """Run ``openssl *args`` in ``cwd``; raise RuntimeError with its output on failure."""
    done = subprocess.run(['openssl', *args], cwd=cwd, capture_output=True, text=True)
    if done.returncode != 0:
        raise RuntimeError(f'openssl {" ".join(args)}: exit {done.returncode}: '
                           f'{done.stderr.strip()[-2000:]}')


def _ec_key(path: str, cwd: str) -> None:
    _openssl('ecparam', '-name', 'prime256v1', '-genkey', '-noout', '-out', path, cwd=cwd)


def _ca(root: str) -> tuple[str, str]:
    """(certificate, key) paths of the keystore's CA."""
    return (os.path.join(root, 'public', 'ca.cert.pem'),
            os.path.join(root, 'private', 'ca.key.pem'))


def _sign(root: str, source: str, signed: str, cwd: str) -> None:
    """S/MIME-sign ``source`` with the keystore's CA into ``signed`` (both in ``cwd``)."""
    cert, key = _ca(root)
    _openssl('smime', '-sign', '-text', '-in', source, '-out', signed,
             '-signer', cert, '-inkey', key, cwd=cwd)


def create_keystore(keystore: os.PathLike | str) -> str:
    """Make a keystore at ``keystore`` (a CA and the governance); its path.

    Layout (as sros2's): ``private/ca.key.pem``, ``public/ca.cert.pem``,
    ``enclaves/governance.xml`` and ``enclaves/governance.p7s``.
    """
    root = os.fspath(keystore)
    for sub in ('private', 'public', 'enclaves'):
        os.makedirs(os.path.join(root, sub), exist_ok=True)
    cert, key = _ca(root)
    _ec_key(key, root)
    _openssl('req', '-new', '-x509', '-key', key, '-out', cert, '-days', str(_VALID_DAYS),
             '-subj', '/CN=sros2testCA', '-sha256', cwd=root)
    enclaves = os.path.join(root, 'enclaves')
    with open(os.path.join(enclaves, 'governance.xml'), 'w') as fh:
        fh.write(_GOVERNANCE.format(domain_max=DOMAIN_MAX))
    _sign(root, 'governance.xml', 'governance.p7s', enclaves)
    return root


def create_enclave(keystore: os.PathLike | str, enclave: str) -> str:
    """Make the enclave ``enclave`` (``/name``) in a keystore from :func:`create_keystore`.

    Returns the enclave directory, holding the six files of
    ``ros_runtime.security.ENCLAVE_FILES``.
    """
    if not enclave.startswith('/'):
        raise ValueError(f'enclave: must start with "/", got {enclave!r}')
    root = os.fspath(keystore)
    cert, key = _ca(root)
    where = os.path.join(root, 'enclaves', enclave.lstrip('/'))
    os.makedirs(where, exist_ok=True)
    _ec_key('key.pem', where)
    _openssl('req', '-new', '-key', 'key.pem', '-out', 'req.csr', '-subj',
             '/CN=' + enclave.replace('/', '\\/'),
             '-sha256', cwd=where)
    _openssl('x509', '-req', '-in', 'req.csr', '-CA', cert, '-CAkey', key, '-set_serial',
             str(int.from_bytes(os.urandom(8), 'big')), '-out', 'cert.pem',
             '-days', str(_VALID_DAYS), '-sha256', cwd=where)
    os.remove(os.path.join(where, 'req.csr'))
    for name in ('identity_ca.cert.pem', 'permissions_ca.cert.pem'):
        shutil.copy(cert, os.path.join(where, name))
    shutil.copy(os.path.join(root, 'enclaves', 'governance.p7s'), where)
    now = datetime.datetime.now(datetime.timezone.utc).replace(microsecond=0)
    stamp = '%Y-%m-%dT%H:%M:%S'
    with open(os.path.join(where, 'permissions.xml'), 'w') as fh:
        fh.write(_PERMISSIONS.format(
            enclave=enclave, domain_max=DOMAIN_MAX,
            not_before=(now - datetime.timedelta(days=1)).strftime(stamp),
            not_after=(now + datetime.timedelta(days=_VALID_DAYS)).strftime(stamp)))
    _sign(root, 'permissions.xml', 'permissions.p7s', where)
    return where
