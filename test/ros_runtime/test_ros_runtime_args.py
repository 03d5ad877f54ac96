"""ROS conventions as pure functions: --ros-args, params files, names, discovery env."""
import math

import pytest

from ros_runtime import _select, dds_config, qos, rosargs
from ros_runtime.parameters import (InvalidParameterTypeException, InvalidParameterValueException,
                                    Parameter, ParameterDescriptor, ParameterType, check_value,
                                    infer_type)


# --- --ros-args --------------------------------------------------------------

def test_ros_args_are_split_from_program_args():
    ros, rest = rosargs.parse_ros_args(
        ['prog', 'a', '--ros-args', '-p', 'dt:=0.005', '-r', 'x:=y', '--', 'b',
         '--ros-args', '--params-file', 'f.yaml'])
    assert rest == ['prog', 'a', 'b']
    assert ros.param_rules == [(None, 'dt', 0.005)]
    assert ros.remaps == [rosargs.Remap('x', 'y')]
    assert ros.params_files == ['f.yaml']


def test_no_args_and_none_are_fine():
    assert rosargs.parse_ros_args(None)[1] == []
    assert rosargs.parse_ros_args(['prog'])[1] == ['prog']


@pytest.mark.parametrize('text, expected', [
    ('1', 1), ('1.0', 1.0), ('-2.5e-3', -2.5e-3), ('1e3', 1000.0), ('true', True),
    ('False', False), ('abc', 'abc'), ('[1, 2]', [1, 2]), ('[0.5, 1.5]', [0.5, 1.5]),
    ("'1'", '1'), ('', ''), ('haptic_base', 'haptic_base'),
])
def test_parameter_values_are_typed_like_yaml(text, expected):
    value = rosargs.parse_parameter_value(text)
    assert value == expected and type(value) is type(expected)


def test_node_specific_param_and_remap_rules():
    ros, _ = rosargs.parse_ros_args(
        ['p', '--ros-args', '-p', 'sim:k:=2', '-p', 'k:=1', '-r', 'bridge:a:=b',
         '-r', 'sim:__node:=sim2', '-r', '__ns:=/lab'])
    assert ros.parameter_overrides('/lab/sim') == {'k': 1}  # later rule wins
    assert ros.param_rules[0] == ('sim', 'k', 2)
    assert ros.remaps[0] == rosargs.Remap('a', 'b', 'bridge')
    assert ros.node_name_override('sim') == 'sim2'
    assert ros.node_name_override('bridge') is None
    assert ros.namespace_override('anything') == '/lab'


@pytest.mark.parametrize('argv, match', [
    (['p', '--ros-args', '--bogus'], 'bogus'),
    (['p', '--ros-args', '-p'], 'needs a value'),
    (['p', '--ros-args', '-p', 'novalue'], ':='),
    (['p', '--ros-args', '-r', 'a:='], 'empty replacement'),
    (['p', '--ros-args', '--log-level', 'loud'], 'debug'),
])
def test_bad_ros_args_raise_with_the_offender(argv, match):
    with pytest.raises(ValueError, match=match):
        rosargs.parse_ros_args(argv)


def test_log_levels():
    ros, _ = rosargs.parse_ros_args(['p', '--ros-args', '--log-level', 'DEBUG',
                                     '--log-level', 'sim:=error'])
    assert ros.log_levels == {'': rosargs.LogLevel.DEBUG, 'sim': rosargs.LogLevel.ERROR}


# --- params files ------------------------------------------------------------

PARAMS_YAML = """
/**:
  ros__parameters:
    use_sim_time: false
    common: 1
simulator:
  ros__parameters:
    dt: 0.001
    device_to_scene:
      translation: [0.0, 0.0, 0.1]
      scale: 2.0
/lab/simulator:
  ros__parameters:
    dt: 0.002
/lab:
  bridge:
    ros__parameters:
      rate: 1000.0
/lab/*:
  ros__parameters:
    in_lab: true
"""


def test_params_file_selectors_and_nesting(tmp_path):
    path = tmp_path / 'params.yaml'
    path.write_text(PARAMS_YAML)
    root = rosargs.load_params_file(str(path), '/simulator')
    assert root == {'use_sim_time': False, 'common': 1, 'dt': 0.001,
                    'device_to_scene.translation': [0.0, 0.0, 0.1],
                    'device_to_scene.scale': 2.0}
    lab = rosargs.load_params_file(str(path), '/lab/simulator')
    assert lab == {'use_sim_time': False, 'common': 1, 'dt': 0.002, 'in_lab': True}
    bridge = rosargs.load_params_file(str(path), '/lab/bridge')
    assert bridge == {'use_sim_time': False, 'common': 1, 'rate': 1000.0, 'in_lab': True}
    other = rosargs.load_params_file(str(path), '/other/node')
    assert other == {'use_sim_time': False, 'common': 1}


