"""The haptic bridge's parameters, as data: one :class:`Param` per name, and how they map.

Names follow the scheme of :mod:`deformable_haptics_ros.node_parameters`: grouped by
what they configure (``input.*`` the gate on haptic/proxy and haptic/feedback,
``coupling.*`` the virtual coupling, ``safety.*`` the force filter, ``servo.*`` the
1 kHz loop, ``openhaptics.*`` and ``mock.*`` the devices). Every name the bridge had
before this scheme is in ``renamed_from``: still accepted at start-up, with a
warning, for one release.

Live parameters take effect when set at run time
(:meth:`HapticBridgeNode._on_set_parameters`); the others choose the device, the
servo process or the mock scenario, which are built once, so they are read-only.
"""
from __future__ import annotations

import dataclasses
from typing import Optional

from deformable_haptics_ros import contract
from deformable_haptics_ros.bag_replay import load_pose_trajectory
from deformable_haptics_ros.node_parameters import Param
from haptic_bridge.factory import DeviceKind, DeviceSpec
from haptic_bridge.mock import Scenario, ScenarioConfig
from haptic_bridge.servo_core import ServoConfig
from haptic_bridge.servo_runners import ServoMode

BridgeSettings = tuple[DeviceSpec, ServoConfig, ServoMode, str]

__all__ = ['PARAMETERS', 'SCENARIO_FIELDS', 'SERVO_FIELDS', 'bridge_settings', 'device_spec',
           'servo_config', 'servo_update']

