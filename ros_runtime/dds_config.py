"""Cyclone DDS configuration from the ROS 2 discovery environment variables.

Honours ``ROS_AUTOMATIC_DISCOVERY_RANGE`` (LOCALHOST, SUBNET, OFF,
SYSTEM_DEFAULT; unset means SUBNET as in Jazzy), ``ROS_STATIC_PEERS``
(``;``-separated) and the deprecated ``ROS_LOCALHOST_ONLY=1`` the way
rmw_cyclonedds_cpp does: a generated XML fragment comes first and the
user's ``CYCLONEDDS_URI`` is appended, so the user's settings win.

One deliberate addition for LOCALHOST: the fragment also selects the
loopback interface. Cyclone 11 otherwise binds the default interface only
and drops discovery that a LOCALHOST ROS 2 peer sends to 127.0.0.1.
"""
import enum
import os
from typing import List, Mapping, Optional, Tuple

__all__ = ['DiscoveryRange', 'discovery_settings', 'discovery_config_xml', 'cyclonedds_uri',
           'domain_id_from_env']


class DiscoveryRange(enum.Enum):
    """ROS_AUTOMATIC_DISCOVERY_RANGE values."""

    SUBNET = 'SUBNET'
    LOCALHOST = 'LOCALHOST'
    OFF = 'OFF'
    SYSTEM_DEFAULT = 'SYSTEM_DEFAULT'


def discovery_settings(environ: Mapping[str, str]) -> Tuple[DiscoveryRange, List[str]]:
    """(range, static peers) as rcl derives them from the environment."""
    if environ.get('ROS_LOCALHOST_ONLY', '') == '1':
        return DiscoveryRange.LOCALHOST, []
    text = environ.get('ROS_AUTOMATIC_DISCOVERY_RANGE', '')
    if text == '':
        discovery_range = DiscoveryRange.SUBNET
    else:
        try:
            discovery_range = DiscoveryRange(text)
        except ValueError:
            # rcl warns and assumes localhost for an unknown value.
            discovery_range = DiscoveryRange.LOCALHOST
    peers = [p.strip() for p in environ.get('ROS_STATIC_PEERS', '').split(';') if p.strip()]
    if discovery_range in (DiscoveryRange.OFF, DiscoveryRange.SYSTEM_DEFAULT):
        peers = []
    return discovery_range, peers


def _xml_attr(text: str) -> str:
    return (text.replace('&', '&amp;').replace('"', '&quot;').replace('<', '&lt;')
            .replace('>', '&gt;'))


def discovery_config_xml(environ: Mapping[str, str], *, pid: Optional[int] = None,
                         select_loopback: bool = True) -> Optional[str]:
    """The Cyclone XML fragment for the discovery settings, or None if none is needed.

    Args:
        environ: the process environment.
        pid: process id for the OFF-range domain tag (default: this process).
        select_loopback: for LOCALHOST, also bind the loopback interface.
    """
    discovery_range, peers = discovery_settings(environ)
    localhost_peer = discovery_range is DiscoveryRange.LOCALHOST
    loopback = localhost_peer and select_loopback
    add_peers = discovery_range in (DiscoveryRange.LOCALHOST, DiscoveryRange.SUBNET)
    no_multicast = discovery_range in (DiscoveryRange.LOCALHOST, DiscoveryRange.OFF)
    if not (localhost_peer or (add_peers and peers) or no_multicast):
        return None
    xml = '<CycloneDDS><Domain>'
    if no_multicast or loopback:
        xml += '<General>'
        if loopback:
            xml += '<Interfaces><NetworkInterface address="127.0.0.1"/></Interfaces>'
        if no_multicast:
            xml += '<AllowMulticast>false</AllowMulticast>'
        xml += '</General>'
    if discovery_range is DiscoveryRange.OFF:
        # A unique domain tag keeps every other participant out, as rmw_cyclonedds does.
        tag = f'ros_discovery_off_{os.getpid() if pid is None else pid}'
        xml += f'<Discovery><ParticipantIndex>none</ParticipantIndex><Tag>{tag}</Tag>'
    else:
        xml += ('<Discovery><ParticipantIndex>auto</ParticipantIndex>'
                '<MaxAutoParticipantIndex>32</MaxAutoParticipantIndex>')
    if localhost_peer or (add_peers and peers):
        xml += '<Peers>'
        if localhost_peer:
            xml += '<Peer address="localhost"/>'
        for peer in peers if add_peers else []:
            xml += f'<Peer address="{_xml_attr(peer)}"/>'
        xml += '</Peers>'
    xml += '</Discovery></Domain></CycloneDDS>'
    return xml


def cyclonedds_uri(environ: Mapping[str, str]) -> Optional[str]:
    """The CYCLONEDDS_URI to create the domain with: generated fragment, then the user's."""
    user = environ.get('CYCLONEDDS_URI', '')
    # With a user config, leave the choice of interfaces to it.
    generated = discovery_config_xml(environ, select_loopback=not user)
    if generated is None:
        return user or None
    return generated + (',' + user if user else '')


def domain_id_from_env(environ: Mapping[str, str]) -> int:
    """ROS_DOMAIN_ID (default 0).

    Raises:
        ValueError: not an integer in [0, 232].
    """
    text = environ.get('ROS_DOMAIN_ID', '').strip()
    if not text:
        return 0
    try:
        value = int(text)
    except ValueError:
        raise ValueError(f'ROS_DOMAIN_ID={text!r}: expected an integer in [0, 232]') from None
    if not 0 <= value <= 232:
        raise ValueError(f'ROS_DOMAIN_ID={text!r}: expected an integer in [0, 232]')
    return value