def test_params_file_then_command_line(tmp_path):
    path = tmp_path / 'p.yaml'
    path.write_text(PARAMS_YAML)
    ros, _ = rosargs.parse_ros_args(['p', '--ros-args', '--params-file', str(path),
                                     '-p', 'dt:=0.005'])
    # rcl's precedence (checked against rclpy 7.1): the file's /** section comes first,
    # the global -p joins it, and the later 'simulator:' section wins.
    assert ros.parameter_overrides('/simulator')['dt'] == 0.001
    assert ros.parameter_overrides('/other/node')['dt'] == 0.005
    assert ros.parameter_overrides('/simulator')['device_to_scene.scale'] == 2.0
    named, _ = rosargs.parse_ros_args(['p', '--ros-args', '--params-file', str(path),
                                       '-p', 'simulator:dt:=0.005'])
    assert named.parameter_overrides('/simulator')['dt'] == 0.005


def test_params_precedence_follows_first_appearance_of_each_selector(tmp_path):
    # Each case checked with rclpy 7.1 (Jazzy): Node('simulator') with these arguments.
    only_node = tmp_path / 'node.yaml'
    only_node.write_text('simulator:\n  ros__parameters:\n    dt: 0.001\n')
    both = tmp_path / 'both.yaml'
    both.write_text('/**:\n  ros__parameters:\n    common: 1\n'
                    'simulator:\n  ros__parameters:\n    dt: 0.001\n')
    cases = [
        (['--params-file', str(both), '-p', 'dt:=0.005'], 0.001),
        (['-p', 'dt:=0.005', '--params-file', str(only_node)], 0.001),
        (['--params-file', str(only_node), '-p', 'dt:=0.005'], 0.005),
        (['--params-file', str(both), '-p', 'simulator:dt:=0.005'], 0.005),
        (['-p', 'dt:=0.005', '--params-file', str(both)], 0.001),
    ]
    for args, dt in cases:
        ros, _ = rosargs.parse_ros_args(['p', '--ros-args', *args])
        assert ros.parameter_overrides('/simulator')['dt'] == dt, args


@pytest.mark.parametrize('text, match', [
    ('[1, 2]', 'mapping of node names'),
    ('node:\n  ros__parameters: 3\n', 'must be a mapping'),
    ('node:\n  dt: 3\n', 'ros__parameters'),
    ('node: {ros__parameters: {a: [1, }', 'not valid YAML'),
])
def test_bad_params_file_names_the_file(tmp_path, text, match):
    path = tmp_path / 'bad.yaml'
    path.write_text(text)
    with pytest.raises(ValueError, match=match) as info:
        rosargs.load_params_file(str(path), '/node')
    assert 'bad.yaml' in str(info.value)


def test_missing_params_file():
    with pytest.raises(ValueError, match='cannot read'):
        rosargs.load_params_file('/nonexistent/x.yaml', '/n')


@pytest.mark.parametrize('selector, name, expected', [
    ('/**', '/a/b/c', True), ('/**', '/n', True), ('n', '/n', True), ('n', '/lab/n', False),
    ('/lab/n', '/lab/n', True), ('/lab/*', '/lab/n', True), ('/lab/*', '/lab/x/n', False),
    ('/**/n', '/lab/x/n', True), ('/**/n', '/n', True), ('/lab/**', '/lab/x/n', True),
])
def test_node_selectors(selector, name, expected):
    assert rosargs.node_selector_matches(selector, name) is expected


# --- names -------------------------------------------------------------------

@pytest.mark.parametrize('name, ns, expected', [
    ('haptic/pose', '/', '/haptic/pose'),
    ('haptic/pose', '/lab', '/lab/haptic/pose'),
    ('haptic/pose', 'lab/', '/lab/haptic/pose'),
    ('/diagnostics', '/lab', '/diagnostics'),
    ('~/state', '/lab', '/lab/sim/state'),
    ('~', '/', '/sim'),
    ('{node}/out', '/lab', '/lab/sim/out'),
])
def test_topic_expansion(name, ns, expected):
    assert rosargs.expand_topic_name(name, 'sim', ns) == expected


@pytest.mark.parametrize('name', ['', 'a//b', 'a/', '1abc', 'a b', 'a/-b'])
def test_invalid_topic_names_raise(name):
    with pytest.raises(ValueError, match='topic name'):
        rosargs.expand_topic_name(name, 'sim', '/')


