"""The six parameter services and /parameter_events of a Cyclone DDS node.

Named and behaving as rclpy 7.1.3's ``ParameterService`` (parameter_service.py)
over the node's own parameter store, so ``ros2 param list|get|set|describe|
dump|delete`` work against our nodes:

- ``<node>/list_parameters``: names (and dotted prefixes) matching the
  request's prefixes and depth, as ``Node.list_parameters``;
- ``<node>/get_parameters``: one ParameterValue per name; if a name is not
  declared (or declared without a value) the reply holds no values at all;
- ``<node>/set_parameters``: each parameter set on its own, a result each,
  the reason in the result when refused (type, range, read-only, the node's
  on-set callbacks, not declared);
- ``<node>/set_parameters_atomically``: all or none, one result;
- ``<node>/describe_parameters``: descriptors; an undeclared name empties it;
- ``<node>/get_parameter_types``: ParameterType values; likewise.

With ``allow_undeclared_parameters`` undeclared names read as NOT_SET and a
default descriptor, as in rclpy. Every declare, set and delete publishes an
``rcl_interfaces/msg/ParameterEvent`` on ``/parameter_events`` naming the
node by its fully qualified name.
"""
from typing import Any, List, Sequence, Tuple

from ros_runtime import _idl_rcl_interfaces as rcl
from ros_runtime.parameters import (VALUE_FIELDS, Parameter, ParameterDescriptor,
                                    ParameterNotDeclaredException, ParameterType,
                                    ParameterUninitializedException, SetParametersResult)
from ros_runtime.qos import QOS_PARAMETERS

__all__ = ['SERVICE_SUFFIXES', 'value_to_msg', 'value_from_msg', 'parameter_to_msg',
           'descriptor_to_msg', 'list_parameter_names', 'ParameterService',
           'parameter_event']

SERVICE_SUFFIXES = ('describe_parameters', 'get_parameters', 'get_parameter_types',
                    'list_parameters', 'set_parameters', 'set_parameters_atomically')
"""Service names under the node name, in the order rclpy creates them."""

_SEPARATOR = '.'

def value_to_msg(type_: ParameterType, value: Any) -> rcl.ParameterValue:
    """rcl_interfaces/msg/ParameterValue of a typed value (None: NOT_SET)."""
    msg = rcl.ParameterValue()
    if value is None or type_ is ParameterType.NOT_SET:
        return msg
    msg.type = int(type_)
    name = VALUE_FIELDS[type_]
    if type_ is ParameterType.BYTE_ARRAY:
        value = [bytes((b,)) if isinstance(b, int) else bytes(b) for b in value]
    elif name.endswith('array_value'):
        value = list(value)
    setattr(msg, name, value)
    return msg


def value_from_msg(msg: rcl.ParameterValue) -> Tuple[ParameterType, Any]:
    """(type, Python value) of a ParameterValue.

    Raises:
        ValueError: an unknown ``type``.
    """
    try:
        type_ = ParameterType(msg.type)
    except ValueError:
        raise ValueError(f'ParameterValue.type {msg.type} is not a ParameterType') from None
    if type_ is ParameterType.NOT_SET:
        return type_, None
    value = getattr(msg, VALUE_FIELDS[type_])
    if type_ is ParameterType.BYTE_ARRAY:
        value = [bytes(v) for v in value]
    elif VALUE_FIELDS[type_].endswith('array_value'):
        value = list(value)
    return type_, value


def parameter_to_msg(parameter: Parameter) -> rcl.Parameter:
    """rcl_interfaces/msg/Parameter of a Parameter."""
    return rcl.Parameter(name=parameter.name,
                         value=value_to_msg(parameter.type_, parameter.value))


def descriptor_to_msg(name: str, type_: ParameterType,
                      descriptor: ParameterDescriptor) -> rcl.ParameterDescriptor:
    """rcl_interfaces/msg/ParameterDescriptor of a declared parameter."""
    msg = rcl.ParameterDescriptor(
        name=name, type=int(type_), description=descriptor.description,
        additional_constraints=descriptor.additional_constraints,
        read_only=descriptor.read_only, dynamic_typing=descriptor.dynamic_typing)
    if descriptor.floating_point_range is not None:
        lo, hi, step = descriptor.floating_point_range
        msg.floating_point_range = [rcl.FloatingPointRange(
            from_value=float(lo), to_value=float(hi), step=float(step))]
    if descriptor.integer_range is not None:
        lo, hi, step = descriptor.integer_range
        msg.integer_range = [rcl.IntegerRange(from_value=int(lo), to_value=int(hi),
                                              step=int(step))]
    return msg


