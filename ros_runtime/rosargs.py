"""ROS 2 command-line conventions as pure functions (no DDS, no rclpy).

Parses the ``--ros-args`` section the way rcl does::

    prog a b --ros-args -p dt:=0.005 --params-file sim.yaml \
        -r haptic/pose:=/device/pose -r __ns:=/lab -r __node:=sim2 --log-level debug -- c

and resolves topic names the way rcl_expand_topic_name + remapping do, so
that ``'haptic/pose'`` in node ``/lab/sim2`` becomes ``/lab/haptic/pose``
(DDS topic ``rt/lab/haptic/pose``).

Example:
    >>> ros, rest = parse_ros_args(['prog', '--ros-args', '-p', 'k:=2.5'])
    >>> ros.parameter_overrides('/sim')['k'], rest
    (2.5, ['prog'])
"""
import enum
import re
from dataclasses import dataclass, field
from typing import Any, Dict, List, Optional, Sequence, Tuple

import yaml

__all__ = [
    'Remap', 'RosArgs', 'parse_ros_args', 'parse_parameter_value', 'load_params_file',
    'params_from_yaml', 'params_sections', 'load_params_sections', 'node_selector_matches',
    'normalize_namespace', 'validate_node_name',
    'expand_topic_name', 'resolve_topic_name', 'dds_topic_name', 'LogLevel',
]


class LogLevel(enum.IntEnum):
    """rcutils severities."""

    UNSET = 0
    DEBUG = 10
    INFO = 20
    WARN = 30
    ERROR = 40
    FATAL = 50


@dataclass(frozen=True)
class Remap:
    """One ``-r [node:]from:=to`` rule; ``from_`` may be ``__ns`` or ``__node``."""

    from_: str
    to: str
    node: Optional[str] = None


@dataclass
class RosArgs:
    """The parsed ROS arguments of a process.

    Attributes:
        param_rules: ``-p`` rules in order, as (node name or None, name, value).
        params_files: ``--params-file`` paths in order.
        remaps: ``-r`` rules in order.
        log_levels: ``--log-level`` rules: logger name ('' for the default) -> level.
        enclave: ``--enclave`` value, None when not given.
        param_order: 'file' / 'rule' for each params file and ``-p`` rule, in
            command-line order (rcl's precedence depends on it).
    """

    param_rules: List[Tuple[Optional[str], str, Any]] = field(default_factory=list)
    params_files: List[str] = field(default_factory=list)
    remaps: List[Remap] = field(default_factory=list)
    log_levels: Dict[str, LogLevel] = field(default_factory=dict)
    enclave: Optional[str] = None
    param_order: List[str] = field(default_factory=list)

    def node_name_override(self, node_name: str) -> Optional[str]:
        """The ``__node`` remap that applies to a node created as ``node_name``."""
        for rule in self.remaps:
            if rule.from_ in ('__node', '__name') and rule.node in (None, node_name):
                return rule.to
        return None

    def namespace_override(self, node_name: str) -> Optional[str]:
        """The ``__ns`` remap that applies to a node created as ``node_name``."""
        for rule in self.remaps:
            if rule.from_ == '__ns' and rule.node in (None, node_name):
                return rule.to
        return None

    def parameter_overrides(self, fully_qualified_node_name: str) -> Dict[str, Any]:
        """Parameter values for one node, with rcl's precedence.

        rcl parses ``--params-file`` sections and ``-p`` rules, in command-line
        order, into one table keyed by node selector (a ``-p name:=v`` rule is
        selector ``/**``, ``-p node:name:=v`` is ``node``); within a selector a
        later assignment wins. rclpy then applies the selectors that match the
        node in the order each first appeared. So a ``simulator:`` section of a
        params file beats a later global ``-p`` unless that rule names the node
        (``-p simulator:name:=value``), as with ``ros2 run`` under rclpy.

        Args:
            fully_qualified_node_name: e.g. ``'/lab/simulator'``.
        """
        table: Dict[str, Dict[str, Any]] = {}

        def add(selector: str, values: Dict[str, Any]) -> None:
            key = selector if selector.startswith('/') else '/' + selector
            table.setdefault(key, {}).update(values)

        rules = iter(self.param_rules)
        files = iter(self.params_files)
        for kind in self.param_order or (['file'] * len(self.params_files)
                                         + ['rule'] * len(self.param_rules)):
            if kind == 'file':
                for selector, values in load_params_sections(next(files)):
                    add(selector, values)
            else:
                node, name, value = next(rules)
                add(node if node is not None else '/**', {name: value})
        values: Dict[str, Any] = {}
        for selector, section in table.items():
            if node_selector_matches(selector, fully_qualified_node_name):
                values.update(section)
        return values


