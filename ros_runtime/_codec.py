"""Fast plain-CDR (XCDR1, little endian) encoder for our IdlStruct messages.

cyclonedds-python serializes member by member in Python (about 3 us per
geometry_msgs/Point, 30 ms for a 10k-point Marker) and rejects numpy arrays.
This codec compiles each message class once into a short list of operations:
runs of consecutive primitive fields (nested fixed-size structs are inlined)
become one ``struct.Struct`` per start offset modulo 8, sequences of plain
structs (Point, ColorRGBA, MeshTriangle) are packed with one call, and numeric
sequences take ``bytes``, ``array.array``, numpy arrays, lists or tuples.

It is installed as the class's ``serialize`` / ``deserialize`` (the methods
cyclonedds' DataWriter.write and DataReader.take call), so the type
information cyclonedds sends in discovery still comes from the annotations.
The byte layout is checked against an independent ROS 2 CDR serializer in
``test/ros_runtime/test_ros_runtime_msgs.py``. Decoding (strict: each
malformed sample is one ``DecodeError`` with a reason) lives in
:mod:`ros_runtime._cdr_decode`; ``deserialize`` is re-exported here.
"""
import array
import functools
import itertools
import operator
import struct
import sys
from typing import Any, Callable, List, Optional, Tuple

from ros_runtime._cdr_decode import DecodeError, DropReason, deserialize  # noqa: F401
from ros_runtime._cdr_primitives import PRIM as _PRIM, U32 as _U32, Run as _Run
from ros_runtime._cdr_primitives import as_list as _as_list, pad as _pad
from ros_runtime._typeinfo import Container, FieldSpec, field_specs

_HEADER_LE = b'\x00\x01\x00\x00'

_NUMPY_DTYPE = {
    'char': 'u1', 'int8': 'i1', 'uint8': 'u1', 'int16': '<i2', 'uint16': '<u2',
    'int32': '<i4', 'uint32': '<u4', 'int64': '<i8', 'uint64': '<u8',
    'float32': '<f4', 'float64': '<f8',
}

if sys.byteorder != 'little':  # pragma: no cover - every supported host is LE
    raise ImportError('ros_runtime._codec assumes a little-endian host')


class _Layout:
    """Compiled serializer of one message class."""

    def __init__(self, cls: type):
        self.cls = cls
        self.ops: List[Callable[[bytearray, Any], None]] = []
        self.plain_run: Optional[_Run] = None  # set when the struct is one fixed-size run
        items: List[Tuple[str, str, int]] = []
        complex_seen = self._flatten(cls, '', items)
        if items:
            self._emit_run(items)
        if not complex_seen and len(self.ops) == 1:
            if self._last_run.is_plain():
                self.plain_run = self._last_run

    _last_run: _Run

    def _emit_run(self, items: List[Tuple[str, str, int]]) -> None:
        run = _Run(list(items))
        items.clear()
        self._last_run = run

        def op(buf: bytearray, obj, run=run) -> None:
            buf += run.struct_at(len(buf) - 4).pack(*run.values(obj))
        self.ops.append(op)

    def _flatten(self, cls: type, prefix: str, items: List[Tuple[str, str, int]]) -> bool:
        """Append ops for ``cls`` fields; returns True if any non-fixed field was seen."""
        complex_seen = False
        for spec in field_specs(cls):
            path = prefix + spec.name
            if spec.base in _PRIM and spec.container is Container.SINGLE:
                items.append((path, spec.base, 1))
                continue
            if spec.base in _PRIM and spec.container is Container.ARRAY:
                items.append((path, spec.base, spec.length))
                continue
            if spec.base == 'nested' and spec.container is Container.SINGLE:
                complex_seen |= self._flatten(spec.nested, path + '.', items)
                continue
            if items:
                self._emit_run(items)
            complex_seen = True
            self.ops.append(_complex_op(path, spec))
        return complex_seen


def _string_writer(path: str, bound: Optional[int]) -> Callable[[bytearray, str], None]:
    def write(buf: bytearray, value: str) -> None:
        if not isinstance(value, str):
            raise TypeError(f'{path}: expected str, got {type(value).__name__}')
        data = value.encode('utf-8')
        if bound is not None and len(data) > bound:
            raise ValueError(f'{path}: string longer than its bound {bound}')
        buf += b'\0' * _pad(len(buf) - 4, 4)
        buf += _U32.pack(len(data) + 1)
        buf += data
        buf += b'\0'
    return write