PARAMETERS = {
    'device': Param('mock', 'device back end', choices=DeviceKind),
    'openhaptics.library_path': Param('libHD.so', 'OpenHaptics: path or soname of libHD',
                                      renamed_from=('library_path',)),
    'openhaptics.device_name': Param(
        '', 'OpenHaptics: device name ("" = HD_DEFAULT_DEVICE, e.g. "Default PHANToM")',
        renamed_from=('device_name',)),
    'servo.mode': Param('process', 'where the 1 kHz servo loop runs', choices=ServoMode,
                        renamed_from=('servo_mode',)),
    'servo.realtime_priority': Param(
        50, 'SCHED_FIFO priority of the servo loop, 0 = normal scheduling; if refused (no '
        'CAP_SYS_NICE / rtprio limit) the loop runs at normal priority with a warning',
        lo=0, hi=99, renamed_from=('realtime_priority',)),
    'servo.force_record_path': Param(
        '', 'mock: write every force the servo loop wrote to this CSV at exit',
        renamed_from=('force_record_path',)),
    'device_frame': Param(contract.DEVICE_FRAME, 'frame of the published pose/wrench and of '
                          'accepted proxy/feedback', renamed_from=('frame_id',)),
    'pose_rate_hz': Param(1000.0, 'haptic/pose (and haptic/wrench) publish rate [Hz]',
                          live=True, lo=1.0, hi=1000.0),
    'buttons_rate_hz': Param(10.0, 'haptic/buttons rate [Hz]; changes are published at once',
                             live=True, lo=0.1, hi=1000.0),
    'diagnostics_rate_hz': Param(1.0, '/diagnostics rate [Hz]', live=True, lo=0.1, hi=10.0),
    'publish_wrench': Param(True, 'publish the user force on haptic/wrench when the device '
                            'reports one', live=True),
    'input.max_age_s': Param(0.5, 'proxy/feedback stamped further than this from now are '
                             'dropped [s]', live=True, lo=0.001, hi=10.0,
                             renamed_from=('max_message_age_s',)),
    'input.max_rate_hz': Param(5000.0, 'proxy/feedback beyond this sustained rate per topic '
                               'are dropped [Hz]', live=True, lo=1.0, hi=1e6),
    'input.timeout_s': Param(0.05, 'proxy/feedback age after which the force ramps to zero [s]',
                             live=True, lo=0.001, hi=1.0, renamed_from=('input_timeout_s',)),
    'coupling.stiffness_n_per_m': Param(
        contract.DEFAULT_COUPLING_STIFFNESS_N_PER_M, 'virtual coupling stiffness k [N/m] '
        '(clamped to the passivity bound; the rendered k is announced on haptic/coupling)',
        live=True, lo=0.0, hi=10000.0, renamed_from=('stiffness_n_per_m',)),
    'coupling.damping_ns_per_m': Param(
        0.5, 'virtual coupling damping b [N s/m] (clamped to the passivity bound)', live=True,
        lo=-100.0, hi=100.0, renamed_from=('damping_ns_per_m',)),
    'coupling.feedforward_gain': Param(
        0.0, 'fraction of haptic/feedback added to the coupling force', live=True, lo=0.0,
        hi=1.0, renamed_from=('feedforward_gain',)),
    'coupling.passivity_margin': Param(
        0.9, 'fraction of the device damping the coupling may use', live=True, lo=0.05,
        hi=0.99, renamed_from=('passivity_margin',)),
    'coupling.free_space_tolerance_m': Param(
        1e-4, 'a proxy within this distance of the pose it answers (matched by stamp) means '
        'no contact: no spring is rendered, so the stylus does not drag the delayed proxy '
        'through free space; 0 = always render the spring [m]', live=True, lo=0.0, hi=0.01,
        renamed_from=('free_space_tolerance_m',)),
    'coupling.local_model': Param(
        True, "render the simulator's local contact model (haptic/contact) every servo tick "
        "between replies, blended to each new reply; false: the reply's proxy as it comes"),
    'coupling.local_model_blend_s': Param(
        0.01, "time constant of the blend from one reply's contact model to the next [s]",
        lo=1e-4, hi=1.0),
    'safety.max_force_n': Param(
        0.0, 'extra force clamp [N]; 0 = the device nominal continuous force (a larger value '
        'never raises the clamp)', live=True, lo=0.0, hi=100.0, renamed_from=('max_force_n',)),
    'safety.ramp_time_s': Param(0.2, 'force ramp-in / ramp-out time [s]', live=True, lo=0.001,
                                hi=10.0, renamed_from=('ramp_time_s',)),
    'safety.slew_rate_n_per_s': Param(200.0, 'largest force change per second [N/s]', live=True,
                                      lo=0.01, hi=1000.0, renamed_from=('slew_rate_n_per_s',)),
    'safety.max_injected_power_w': Param(
        0.05, 'most net energy per second the device may inject into the hand, whatever '
        'proxy arrives (a passivity observer on the device port shortens the force along '
        'the motion beyond it) [W]', live=True, lo=0.001, hi=1.0),
    'safety.max_force_reversals_hz': Param(
        20.0, 'most force reversals per second; a further one is held at zero, not '
        'flipped [1/s]', live=True, lo=0.5, hi=50.0),
    'safety.passivity_controller': Param(
        True, 'time-domain passivity controller (Hannaford and Ryu 2002): the device injects '
        'no net energy over a contact, however late the replies (it adds damping along the '
        'motion when the contact would give back more than it took); false: only '
        'safety.max_injected_power_w bounds it'),
    'mock.scenario': Param('hold', 'mock motion', choices=Scenario, renamed_from=('scenario',)),
    # Above the default body (simulator: 5 cm sphere at the device origin, 5 mm tool), so the
    # default press starts in free space and ends 1.5 cm past first touch.
    'mock.point': Param([0.0, 0.0, 0.06], 'mock: hold point / press start / poke and circle '
                        'centre [m]', length=3, renamed_from=('scenario_point',)),
    'mock.direction': Param([0.0, 0.0, -1.0], 'mock: press and poke direction, circle normal',
                            length=3, renamed_from=('scenario_direction',)),
    'mock.depth_m': Param(0.025, 'mock press travel [m]', lo=0.0, hi=0.5,
                          renamed_from=('scenario_depth_m',)),
    'mock.speed_m_per_s': Param(0.02, 'mock press speed [m/s]', lo=1e-4, hi=5.0,
                                renamed_from=('scenario_speed_m_per_s',)),
    'mock.hold_time_s': Param(1.0, 'mock press hold time [s]', lo=0.0, hi=3600.0,
                              renamed_from=('scenario_hold_time_s',)),
    'mock.start_delay_s': Param(0.5, 'mock press delay before moving [s]', lo=0.0, hi=3600.0,
                                renamed_from=('scenario_start_delay_s',)),
    'mock.start_on_reply': Param(False, 'mock: hold the start pose until the first '
                                 'haptic/proxy reply, then start the motion',
                                 renamed_from=('scenario_start_on_reply',)),
    'mock.amplitude_m': Param(0.005, 'mock poke amplitude [m]', lo=0.0, hi=0.5,
                              renamed_from=('scenario_amplitude_m',)),
    'mock.frequency_hz': Param(1.0, 'mock poke / circle frequency [Hz]', lo=0.0, hi=100.0,
                               renamed_from=('scenario_frequency_hz',)),
    'mock.radius_m': Param(0.02, 'mock circle radius [m]', lo=0.0, hi=0.5,
                           renamed_from=('scenario_radius_m',)),
    'mock.user_force_n': Param(1.0, 'mock press user force along the direction [N]', lo=0.0,
                               hi=100.0, renamed_from=('scenario_user_force_n',)),
    'mock.replay_path': Param('', 'mock replay CSV (t,x,y,z[,fx,fy,fz])',
                              renamed_from=('scenario_replay_path',)),
    'mock.replay_bag': Param('', 'mock replay: a rosbag2 MCAP bag (directory or .mcap) whose '
                             'haptic/pose drives the device (with mock.scenario replay)'),
    'mock.fault_after_s': Param(-1.0, 'mock: inject HD_DEVICE_FAULT after this time [s], '
                                '< 0 = never', lo=-1.0, hi=1e6,
                                renamed_from=('mock_fault_after_s',)),
    'summary_path': Param('', 'write the exit summary (ticks, rates, peak force) as JSON here',
                          live=True),
}