_FLAGS_WITH_VALUE = {'-p', '--param', '-r', '--remap', '--params-file', '--log-level',
                     '-e', '--enclave', '--log-file-name'}
_FLAGS_ALONE = {'--enable-rosout-logs', '--disable-rosout-logs', '--enable-stdout-logs',
                '--disable-stdout-logs', '--enable-external-lib-logs',
                '--disable-external-lib-logs'}


def parse_parameter_value(text: str) -> Any:
    """Type a ``-p`` value as rcl does (YAML): ``'1'`` int, ``'1.0'`` float, ``'true'`` bool.

    Args:
        text: the part after ``:=``.

    Returns:
        bool, int, float, str, or a list of one of them.
    """
    try:
        value = yaml.safe_load(text) if text.strip() else text
    except yaml.YAMLError:
        return text
    if value is None:
        return text
    if isinstance(value, str):
        quoted = text.strip()[:1] in ('"', "'")
        return value if quoted else _number_or_text(value)
    if isinstance(value, list):
        return [_number_or_text(v) if isinstance(v, str) else v for v in value]
    if isinstance(value, (bool, int, float)):
        return value
    return text


_FLOAT_RE = re.compile(r'^[-+]?(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?$')


def _number_or_text(text: str):
    # YAML 1.1 reads '1e3' as a string; rcl's parser (strtod) reads a double.
    if _FLOAT_RE.match(text.strip()):
        return float(text)
    return text


def _split_rule(flag: str, rule: str) -> Tuple[Optional[str], str, str]:
    if ':=' not in rule:
        raise ValueError(f'{flag} {rule!r}: expected [node:]name:=value')
    lhs, rhs = rule.split(':=', 1)
    node = None
    if ':' in lhs:
        node, lhs = lhs.split(':', 1)
        if not node:
            raise ValueError(f'{flag} {rule!r}: empty node name before ":"')
    if not lhs:
        raise ValueError(f'{flag} {rule!r}: empty name before ":="')
    return node, lhs, rhs


def parse_ros_args(argv: Optional[Sequence[str]]) -> Tuple[RosArgs, List[str]]:
    """Split argv into ROS arguments and the rest (``rclpy.utilities.remove_ros_args``).

    Args:
        argv: full argument vector including the program name, or None.

    Returns:
        (parsed ROS arguments, argv without the ROS sections).

    Raises:
        ValueError: unknown flag or malformed rule inside ``--ros-args``.
    """
    ros = RosArgs()
    rest: List[str] = []
    args = list(argv or [])
    i, in_ros = 0, False
    while i < len(args):
        arg = args[i]
        if arg == '--ros-args':
            in_ros = True
        elif in_ros and arg == '--':
            in_ros = False
        elif not in_ros:
            rest.append(arg)
        elif arg in _FLAGS_ALONE:
            pass
        elif arg in _FLAGS_WITH_VALUE:
            if i + 1 >= len(args):
                raise ValueError(f'--ros-args: {arg} needs a value')
            i += 1
            _apply_flag(ros, arg, args[i])
        else:
            raise ValueError(
                f'--ros-args: unknown argument {arg!r} (use -p, -r, --params-file, '
                f'--log-level, -e; end the ROS section with --)')
        i += 1
    return ros, rest