def list_parameter_names(names: Sequence[str], prefixes: Sequence[str],
                         depth: int) -> rcl.ListParametersResult:
    """rclpy's Node.list_parameters over ``names`` (depth 0: recursive).

    Raises:
        ValueError: negative depth.
    """
    if depth < 0:
        raise ValueError('The depth must be greater than or equal to zero')
    recursive = not prefixes and depth == rcl.ListParameters_Request.DEPTH_RECURSIVE
    result = rcl.ListParametersResult()

    def shallow(name: str) -> bool:
        return name.count(_SEPARATOR) < depth

    for name in names:
        if not recursive:
            if not (not prefixes and shallow(name)):
                if not any(name == prefix or (
                        name.startswith(prefix + _SEPARATOR)
                        and (depth == rcl.ListParameters_Request.DEPTH_RECURSIVE
                             or shallow(name[len(prefix) + 1:])))
                        for prefix in prefixes):
                    continue
        result.names.append(name)
        last = name.rfind(_SEPARATOR)
        if last != -1 and name[:last] not in result.prefixes:
            result.prefixes.append(name[:last])
    return result


def _result_msg(result: SetParametersResult) -> rcl.SetParametersResult:
    return rcl.SetParametersResult(successful=bool(getattr(result, 'successful', False)),
                                   reason=str(getattr(result, 'reason', '') or ''))


def parameter_event(node_name: str, stamp, *, new: Sequence[Parameter] = (),
                    changed: Sequence[Parameter] = (),
                    deleted: Sequence[Parameter] = ()) -> rcl.ParameterEvent:
    """rcl_interfaces/msg/ParameterEvent for the fully qualified ``node_name``."""
    return rcl.ParameterEvent(
        stamp=stamp, node=node_name,
        new_parameters=[parameter_to_msg(p) for p in new],
        changed_parameters=[parameter_to_msg(p) for p in changed],
        deleted_parameters=[parameter_to_msg(p) for p in deleted])


class ParameterService:
    """Creates the six parameter services of ``node`` and answers them from its store.

    Args:
        node: a Cyclone backend Node.
    """

    def __init__(self, node):
        self._node = node
        name = node.get_name()
        callbacks = {
            'describe_parameters': (rcl.DescribeParameters, self._describe),
            'get_parameters': (rcl.GetParameters, self._get),
            'get_parameter_types': (rcl.GetParameterTypes, self._get_types),
            'list_parameters': (rcl.ListParameters, self._list),
            'set_parameters': (rcl.SetParameters, self._set),
            'set_parameters_atomically': (rcl.SetParametersAtomically, self._set_atomically),
        }
        self.services = [node.create_service(srv_type, f'{name}/{suffix}', callback,
                                             qos_profile=QOS_PARAMETERS)
                         for suffix, (srv_type, callback) in
                         ((s, callbacks[s]) for s in SERVICE_SUFFIXES)]

    def _describe(self, request, response):
        node = self._node
        for name in request.names:
            try:
                response.descriptors.append(node._rt_describe_msg(name))
            except ParameterNotDeclaredException:
                response.descriptors = []
                return response
        return response

    def _get(self, request, response):
        node = self._node
        for name in request.names:
            if not node.has_parameter(name) and node._rt_allow_undeclared:
                response.values.append(rcl.ParameterValue())
                continue
            try:
                parameter = node.get_parameter(name)
            except (ParameterNotDeclaredException, ParameterUninitializedException):
                response.values = []
                return response
            response.values.append(value_to_msg(parameter.type_, parameter.value))
        return response

    def _get_types(self, request, response):
        node = self._node
        for name in request.names:
            try:
                response.types.append(int(node.get_parameter_type(name)))
            except ParameterNotDeclaredException:
                response.types = []
                return response
        return response

    def _list(self, request, response):
        try:
            response.result = self._node.list_parameters(list(request.prefixes),
                                                         int(request.depth))
        except (TypeError, ValueError):
            response.result = rcl.ListParametersResult()
        return response

    def _parameters(self, messages) -> List[Parameter]:
        parameters = []
        for msg in messages:
            type_, value = value_from_msg(msg.value)
            parameters.append(Parameter(msg.name, type_, value))
        return parameters

    def _set(self, request, response):
        node = self._node
        for msg in request.parameters:
            try:
                parameter = self._parameters([msg])[0]
                result = node.set_parameters_atomically([parameter])
            except ParameterNotDeclaredException as exc:
                result = SetParametersResult(successful=False, reason=str(exc))
            except (TypeError, ValueError) as exc:
                result = SetParametersResult(successful=False, reason=str(exc))
            response.results.append(_result_msg(result))
        return response

    def _set_atomically(self, request, response):
        node = self._node
        try:
            result = node.set_parameters_atomically(self._parameters(request.parameters))
        except ParameterNotDeclaredException as exc:
            result = SetParametersResult(successful=False, reason=str(exc))
        except (TypeError, ValueError) as exc:
            result = SetParametersResult(successful=False, reason=str(exc))
        response.result = _result_msg(result)
        return response