SERVO_FIELDS = {
    'coupling.stiffness_n_per_m': 'stiffness_n_per_m',
    'coupling.damping_ns_per_m': 'damping_ns_per_m',
    'coupling.feedforward_gain': 'feedforward_gain',
    'coupling.passivity_margin': 'passivity_margin',
    'coupling.local_model': 'local_model',
    'coupling.local_model_blend_s': 'local_model_blend_s',
    'safety.max_force_n': 'max_force_n',
    'input.timeout_s': 'input_timeout_s',
    'safety.ramp_time_s': 'ramp_time_s',
    'safety.slew_rate_n_per_s': 'slew_rate_n_per_s',
    'safety.max_injected_power_w': 'max_injected_power_w',
    'safety.max_force_reversals_hz': 'max_force_reversals_hz',
    'safety.passivity_controller': 'passivity_controller',
    'servo.realtime_priority': 'realtime_priority',
    'servo.force_record_path': 'force_record_path',
}
"""Parameter -> :class:`~haptic_bridge.servo_core.ServoConfig` field (the live ones and
the two the servo process reads at start)."""

SCENARIO_FIELDS = {
    'mock.scenario': 'kind', 'mock.point': 'point', 'mock.direction': 'direction',
    'mock.depth_m': 'depth_m', 'mock.speed_m_per_s': 'speed_m_per_s',
    'mock.hold_time_s': 'hold_time_s', 'mock.start_delay_s': 'start_delay_s',
    'mock.start_on_reply': 'start_on_reply', 'mock.amplitude_m': 'amplitude_m',
    'mock.frequency_hz': 'frequency_hz', 'mock.radius_m': 'radius_m',
    'mock.user_force_n': 'user_force_n', 'mock.replay_path': 'replay_path',
}
"""Parameter -> :class:`~haptic_bridge.mock.ScenarioConfig` field."""


def _checked(name: str, build):
    try:
        return build()
    except (TypeError, ValueError) as exc:
        raise ValueError(f'parameter {name!r}: {exc}') from None


def device_spec(p: dict) -> DeviceSpec:
    """The device the parameter values ``p`` (``{name: value}``) choose.

    Raises:
        ValueError: A value the device or the mock scenario refuses, naming the parameter.
    """
    fields = {field: p[name] for name, field in SCENARIO_FIELDS.items()}
    if p.get('mock.replay_bag'):   # the bag's poses, read here: the library reads no bags
        fields['replay'] = _checked('mock.replay_bag', lambda: load_pose_trajectory(
            p['mock.replay_bag'], frame_id=p.get('device_frame')))
    scenario = _checked('mock.*', lambda: ScenarioConfig(**fields))
    fault_after = p['mock.fault_after_s']
    return DeviceSpec(kind=p['device'], scenario=scenario,
                      mock_fault_after_s=None if fault_after < 0 else fault_after,
                      library_path=p['openhaptics.library_path'],
                      device_name=p['openhaptics.device_name'])


def servo_config(p: dict) -> ServoConfig:
    """The servo settings of the parameter values ``p``; ValueError naming the group."""
    return _checked('coupling.* / safety.* / servo.*', lambda: ServoConfig(
        **{field: p[name] for name, field in SERVO_FIELDS.items()}))


def bridge_settings(p: dict) -> BridgeSettings:
    """``(device spec, servo settings, servo mode, device frame)`` of the parameter values.

    Raises:
        ValueError: A value refused, naming the parameter (or its group).
    """
    if not p['device_frame']:
        raise ValueError("parameter 'device_frame' must not be empty")
    return device_spec(p), servo_config(p), p['servo.mode'], p['device_frame']


def servo_update(config: ServoConfig, changes: dict) -> Optional[ServoConfig]:
    """``config`` with the servo parameters among ``changes`` (``{name: value}``) applied,
    or None when none of them is one.

    Raises:
        ValueError, TypeError: A value the servo settings refuse, the names in front.
    """
    servo = {SERVO_FIELDS[n]: v for n, v in changes.items() if n in SERVO_FIELDS}
    if not servo:
        return None
    try:
        return dataclasses.replace(config, **servo)
    except (TypeError, ValueError) as exc:
        names = ', '.join(n for n in changes if n in SERVO_FIELDS)
        raise type(exc)(f'{names}: {exc}') from None
