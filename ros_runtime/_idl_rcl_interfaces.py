"""rcl_interfaces (parameters, logging) and its services as ``@final`` IdlStructs.

The Cyclone DDS backend serves the six parameter services, publishes
``/parameter_events`` and ``/rosout`` with these classes. They follow the
Jazzy ``.msg`` / ``.srv`` definitions field for field (checked by
``test/ros_runtime/test_ros_runtime_msgs.py``), like :mod:`ros_runtime._idl_msgs`.

A service is a class named like rclpy's (``ListParameters``) with the
attributes ``Request``, ``Response`` and ``Event``; it is itself an IdlStruct
``pkg::srv::dds_::Name_`` with the members ``request_message``,
``response_message`` and ``event_message``, which is exactly the service
description REP-2011 hashes, so :func:`ros_runtime.typehash.type_hash` of it
is the service's type hash. The ``*_Event`` types describe the service
introspection topic; they exist here for their type hashes.
"""
from dataclasses import dataclass, field
from typing import List

from cyclonedds.idl import IdlStruct
from cyclonedds.idl.annotations import final
import cyclonedds.idl.types as t

from ros_runtime._codec import install_codec
from ros_runtime._idl_msgs import Time
from ros_runtime._typeinfo import dds_type_name as _typename

__all__ = [
    'ServiceEventInfo',
    'FloatingPointRange', 'IntegerRange', 'ParameterType', 'ParameterValue', 'Parameter',
    'ParameterDescriptor', 'SetParametersResult', 'ListParametersResult', 'ParameterEvent',
    'Log',
    'ListParameters', 'GetParameters', 'SetParameters', 'SetParametersAtomically',
    'DescribeParameters', 'GetParameterTypes',
    'ALL_MESSAGE_TYPES', 'ALL_SERVICE_TYPES',
]


# --- service_msgs ------------------------------------------------------------

@final
@dataclass
class ServiceEventInfo(IdlStruct, typename=_typename('service_msgs/msg/ServiceEventInfo')):
    """service_msgs/msg/ServiceEventInfo: header of a service introspection event."""

    REQUEST_SENT = 0
    REQUEST_RECEIVED = 1
    RESPONSE_SENT = 2
    RESPONSE_RECEIVED = 3

    event_type: t.uint8 = 0
    stamp: Time = field(default_factory=Time)
    client_gid: t.array[t.uint8, 16] = field(default_factory=lambda: [0] * 16)
    sequence_number: t.int64 = 0


# --- rcl_interfaces/msg --------------------------------------------------------

@final
@dataclass
class FloatingPointRange(IdlStruct, typename=_typename('rcl_interfaces/msg/FloatingPointRange')):
    """rcl_interfaces/msg/FloatingPointRange: inclusive [from_value, to_value], step (0: any)."""

    from_value: t.float64 = 0.0
    to_value: t.float64 = 0.0
    step: t.float64 = 0.0


@final
@dataclass
class IntegerRange(IdlStruct, typename=_typename('rcl_interfaces/msg/IntegerRange')):
    """rcl_interfaces/msg/IntegerRange: inclusive [from_value, to_value], step (0: any)."""

    from_value: t.int64 = 0
    to_value: t.int64 = 0
    step: t.uint64 = 0


@final
@dataclass
class ParameterType(IdlStruct, typename=_typename('rcl_interfaces/msg/ParameterType')):
    """rcl_interfaces/msg/ParameterType: the type constants (no fields; rosidl adds one)."""

    PARAMETER_NOT_SET = 0
    PARAMETER_BOOL = 1
    PARAMETER_INTEGER = 2
    PARAMETER_DOUBLE = 3
    PARAMETER_STRING = 4
    PARAMETER_BYTE_ARRAY = 5
    PARAMETER_BOOL_ARRAY = 6
    PARAMETER_INTEGER_ARRAY = 7
    PARAMETER_DOUBLE_ARRAY = 8
    PARAMETER_STRING_ARRAY = 9

    structure_needs_at_least_one_member: t.uint8 = 0


@final
@dataclass
class ParameterValue(IdlStruct, typename=_typename('rcl_interfaces/msg/ParameterValue')):
    """rcl_interfaces/msg/ParameterValue: ``type`` says which ``*_value`` field holds it."""

    type: t.uint8 = 0
    bool_value: bool = False
    integer_value: t.int64 = 0
    double_value: t.float64 = 0.0
    string_value: str = ''
    byte_array_value: t.sequence[t.byte] = field(default_factory=list)
    bool_array_value: t.sequence[bool] = field(default_factory=list)
    integer_array_value: t.sequence[t.int64] = field(default_factory=list)
    double_array_value: t.sequence[t.float64] = field(default_factory=list)
    string_array_value: t.sequence[str] = field(default_factory=list)


