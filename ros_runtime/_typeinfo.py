"""Field layout of our IdlStruct message classes, read from their annotations.

One description (:class:`FieldSpec`) serves the CDR codec, the REP-2011 type
hash and the conformance tests, so the three cannot drift apart.
"""
import enum
import functools
import inspect
import typing
from dataclasses import dataclass
from typing import List, Optional, Tuple

from cyclonedds.idl import IdlStruct
import cyclonedds.idl.types as idl_types


class Container(enum.Enum):
    """How a field holds its values."""

    SINGLE = 'single'
    ARRAY = 'array'        # fixed size, T[N]
    SEQUENCE = 'sequence'  # T[] or bounded T[<=N]


PRIMITIVES: Tuple[str, ...] = (
    'bool', 'byte', 'char', 'int8', 'uint8', 'int16', 'uint16', 'int32',
    'uint32', 'int64', 'uint64', 'float32', 'float64')
"""ROS primitive type names a field's ``base`` may take (besides 'string')."""


@dataclass(frozen=True)
class FieldSpec:
    """One field of a message.

    Attributes:
        name: field name.
        base: a name from :data:`PRIMITIVES`, ``'string'``, or ``'nested'``.
        nested: the nested message class when ``base == 'nested'``.
        container: single value, fixed array or sequence.
        length: array length, or a sequence's upper bound (None: unbounded).
        string_bound: upper bound of a bounded string (None: unbounded).
    """

    name: str
    base: str
    nested: Optional[type]
    container: Container
    length: Optional[int]
    string_bound: Optional[int]


def dds_type_name(ros_type: str) -> str:
    """DDS type name of a ROS interface: ``'pkg/msg/Name'`` -> ``'pkg::msg::dds_::Name_'``."""
    pkg, kind, name = ros_type.split('/')
    return f'{pkg}::{kind}::dds_::{name}_'


def ros_type_name(cls: type) -> str:
    """ROS interface name of a message class, e.g. ``'geometry_msgs/msg/Point'``."""
    typename = cls.__idl_typename__
    parts = typename.split('::')
    if len(parts) != 4 or parts[2] != 'dds_' or not parts[3].endswith('_'):
        raise ValueError(f'cls: {typename!r} is not a ROS 2 DDS type name pkg::msg::dds_::Name_')
    return f'{parts[0]}/{parts[1]}/{parts[3][:-1]}'


def _element(annotation) -> Tuple[str, Optional[type], Optional[int]]:
    """(base, nested class, string bound) of a non-container annotation."""
    if annotation is str:
        return 'string', None, None
    if annotation is bool:
        return 'bool', None, None
    if inspect.isclass(annotation) and issubclass(annotation, IdlStruct):
        return 'nested', annotation, None
    if typing.get_origin(annotation) is typing.Annotated:
        inner, meta = typing.get_args(annotation)[:2]
        if isinstance(meta, str) and meta in PRIMITIVES:
            return meta, None, None
        if isinstance(meta, idl_types.bounded_str):
            return 'string', None, meta.max_length
    raise TypeError(f'annotation {annotation!r} has no ROS 2 equivalent')


@functools.lru_cache(maxsize=None)
def field_specs(cls: type) -> Tuple[FieldSpec, ...]:
    """The fields of an IdlStruct message class, in declaration order."""
    hints = typing.get_type_hints(cls, include_extras=True)
    specs: List[FieldSpec] = []
    for name, annotation in hints.items():
        if typing.get_origin(annotation) is typing.ClassVar:
            continue
        container, length = Container.SINGLE, None
        if typing.get_origin(annotation) is typing.Annotated:
            meta = typing.get_args(annotation)[1]
            if isinstance(meta, idl_types.array):
                container, length, annotation = Container.ARRAY, meta.length, meta.subtype
            elif isinstance(meta, idl_types.sequence):
                container, length, annotation = Container.SEQUENCE, meta.max_length, meta.subtype
        base, nested, string_bound = _element(annotation)
        specs.append(FieldSpec(name, base, nested, container, length, string_bound))
    return tuple(specs)
