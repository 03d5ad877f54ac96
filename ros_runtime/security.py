"""ROS 2 security variables, read the way rcl reads them, so that security never fails open.

``ROS_SECURITY_ENABLE=true`` (exactly) asks for DDS Security;
``ROS_SECURITY_STRATEGY=Enforce`` (exactly) makes it mandatory, anything else
is Permissive; ``ROS_SECURITY_KEYSTORE`` is the keystore whose
``enclaves/<enclave>`` directory holds the participant's keys (the enclave
comes from ``--ros-args --enclave``, default ``/``).

What each backend does with a request (``rt.init`` calls :func:`check_request`):

- rclpy: rcl implements DDS Security through rmw_cyclonedds. Under Enforce
  rcl refuses a missing enclave directory itself; the runtime refuses it first
  with :class:`SecurityError` (one line naming the variables). Under
  Permissive rcl runs unsecured without a word when the keys are missing; the
  runtime warns.
- cyclonedds (PyPI): the wheel's libddsc is built without DDS Security (its
  config parser calls ``<Security>`` an unknown element, and it exports no
  ``DDS_Security_*`` symbol: :func:`cyclone_has_security`), and this runtime
  does not configure DDS Security with any build. Under Enforce ``rt.init``
  refuses to start; under Permissive it warns that the node runs
  unauthenticated and unencrypted.
"""
import enum
import os
from dataclasses import dataclass
from typing import Callable, Mapping, Optional

__all__ = ['SecurityError', 'SecurityStrategy', 'SecurityRequest', 'check_request',
           'ENCLAVE_FILES', 'cyclone_has_security']


class SecurityError(RuntimeError):
    """Security was requested under Enforce and cannot be provided; the node must not start."""


class SecurityStrategy(str, enum.Enum):
    """ROS_SECURITY_STRATEGY (rcl: ``Enforce`` exactly, anything else is Permissive)."""

    ENFORCE = 'Enforce'
    PERMISSIVE = 'Permissive'


@dataclass(frozen=True)
class SecurityRequest:
    """What the environment asks for.

    Attributes:
        enabled: ``ROS_SECURITY_ENABLE == 'true'``.
        strategy: Enforce or Permissive.
        keystore: ``ROS_SECURITY_KEYSTORE`` ('' if unset).
        enclave: the enclave name (``/`` by default).
    """

    enabled: bool
    strategy: SecurityStrategy
    keystore: str
    enclave: str = '/'

    @classmethod
    def from_environ(cls, environ: Mapping[str, str], enclave: Optional[str] = None):
        """The request of ``environ`` for ``enclave`` (None: ``/``)."""
        strategy = (SecurityStrategy.ENFORCE if environ.get('ROS_SECURITY_STRATEGY') == 'Enforce'
                    else SecurityStrategy.PERMISSIVE)
        return cls(enabled=environ.get('ROS_SECURITY_ENABLE') == 'true', strategy=strategy,
                   keystore=environ.get('ROS_SECURITY_KEYSTORE', ''), enclave=enclave or '/')

    @property
    def enclave_dir(self) -> str:
        """``<keystore>/enclaves/<enclave>``, where rcl looks for the keys."""
        return os.path.join(self.keystore, 'enclaves', self.enclave.lstrip('/'))

    def missing_keys(self) -> Optional[str]:
        """Why the keys cannot be found (None when the enclave directory exists)."""
        if not self.keystore:
            return 'ROS_SECURITY_KEYSTORE is not set'
        if not os.path.isdir(self.keystore):
            return f'keystore ROS_SECURITY_KEYSTORE={self.keystore!r} is not a directory'
        if not os.path.isdir(self.enclave_dir):
            return f'enclave directory {self.enclave_dir!r} does not exist'
        missing = [name for name in ENCLAVE_FILES
                   if not os.path.isfile(os.path.join(self.enclave_dir, name))]
        if missing:
            return f'enclave directory {self.enclave_dir!r} lacks {", ".join(missing)}'
        return None


def cyclone_has_security() -> bool:
    """Whether the loaded Cyclone DDS library was built with DDS Security."""
    from cyclonedds.internal import load_cyclonedds
    return hasattr(load_cyclonedds(), 'DDS_Security_BinaryProperty_alloc')


ENCLAVE_FILES = ('identity_ca.cert.pem', 'cert.pem', 'key.pem', 'permissions_ca.cert.pem',
                 'governance.p7s', 'permissions.p7s')
"""The files rmw_cyclonedds_cpp needs in an enclave (it runs unsecured without them)."""

_ASKED = 'ROS_SECURITY_ENABLE=true'


def check_request(request: SecurityRequest, *, backend: str,
                  warn: Callable[[str], None]) -> None:
    """Refuse (Enforce) or warn (Permissive) when security is asked for and cannot be had.

    Args:
        request: what the environment asks for.
        backend: ``'rclpy'`` or ``'cyclonedds'``.
        warn: where a Permissive warning goes (one line).

    Raises:
        SecurityError: under Enforce, with one line naming the variables and the fix.
    """
    if not request.enabled:
        return
    enforce = request.strategy is SecurityStrategy.ENFORCE
    asked = f'{_ASKED} with ROS_SECURITY_STRATEGY={request.strategy.value}'
    if backend == 'cyclonedds':  # no DDS Security here, with or without keys
        if enforce:
            raise SecurityError(
                f'{asked}, but the cyclonedds backend (PyPI Cyclone DDS) has no DDS Security '
                'support: refusing to start. Run under a sourced ROS 2 Jazzy (rclpy backend, '
                'unset DEFORMABLE_HAPTICS_BACKEND) with an sros2 keystore, or unset '
                'ROS_SECURITY_ENABLE to run unsecured.')
        warn(f'SECURITY WARNING: {asked}, but the cyclonedds backend has no DDS Security '
             'support: this node runs UNAUTHENTICATED and UNENCRYPTED; anyone on the domain '
             'can read and write its topics (Enforce refuses to start instead)')
        return
    problem = request.missing_keys()
    if problem is None:
        return
    if enforce:
        raise SecurityError(f'{asked}: {problem}: refusing to start. Point '
                            'ROS_SECURITY_KEYSTORE at an sros2 keystore holding '
                            f'enclaves/{request.enclave.lstrip("/")}, or unset '
                            'ROS_SECURITY_ENABLE to run unsecured.')
    warn(f'SECURITY WARNING: {asked}: {problem}; this node runs UNAUTHENTICATED and '
         'UNENCRYPTED (Enforce refuses to start instead)')