def test_remaps_match_on_expanded_names_first_rule_wins():
    remaps = [rosargs.Remap('other:haptic/pose'.split(':')[1], '/x', 'other'),
              rosargs.Remap('/lab/haptic/pose', '/device/pose'),
              rosargs.Remap('haptic/pose', '/never')]
    assert rosargs.resolve_topic_name('haptic/pose', 'sim', '/lab', remaps) == '/device/pose'
    assert rosargs.resolve_topic_name('haptic/pose', 'other', '/lab', remaps) == '/x'
    relative = [rosargs.Remap('mesh/marker', 'viz/mesh')]
    assert rosargs.resolve_topic_name('mesh/marker', 'sim', '/lab', relative) == '/lab/viz/mesh'
    assert rosargs.dds_topic_name('/lab/viz/mesh') == 'rt/lab/viz/mesh'


@pytest.mark.parametrize('ns, expected', [(None, '/'), ('', '/'), ('lab', '/lab'),
                                          ('/a/b/', '/a/b')])
def test_namespace_normalisation(ns, expected):
    assert rosargs.normalize_namespace(ns) == expected


def test_bad_node_name_and_namespace():
    with pytest.raises(ValueError, match='node name'):
        rosargs.validate_node_name('my-node')
    with pytest.raises(ValueError, match='namespace'):
        rosargs.normalize_namespace('/a/9b')


# --- parameters --------------------------------------------------------------

def test_parameter_types_are_inferred_like_rclpy():
    assert infer_type(True) is ParameterType.BOOL
    assert infer_type(3) is ParameterType.INTEGER
    assert infer_type(3.0) is ParameterType.DOUBLE
    assert infer_type('x') is ParameterType.STRING
    assert infer_type([1.0, 2.0]) is ParameterType.DOUBLE_ARRAY
    assert infer_type([1, 2]) is ParameterType.INTEGER_ARRAY
    assert infer_type(['a']) is ParameterType.STRING_ARRAY
    assert infer_type([True]) is ParameterType.BOOL_ARRAY
    with pytest.raises(TypeError, match='one type'):
        infer_type([1, 'a'])
    with pytest.raises(TypeError, match='dict'):
        infer_type({'a': 1})
    np = pytest.importorskip('numpy')
    assert infer_type(np.float64(1.0)) is ParameterType.DOUBLE
    assert infer_type(np.int64(1)) is ParameterType.INTEGER


def test_check_value_type_and_ranges():
    d = ParameterDescriptor(floating_point_range=(0.0, 1.0))
    check_value('k', 0.5, ParameterType.DOUBLE, d)
    check_value('k', 1.0 + 1e-12, ParameterType.DOUBLE, d)  # rclpy's isclose tolerance
    with pytest.raises(InvalidParameterValueException, match="'k'.*range"):
        check_value('k', 1.5, ParameterType.DOUBLE, d)
    with pytest.raises(InvalidParameterValueException, match="'k'.*finite"):
        check_value('k', math.nan, ParameterType.DOUBLE, d)
    with pytest.raises(InvalidParameterTypeException, match="'k'.*INTEGER.*DOUBLE.*1.0"):
        check_value('k', 1, ParameterType.DOUBLE, d)
    i = ParameterDescriptor(integer_range=(0, 10, 2))
    check_value('n', 4, ParameterType.INTEGER, i)
    with pytest.raises(InvalidParameterValueException, match="'n'.*step"):
        check_value('n', 3, ParameterType.INTEGER, i)
    check_value('n', 'x', ParameterType.INTEGER, ParameterDescriptor(dynamic_typing=True))


def test_descriptor_validates_its_ranges():
    with pytest.raises(ValueError, match='floating_point_range'):
        ParameterDescriptor(floating_point_range=(1.0, 0.0))
    with pytest.raises(ValueError, match='integer_range'):
        ParameterDescriptor(integer_range=(1,))
    assert ParameterDescriptor(floating_point_range=[0, 1]).floating_point_range == (0, 1, 0)


def test_parameter_object():
    p = Parameter('dt', value=0.01)
    assert (p.name, p.type_, p.value) == ('dt', Parameter.Type.DOUBLE, 0.01)
    assert Parameter('dt', Parameter.Type.DOUBLE, 0.01) == p


# --- discovery environment ---------------------------------------------------

def test_default_subnet_needs_no_config():
    assert dds_config.discovery_config_xml({}) is None
    assert dds_config.cyclonedds_uri({}) is None
    assert dds_config.cyclonedds_uri({'CYCLONEDDS_URI': 'file:///x.xml'}) == 'file:///x.xml'