def _apply_flag(ros: RosArgs, flag: str, value: str) -> None:
    if flag in ('-p', '--param'):
        node, name, text = _split_rule(flag, value)
        ros.param_rules.append((node, name, parse_parameter_value(text)))
        ros.param_order.append('rule')
    elif flag in ('-r', '--remap'):
        node, lhs, rhs = _split_rule(flag, value)
        if not rhs:
            raise ValueError(f'{flag} {value!r}: empty replacement after ":="')
        ros.remaps.append(Remap(lhs, rhs, node))
    elif flag == '--params-file':
        ros.params_files.append(value)
        ros.param_order.append('file')
    elif flag == '--log-level':
        logger, level = ('', value) if ':=' not in value else value.split(':=', 1)
        try:
            ros.log_levels[logger] = LogLevel[level.upper()]
        except KeyError:
            raise ValueError(
                f'--log-level {value!r}: level must be one of debug, info, warn, error, fatal'
            ) from None
    elif flag in ('-e', '--enclave'):
        ros.enclave = value


def node_selector_matches(selector: str, fully_qualified_node_name: str) -> bool:
    """Whether a params-file key (``/**``, ``node``, ``/ns/node``, ``/ns/*``) selects a node."""
    if not selector.startswith('/'):
        selector = '/' + selector  # rcl reads a relative key from the root namespace
    pattern = ''
    for token in selector.strip('/').split('/'):
        if token == '**':
            pattern += '(/[^/]+)*'
        else:
            pattern += '/' + re.escape(token).replace(r'\*', '[^/]*')
    return re.fullmatch(pattern or '/', fully_qualified_node_name) is not None


def _flatten(prefix: str, tree: Dict[str, Any], out: Dict[str, Any]) -> None:
    for key, value in tree.items():
        name = f'{prefix}.{key}' if prefix else str(key)
        if isinstance(value, dict):
            _flatten(name, value, out)
        else:
            out[name] = value


def params_sections(document: Any, *, source: str = 'params file'
                    ) -> List[Tuple[str, Dict[str, Any]]]:
    """The ``(node selector, parameters)`` sections of a ROS-shaped YAML document.

    Keys may be node selectors with ``ros__parameters`` below, optionally nested
    under namespace keys; nested parameter dicts become dotted names. Sections
    come in document order.
    """
    if document is None:
        return []
    if not isinstance(document, dict):
        raise ValueError(f'{source}: top level must be a mapping of node names')
    sections: List[Tuple[str, Dict[str, Any]]] = []

    def walk(path: str, tree: Dict[str, Any]) -> None:
        for key, value in tree.items():
            if key == 'ros__parameters':
                if not isinstance(value, dict):
                    raise ValueError(f'{source}: {path or "/"}: ros__parameters must be a mapping')
                flat: Dict[str, Any] = {}
                _flatten('', value, flat)
                sections.append((path, flat))
            elif isinstance(value, dict):
                key = str(key)
                walk(key if not path else path.rstrip('/') + '/' + key.lstrip('/'), value)
            else:
                raise ValueError(
                    f'{source}: {path}/{key}: expected a node key with ros__parameters below')
    walk('', document)
    return sections


def params_from_yaml(document: Any, fully_qualified_node_name: str, *,
                     source: str = 'params file') -> Dict[str, Any]:
    """Parameters for one node from a ROS-shaped YAML document (already loaded).

    Later matching sections override earlier ones.
    """
    out: Dict[str, Any] = {}
    for selector, values in params_sections(document, source=source):
        if node_selector_matches(selector, fully_qualified_node_name):
            out.update(values)
    return out


def _read_params_file(path: str) -> Any:
    try:
        with open(path, encoding='utf-8') as stream:
            return yaml.safe_load(stream)
    except OSError as exc:
        raise ValueError(f'--params-file {path!r}: cannot read: {exc.strerror}') from None
    except yaml.YAMLError as exc:
        raise ValueError(f'--params-file {path!r}: not valid YAML: {exc}') from None


