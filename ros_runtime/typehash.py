"""REP-2011 type hashes (``RIHS01_<sha256>``) of our message classes.

Follows rosidl_generator_type_description: the type description (the type,
then every referenced type sorted by name) is written as JSON with Python's
``json.dumps`` defaults but ``separators=(', ', ': ')``, without default
values, and hashed with SHA-256. ROS 2 Jazzy peers expect the hash in each
endpoint's USER_DATA as ``typehash=RIHS01_...;``.
"""
import functools
import hashlib
import json
from typing import Dict, List

from ros_runtime._typeinfo import Container, FieldSpec, field_specs, ros_type_name

# type_description_interfaces/msg/FieldType ids.
_FIELD_TYPE_ID = {
    'nested': 1, 'int8': 2, 'uint8': 3, 'int16': 4, 'uint16': 5, 'int32': 6,
    'uint32': 7, 'int64': 8, 'uint64': 9, 'float32': 10, 'float64': 11,
    'long double': 12, 'char': 13, 'wchar': 14, 'bool': 15, 'byte': 16,
    'string': 17, 'wstring': 18, 'fixed_string': 19, 'fixed_wstring': 20,
    'bounded_string': 21, 'bounded_wstring': 22,
}
_ARRAY_OFFSET = 48
_BOUNDED_SEQUENCE_OFFSET = 96
_UNBOUNDED_SEQUENCE_OFFSET = 144


def _field_type(spec: FieldSpec) -> Dict[str, object]:
    base = spec.base
    if base == 'string' and spec.string_bound is not None:
        base = 'bounded_string'
    type_id = _FIELD_TYPE_ID[base]
    capacity = 0
    if spec.container is Container.ARRAY:
        type_id += _ARRAY_OFFSET
        capacity = spec.length
    elif spec.container is Container.SEQUENCE and spec.length is not None:
        type_id += _BOUNDED_SEQUENCE_OFFSET
        capacity = spec.length
    elif spec.container is Container.SEQUENCE:
        type_id += _UNBOUNDED_SEQUENCE_OFFSET
    return {
        'type_id': type_id,
        'capacity': capacity,
        'string_capacity': spec.string_bound or 0,
        'nested_type_name': ros_type_name(spec.nested) if spec.nested is not None else '',
    }


def _individual_description(cls: type) -> Dict[str, object]:
    return {
        'type_name': ros_type_name(cls),
        'fields': [{'name': s.name, 'type': _field_type(s)} for s in field_specs(cls)],
    }


def _referenced(cls: type, found: Dict[str, type]) -> None:
    for spec in field_specs(cls):
        if spec.nested is not None and ros_type_name(spec.nested) not in found:
            found[ros_type_name(spec.nested)] = spec.nested
            _referenced(spec.nested, found)


def type_description(cls: type) -> Dict[str, object]:
    """The hashable type description (no default values) of a message class."""
    found: Dict[str, type] = {}
    _referenced(cls, found)
    referenced: List[Dict[str, object]] = [
        _individual_description(found[name]) for name in sorted(found)]
    return {'type_description': _individual_description(cls),
            'referenced_type_descriptions': referenced}


@functools.lru_cache(maxsize=None)
def type_hash(cls: type) -> str:
    """REP-2011 hash of a message class, e.g. ``'RIHS01_8dc3...'``."""
    text = json.dumps(type_description(cls), skipkeys=False, ensure_ascii=True,
                      check_circular=True, allow_nan=False, indent=None,
                      separators=(', ', ': '), sort_keys=False)
    return 'RIHS01_' + hashlib.sha256(text.encode('utf-8')).hexdigest()