@final
@dataclass
class Parameter(IdlStruct, typename=_typename('rcl_interfaces/msg/Parameter')):
    """rcl_interfaces/msg/Parameter: a name and its value."""

    name: str = ''
    value: ParameterValue = field(default_factory=ParameterValue)


@final
@dataclass
class ParameterDescriptor(IdlStruct, typename=_typename('rcl_interfaces/msg/ParameterDescriptor')):
    """rcl_interfaces/msg/ParameterDescriptor: what a parameter means and accepts."""

    name: str = ''
    type: t.uint8 = 0
    description: str = ''
    additional_constraints: str = ''
    read_only: bool = False
    dynamic_typing: bool = False
    floating_point_range: t.sequence[FloatingPointRange, 1] = field(default_factory=list)
    integer_range: t.sequence[IntegerRange, 1] = field(default_factory=list)


@final
@dataclass
class SetParametersResult(IdlStruct, typename=_typename('rcl_interfaces/msg/SetParametersResult')):
    """rcl_interfaces/msg/SetParametersResult: success, or why not."""

    successful: bool = False
    reason: str = ''


@final
@dataclass
class ListParametersResult(IdlStruct,
                           typename=_typename('rcl_interfaces/msg/ListParametersResult')):
    """rcl_interfaces/msg/ListParametersResult: names and their dotted prefixes."""

    names: t.sequence[str] = field(default_factory=list)
    prefixes: t.sequence[str] = field(default_factory=list)


@final
@dataclass
class ParameterEvent(IdlStruct, typename=_typename('rcl_interfaces/msg/ParameterEvent')):
    """rcl_interfaces/msg/ParameterEvent, published on /parameter_events."""

    stamp: Time = field(default_factory=Time)
    node: str = ''
    new_parameters: t.sequence[Parameter] = field(default_factory=list)
    changed_parameters: t.sequence[Parameter] = field(default_factory=list)
    deleted_parameters: t.sequence[Parameter] = field(default_factory=list)


@final
@dataclass
class Log(IdlStruct, typename=_typename('rcl_interfaces/msg/Log')):
    """rcl_interfaces/msg/Log, published on /rosout."""

    DEBUG = 10
    INFO = 20
    WARN = 30
    ERROR = 40
    FATAL = 50

    stamp: Time = field(default_factory=Time)
    level: t.uint8 = 0
    name: str = ''
    msg: str = ''
    file: str = ''
    function: str = ''
    line: t.uint32 = 0


# --- rcl_interfaces/srv --------------------------------------------------------

@final
@dataclass
class ListParameters_Request(IdlStruct,
                             typename=_typename('rcl_interfaces/srv/ListParameters_Request')):
    """rcl_interfaces/srv/ListParameters request: prefixes to match, depth (0: recursive)."""

    DEPTH_RECURSIVE = 0

    prefixes: t.sequence[str] = field(default_factory=list)
    depth: t.uint64 = 0


@final
@dataclass
class ListParameters_Response(IdlStruct,
                              typename=_typename('rcl_interfaces/srv/ListParameters_Response')):
    """rcl_interfaces/srv/ListParameters response."""

    result: ListParametersResult = field(default_factory=ListParametersResult)


@final
@dataclass
class GetParameters_Request(IdlStruct,
                            typename=_typename('rcl_interfaces/srv/GetParameters_Request')):
    """rcl_interfaces/srv/GetParameters request."""

    names: t.sequence[str] = field(default_factory=list)


@final
@dataclass
class GetParameters_Response(IdlStruct,
                             typename=_typename('rcl_interfaces/srv/GetParameters_Response')):
    """rcl_interfaces/srv/GetParameters response: one value per requested name."""

    values: t.sequence[ParameterValue] = field(default_factory=list)


@final
@dataclass
class SetParameters_Request(IdlStruct,
                            typename=_typename('rcl_interfaces/srv/SetParameters_Request')):
    """rcl_interfaces/srv/SetParameters request."""

    parameters: t.sequence[Parameter] = field(default_factory=list)


@final
@dataclass
class SetParameters_Response(IdlStruct,
                             typename=_typename('rcl_interfaces/srv/SetParameters_Response')):
    """rcl_interfaces/srv/SetParameters response: one result per parameter."""

    results: t.sequence[SetParametersResult] = field(default_factory=list)