def _prim_seq_bytes(path: str, base: str, value) -> Tuple[int, bytes]:
    """(element count, little-endian payload) of a primitive sequence value."""
    code, size, typecode = _PRIM[base]
    if (isinstance(value, (bytes, bytearray, memoryview)) and size == 1
            and base not in ('bool', 'byte')):
        data = bytes(value)
        return len(data), data
    if isinstance(value, array.array) and value.typecode == typecode:
        return len(value), value.tobytes()
    if hasattr(value, 'dtype') and hasattr(value, 'astype') and base in _NUMPY_DTYPE:
        flat = value.reshape(-1).astype(_NUMPY_DTYPE[base], copy=False)
        return int(flat.shape[0]), flat.tobytes()
    seq = _as_list(value, base)
    try:
        return len(seq), struct.pack(f'<{len(seq)}{code}', *seq)
    except struct.error as exc:
        raise TypeError(f'{path}: cannot encode values as {base}[]: {exc}') from None


def _complex_op(path: str, spec: FieldSpec) -> Callable[[bytearray, Any], None]:
    getter = operator.attrgetter(path)
    bound = spec.length if spec.container is Container.SEQUENCE else None

    def check_len(n: int) -> None:
        if spec.container is Container.ARRAY and n != spec.length:
            raise ValueError(f'{path}: expected exactly {spec.length} elements, got {n}')
        if bound is not None and n > bound:
            raise ValueError(f'{path}: {n} elements exceed the bound {bound}')

    if spec.base == 'string':
        write_str = _string_writer(path, spec.string_bound)
        if spec.container is Container.SINGLE:
            return lambda buf, obj: write_str(buf, getter(obj))

        def op_strings(buf: bytearray, obj) -> None:
            values = getter(obj)
            check_len(len(values))
            if spec.container is Container.SEQUENCE:
                buf += b'\0' * _pad(len(buf) - 4, 4)
                buf += _U32.pack(len(values))
            for value in values:
                write_str(buf, value)
        return op_strings

    if spec.base in _PRIM:  # sequence of primitives (arrays are inlined in runs)
        size = _PRIM[spec.base][1]

        def op_prims(buf: bytearray, obj) -> None:
            n, data = _prim_seq_bytes(path, spec.base, getter(obj))
            check_len(n)
            buf += b'\0' * _pad(len(buf) - 4, 4)
            buf += _U32.pack(n)
            if n:
                buf += b'\0' * _pad(len(buf) - 4, size)
                buf += data
        return op_prims

    nested = spec.nested

    def op_structs(buf: bytearray, obj) -> None:
        values = getter(obj)
        n = len(values)
        check_len(n)
        if spec.container is Container.SEQUENCE:
            buf += b'\0' * _pad(len(buf) - 4, 4)
            buf += _U32.pack(n)
        if not n:
            return
        layout = _layout(nested)
        run = layout.plain_run
        if run is not None:
            buf += b'\0' * _pad(len(buf) - 4, run.alignment)
            element = run.struct_at(0)
            if run.has_arrays:
                flat = list(itertools.chain.from_iterable(map(run.values, values)))
            else:
                flat = list(itertools.chain.from_iterable(map(run.getter, values)))
            try:
                buf += struct.pack('<' + element.format[1:] * n, *flat)
            except struct.error as exc:
                raise TypeError(
                    f'{path}: cannot encode {nested.__name__} elements: {exc}') from None
            return
        for value in values:
            for op in layout.ops:
                op(buf, value)
    return op_structs


@functools.lru_cache(maxsize=None)
def _layout(cls: type) -> _Layout:
    """The compiled serializer of ``cls`` (one per class)."""
    return _Layout(cls)


# --- public -----------------------------------------------------------------

def serialize(msg) -> bytes:
    """CDR bytes of ``msg``, starting with the 4-byte XCDR1 little-endian header."""
    buf = bytearray(_HEADER_LE)
    for op in _layout(type(msg)).ops:
        op(buf, msg)
    return bytes(buf)


def install_codec(cls: type) -> None:
    """Replace ``cls.serialize`` / ``cls.deserialize`` with this codec."""

    def _serialize(self, buffer=None, endianness=None, use_version_2=None) -> bytes:
        if use_version_2:
            raise ValueError('use_version_2: ROS 2 messages are plain XCDR1 only')
        return serialize(self)

    def _deserialize(klass, data, has_header=True, use_version_2=None):
        return deserialize(klass, data, has_header=has_header)

    _serialize.__doc__ = serialize.__doc__
    _deserialize.__doc__ = deserialize.__doc__
    cls.serialize = _serialize
    cls.deserialize = classmethod(_deserialize)