def load_params_sections(path: str) -> List[Tuple[str, Dict[str, Any]]]:
    """The ``(selector, parameters)`` sections of a ``--params-file``, in file order."""
    return params_sections(_read_params_file(path), source=f'--params-file {path!r}')


def load_params_file(path: str, fully_qualified_node_name: str) -> Dict[str, Any]:
    """Parameters for one node from a ``--params-file`` YAML file."""
    return params_from_yaml(_read_params_file(path), fully_qualified_node_name,
                            source=f'--params-file {path!r}')


_TOKEN_RE = re.compile(r'^[A-Za-z_][A-Za-z0-9_]*$')


def validate_node_name(name: str) -> str:
    """Return ``name`` if it is a valid ROS node name, else raise ValueError."""
    if not isinstance(name, str) or not _TOKEN_RE.match(name):
        raise ValueError(
            f'node name {name!r}: use letters, digits and underscores, not starting with a digit')
    return name


def normalize_namespace(namespace: Optional[str]) -> str:
    """``None``/``''`` -> ``'/'``; ``'lab'`` -> ``'/lab'``; validates the tokens."""
    if not namespace:
        return '/'
    if not namespace.startswith('/'):
        namespace = '/' + namespace
    namespace = namespace.rstrip('/') or '/'
    if namespace != '/':
        for token in namespace[1:].split('/'):
            if not _TOKEN_RE.match(token):
                raise ValueError(f'namespace {namespace!r}: invalid token {token!r}')
    return namespace


def expand_topic_name(name: str, node_name: str, namespace: str) -> str:
    """Fully qualified name of a topic as rcl_expand_topic_name gives it.

    ``'~/x'`` -> ``'/ns/node/x'``, ``'x'`` -> ``'/ns/x'``, ``'/x'`` stays;
    ``{node}`` and ``{ns}`` / ``{namespace}`` are substituted.

    Raises:
        ValueError: the name is empty or has invalid tokens.
    """
    if not isinstance(name, str) or not name:
        raise ValueError(f'topic name {name!r}: must be a non-empty string')
    ns = normalize_namespace(namespace)
    expanded = (name.replace('{node}', node_name).replace('{namespace}', ns)
                .replace('{ns}', ns))
    private = (ns.rstrip('/') + '/' + node_name)
    if expanded == '~':
        expanded = private
    elif expanded.startswith('~/'):
        expanded = private + expanded[1:]
    elif not expanded.startswith('/'):
        expanded = ns.rstrip('/') + '/' + expanded
    if '//' in expanded:
        raise ValueError(f'topic name {name!r}: must not contain "//"')
    if expanded != '/' and expanded.endswith('/'):
        raise ValueError(f'topic name {name!r}: must not end with "/"')
    for token in expanded[1:].split('/'):
        if not _TOKEN_RE.match(token):
            raise ValueError(
                f'topic name {name!r}: token {token!r} must be letters, digits, underscores, '
                'not starting with a digit')
    return expanded


def resolve_topic_name(name: str, node_name: str, namespace: str,
                       remaps: Sequence[Remap] = ()) -> str:
    """Expanded topic name with the first matching remap rule applied."""
    expanded = expand_topic_name(name, node_name, namespace)
    for rule in remaps:
        if rule.from_ in ('__ns', '__node', '__name'):
            continue
        if rule.node is not None and rule.node != node_name:
            continue
        if expand_topic_name(rule.from_, node_name, namespace) == expanded:
            return expand_topic_name(rule.to, node_name, namespace)
    return expanded


def dds_topic_name(fully_qualified_name: str) -> str:
    """``'/haptic/pose'`` -> ``'rt/haptic/pose'`` (ROS 2 topic prefix on DDS)."""
    return 'rt' + fully_qualified_name