@final
@dataclass
class SetParametersAtomically_Request(
        IdlStruct, typename=_typename('rcl_interfaces/srv/SetParametersAtomically_Request')):
    """rcl_interfaces/srv/SetParametersAtomically request."""

    parameters: t.sequence[Parameter] = field(default_factory=list)


@final
@dataclass
class SetParametersAtomically_Response(
        IdlStruct, typename=_typename('rcl_interfaces/srv/SetParametersAtomically_Response')):
    """rcl_interfaces/srv/SetParametersAtomically response: all set, or none."""

    result: SetParametersResult = field(default_factory=SetParametersResult)


@final
@dataclass
class DescribeParameters_Request(
        IdlStruct, typename=_typename('rcl_interfaces/srv/DescribeParameters_Request')):
    """rcl_interfaces/srv/DescribeParameters request."""

    names: t.sequence[str] = field(default_factory=list)


@final
@dataclass
class DescribeParameters_Response(
        IdlStruct, typename=_typename('rcl_interfaces/srv/DescribeParameters_Response')):
    """rcl_interfaces/srv/DescribeParameters response."""

    descriptors: t.sequence[ParameterDescriptor] = field(default_factory=list)


@final
@dataclass
class GetParameterTypes_Request(
        IdlStruct, typename=_typename('rcl_interfaces/srv/GetParameterTypes_Request')):
    """rcl_interfaces/srv/GetParameterTypes request."""

    names: t.sequence[str] = field(default_factory=list)


@final
@dataclass
class GetParameterTypes_Response(
        IdlStruct, typename=_typename('rcl_interfaces/srv/GetParameterTypes_Response')):
    """rcl_interfaces/srv/GetParameterTypes response: ParameterType values."""

    types: t.sequence[t.uint8] = field(default_factory=list)


# Event and service types: one definition pattern per service, written out
# because IdlStruct annotations must be literal for cyclonedds' type info.

@final
@dataclass
class ListParameters_Event(IdlStruct,
                           typename=_typename('rcl_interfaces/srv/ListParameters_Event')):
    """rcl_interfaces/srv/ListParameters_Event (service introspection)."""

    info: ServiceEventInfo = field(default_factory=ServiceEventInfo)
    request: t.sequence[ListParameters_Request, 1] = field(default_factory=list)
    response: t.sequence[ListParameters_Response, 1] = field(default_factory=list)


@final
@dataclass
class GetParameters_Event(IdlStruct, typename=_typename('rcl_interfaces/srv/GetParameters_Event')):
    """rcl_interfaces/srv/GetParameters_Event (service introspection)."""

    info: ServiceEventInfo = field(default_factory=ServiceEventInfo)
    request: t.sequence[GetParameters_Request, 1] = field(default_factory=list)
    response: t.sequence[GetParameters_Response, 1] = field(default_factory=list)


@final
@dataclass
class SetParameters_Event(IdlStruct, typename=_typename('rcl_interfaces/srv/SetParameters_Event')):
    """rcl_interfaces/srv/SetParameters_Event (service introspection)."""

    info: ServiceEventInfo = field(default_factory=ServiceEventInfo)
    request: t.sequence[SetParameters_Request, 1] = field(default_factory=list)
    response: t.sequence[SetParameters_Response, 1] = field(default_factory=list)


@final
@dataclass
class SetParametersAtomically_Event(
        IdlStruct, typename=_typename('rcl_interfaces/srv/SetParametersAtomically_Event')):
    """rcl_interfaces/srv/SetParametersAtomically_Event (service introspection)."""

    info: ServiceEventInfo = field(default_factory=ServiceEventInfo)
    request: t.sequence[SetParametersAtomically_Request, 1] = field(default_factory=list)
    response: t.sequence[SetParametersAtomically_Response, 1] = field(default_factory=list)


@final
@dataclass
class DescribeParameters_Event(
        IdlStruct, typename=_typename('rcl_interfaces/srv/DescribeParameters_Event')):
    """rcl_interfaces/srv/DescribeParameters_Event (service introspection)."""

    info: ServiceEventInfo = field(default_factory=ServiceEventInfo)
    request: t.sequence[DescribeParameters_Request, 1] = field(default_factory=list)
    response: t.sequence[DescribeParameters_Response, 1] = field(default_factory=list)