def test_localhost_config_like_rmw_cyclonedds():
    xml = dds_config.discovery_config_xml({'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST',
                                           'ROS_STATIC_PEERS': '10.0.0.5; host.example'})
    assert '<AllowMulticast>false</AllowMulticast>' in xml
    assert '<NetworkInterface address="127.0.0.1"/>' in xml
    assert '<ParticipantIndex>auto</ParticipantIndex>' in xml
    assert '<MaxAutoParticipantIndex>32</MaxAutoParticipantIndex>' in xml
    assert ('<Peers><Peer address="localhost"/><Peer address="10.0.0.5"/>'
            '<Peer address="host.example"/></Peers>') in xml


def test_localhost_only_overrides_range_and_drops_peers():
    env = {'ROS_LOCALHOST_ONLY': '1', 'ROS_AUTOMATIC_DISCOVERY_RANGE': 'SUBNET',
           'ROS_STATIC_PEERS': '10.0.0.5'}
    assert dds_config.discovery_settings(env) == (dds_config.DiscoveryRange.LOCALHOST, [])


def test_subnet_with_peers_off_and_system_default():
    subnet = dds_config.discovery_config_xml({'ROS_STATIC_PEERS': '10.0.0.5'})
    assert '<Peer address="10.0.0.5"/>' in subnet and 'AllowMulticast' not in subnet
    off = dds_config.discovery_config_xml({'ROS_AUTOMATIC_DISCOVERY_RANGE': 'OFF',
                                           'ROS_STATIC_PEERS': '10.0.0.5'}, pid=42)
    assert '<Tag>ros_discovery_off_42</Tag>' in off and 'Peer' not in off
    assert '<AllowMulticast>false</AllowMulticast>' in off
    assert dds_config.discovery_config_xml({'ROS_AUTOMATIC_DISCOVERY_RANGE': 'SYSTEM_DEFAULT',
                                            'ROS_STATIC_PEERS': '10.0.0.5'}) is None
    # An unknown value means localhost, as in rcl.
    assert dds_config.discovery_settings({'ROS_AUTOMATIC_DISCOVERY_RANGE': 'bogus'})[0] is (
        dds_config.DiscoveryRange.LOCALHOST)


def test_user_cyclonedds_uri_comes_last_so_it_wins():
    uri = dds_config.cyclonedds_uri({'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST',
                                     'CYCLONEDDS_URI': 'file:///mine.xml'})
    generated, user = uri.rsplit(',', 1)
    assert user == 'file:///mine.xml'
    assert '<Peer address="localhost"/>' in generated
    assert 'NetworkInterface' not in generated  # interfaces are the user's choice then


def test_domain_id():
    assert dds_config.domain_id_from_env({}) == 0
    assert dds_config.domain_id_from_env({'ROS_DOMAIN_ID': '42'}) == 42
    for bad in ('x', '300', '-1'):
        with pytest.raises(ValueError, match='ROS_DOMAIN_ID'):
            dds_config.domain_id_from_env({'ROS_DOMAIN_ID': bad})


# --- backend choice and QoS --------------------------------------------------

def test_backend_choice():
    assert _select.choose_backend({}, rclpy_available=True) == 'rclpy'
    assert _select.choose_backend({}, rclpy_available=False) == 'cyclonedds'
    env = {_select.ENV_VAR: 'cyclonedds'}
    assert _select.choose_backend(env, rclpy_available=True) == 'cyclonedds'
    with pytest.raises(ImportError, match='rclpy'):
        _select.choose_backend({_select.ENV_VAR: 'rclpy'}, rclpy_available=False)
    with pytest.raises(ValueError, match=_select.ENV_VAR):
        _select.choose_backend({_select.ENV_VAR: 'zenoh'}, rclpy_available=False)


def test_qos_profiles_match_rclpy_defaults():
    assert (qos.QOS_DEFAULT.depth, qos.QOS_DEFAULT.reliability, qos.QOS_DEFAULT.durability) == (
        10, qos.ReliabilityPolicy.RELIABLE, qos.DurabilityPolicy.VOLATILE)
    assert (qos.QOS_SENSOR_DATA.depth, qos.QOS_SENSOR_DATA.reliability) == (
        5, qos.ReliabilityPolicy.BEST_EFFORT)
    assert (qos.QOS_LATCHED.depth, qos.QOS_LATCHED.durability) == (
        1, qos.DurabilityPolicy.TRANSIENT_LOCAL)
    assert qos.as_profile(7) == qos.QoSProfile(depth=7)
    with pytest.raises(ValueError, match='depth'):
        qos.QoSProfile(depth=0)
    with pytest.raises(TypeError, match='qos_profile'):
        qos.as_profile('reliable')