@final
@dataclass
class GetParameterTypes_Event(
        IdlStruct, typename=_typename('rcl_interfaces/srv/GetParameterTypes_Event')):
    """rcl_interfaces/srv/GetParameterTypes_Event (service introspection)."""

    info: ServiceEventInfo = field(default_factory=ServiceEventInfo)
    request: t.sequence[GetParameterTypes_Request, 1] = field(default_factory=list)
    response: t.sequence[GetParameterTypes_Response, 1] = field(default_factory=list)


@final
@dataclass
class ListParameters(IdlStruct, typename=_typename('rcl_interfaces/srv/ListParameters')):
    """rcl_interfaces/srv/ListParameters: the service (``.Request``, ``.Response``, ``.Event``)."""

    request_message: ListParameters_Request = field(default_factory=ListParameters_Request)
    response_message: ListParameters_Response = field(default_factory=ListParameters_Response)
    event_message: ListParameters_Event = field(default_factory=ListParameters_Event)


@final
@dataclass
class GetParameters(IdlStruct, typename=_typename('rcl_interfaces/srv/GetParameters')):
    """rcl_interfaces/srv/GetParameters: the service (``.Request``, ``.Response``, ``.Event``)."""

    request_message: GetParameters_Request = field(default_factory=GetParameters_Request)
    response_message: GetParameters_Response = field(default_factory=GetParameters_Response)
    event_message: GetParameters_Event = field(default_factory=GetParameters_Event)


@final
@dataclass
class SetParameters(IdlStruct, typename=_typename('rcl_interfaces/srv/SetParameters')):
    """rcl_interfaces/srv/SetParameters: the service (``.Request``, ``.Response``, ``.Event``)."""

    request_message: SetParameters_Request = field(default_factory=SetParameters_Request)
    response_message: SetParameters_Response = field(default_factory=SetParameters_Response)
    event_message: SetParameters_Event = field(default_factory=SetParameters_Event)


@final
@dataclass
class SetParametersAtomically(IdlStruct,
                              typename=_typename('rcl_interfaces/srv/SetParametersAtomically')):
    """rcl_interfaces/srv/SetParametersAtomically (``.Request``, ``.Response``, ``.Event``)."""

    request_message: SetParametersAtomically_Request = field(
        default_factory=SetParametersAtomically_Request)
    response_message: SetParametersAtomically_Response = field(
        default_factory=SetParametersAtomically_Response)
    event_message: SetParametersAtomically_Event = field(
        default_factory=SetParametersAtomically_Event)


@final
@dataclass
class DescribeParameters(IdlStruct, typename=_typename('rcl_interfaces/srv/DescribeParameters')):
    """rcl_interfaces/srv/DescribeParameters (``.Request``, ``.Response``, ``.Event``)."""

    request_message: DescribeParameters_Request = field(default_factory=DescribeParameters_Request)
    response_message: DescribeParameters_Response = field(
        default_factory=DescribeParameters_Response)
    event_message: DescribeParameters_Event = field(default_factory=DescribeParameters_Event)


@final
@dataclass
class GetParameterTypes(IdlStruct, typename=_typename('rcl_interfaces/srv/GetParameterTypes')):
    """rcl_interfaces/srv/GetParameterTypes (``.Request``, ``.Response``, ``.Event``)."""

    request_message: GetParameterTypes_Request = field(default_factory=GetParameterTypes_Request)
    response_message: GetParameterTypes_Response = field(
        default_factory=GetParameterTypes_Response)
    event_message: GetParameterTypes_Event = field(default_factory=GetParameterTypes_Event)


ALL_SERVICE_TYPES: List[type] = [
    ListParameters, GetParameters, SetParameters, SetParametersAtomically, DescribeParameters,
    GetParameterTypes,
]
"""The rcl_interfaces parameter services."""

for _srv in ALL_SERVICE_TYPES:
    _srv.Request = globals()[_srv.__name__ + '_Request']
    _srv.Response = globals()[_srv.__name__ + '_Response']
    _srv.Event = globals()[_srv.__name__ + '_Event']
del _srv

ALL_MESSAGE_TYPES: List[type] = [
    ServiceEventInfo,
    FloatingPointRange, IntegerRange, ParameterType, ParameterValue, Parameter,
    ParameterDescriptor, SetParametersResult, ListParametersResult, ParameterEvent, Log,
] + [getattr(s, part) for s in ALL_SERVICE_TYPES for part in ('Request', 'Response', 'Event')]
"""Every message class defined here (service halves included), dependencies first."""

for _cls in ALL_MESSAGE_TYPES:
    install_codec(_cls)
del _cls
