"""Fast plain-CDR (XCDR1, little endian) codec for our IdlStruct messages.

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
``test/ros_runtime/test_ros_runtime_msgs.py``.
"""
import array
import functools
import itertools
import operator
import struct
import sys
from typing import Any, Callable, Dict, List, Optional, Sequence, Tuple

from ros_runtime._typeinfo import Container, FieldSpec, field_specs

_HEADER_LE = b'\x00\x01\x00\x00'

# ROS primitive -> (struct code, size == alignment in XCDR1, array.array code).
_PRIM: Dict[str, Tuple[str, int, Optional[str]]] = {
    'bool': ('?', 1, None),
    'byte': ('c', 1, None),
    'char': ('B', 1, 'B'),
    'int8': ('b', 1, 'b'),
    'uint8': ('B', 1, 'B'),
    'int16': ('h', 2, 'h'),
    'uint16': ('H', 2, 'H'),
    'int32': ('i', 4, 'i'),
    'uint32': ('I', 4, 'I'),
    'int64': ('q', 8, 'q'),
    'uint64': ('Q', 8, 'Q'),
    'float32': ('f', 4, 'f'),
    'float64': ('d', 8, 'd'),
}
_NUMPY_DTYPE = {
    'char': 'u1', 'int8': 'i1', 'uint8': 'u1', 'int16': '<i2', 'uint16': '<u2',
    'int32': '<i4', 'uint32': '<u4', 'int64': '<i8', 'uint64': '<u8',
    'float32': '<f4', 'float64': '<f8',
}
_U32 = struct.Struct('<I')

if sys.byteorder != 'little':  # pragma: no cover - every supported host is LE
    raise ImportError('ros_runtime._codec assumes a little-endian host')


def _pad(offset: int, alignment: int) -> int:
    return (-offset) % alignment


class _Run:
    """Consecutive primitive scalars / fixed primitive arrays, packed at once."""

    def __init__(self, items: List[Tuple[str, str, int]]):
        # items: (attribute path, ROS primitive, count); count > 1 for T[N].
        self.items = items
        self.paths = [path for path, _, _ in items]
        self.has_arrays = any(count != 1 for _, _, count in items)
        self.alignment = max(_PRIM[base][1] for _, base, _ in items)
        self._structs: List[Optional[struct.Struct]] = [None] * 8
        getter = operator.attrgetter(*self.paths)
        self.getter = getter if len(self.paths) > 1 else (lambda obj: (getter(obj),))

    def struct_at(self, offset: int) -> struct.Struct:
        """The packer for a run starting at ``offset`` (only offset % 8 matters)."""
        cached = self._structs[offset & 7]
        if cached is None:
            fmt, pos = ['<'], offset & 7
            for _, base, count in self.items:
                code, size, _ = _PRIM[base]
                pad = _pad(pos, size)
                codes = f'{count}{code}' if code == 'c' or count == 1 else code * count
                fmt.append('x' * pad + codes)
                pos += pad + size * count
            cached = struct.Struct(''.join(fmt))
            self._structs[offset & 7] = cached
        return cached

    def values(self, obj) -> Sequence[Any]:
        raw = self.getter(obj)
        if not self.has_arrays:
            return raw
        flat: List[Any] = []
        for value, (path, base, count) in zip(raw, self.items):
            if count == 1:
                flat.append(value)
            else:
                seq = _as_list(value, base)
                if len(seq) != count:
                    raise ValueError(f'{path}: expected {count} values, got {len(seq)}')
                flat.extend(seq)
        return flat


def _as_list(value, base: str) -> Sequence[Any]:
    """A Python sequence of scalars from list/tuple/array/ndarray/bytes."""
    if isinstance(value, (list, tuple)):
        return value
    if isinstance(value, (bytes, bytearray, memoryview)):
        if base == 'byte':
            return [bytes((b,)) for b in bytes(value)]
        return list(bytes(value))
    tolist = getattr(value, 'tolist', None)
    if tolist is not None:
        return tolist()
    return list(value)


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
            run = self._last_run
            size0 = run.struct_at(0).size
            # Elements of a sequence of this struct all share one layout only
            # if the struct size is a multiple of its alignment.
            if size0 % run.alignment == 0 and run.struct_at(0).format == run.struct_at(
                    run.alignment).format:
                self.plain_run = run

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


# --- deserialization ---------------------------------------------------------

class _Reader:
    """Compiled deserializer of one message class (not flattened: builds objects)."""

    def __init__(self, cls: type):
        self.cls = cls
        self.steps: List[Callable[[memoryview, int, dict], int]] = []
        items: List[Tuple[str, str, int]] = []
        for spec in field_specs(cls):
            if spec.base in _PRIM and spec.container is not Container.SEQUENCE:
                count = spec.length if spec.container is Container.ARRAY else 1
                items.append((spec.name, spec.base, count))
                continue
            if items:
                self._emit_run(items)
            self.steps.append(_complex_step(spec))
        if items:
            self._emit_run(items)
        self.plain_run: Optional[_Run] = None
        if len(self.steps) == 1 and getattr(self, '_last_run', None) is not None:
            run = self._last_run
            if (run.struct_at(0).size % run.alignment == 0
                    and run.struct_at(0).format == run.struct_at(run.alignment).format):
                self.plain_run = run

    def _emit_run(self, items: List[Tuple[str, str, int]]) -> None:
        run = _Run(list(items))
        items.clear()
        self._last_run = run

        def step(data: memoryview, pos: int, out: dict, run=run) -> int:
            packer = run.struct_at(pos)
            values = packer.unpack_from(data, pos)
            _assign(run, values, out)
            return pos + packer.size
        self.steps.append(step)

    def read(self, data: memoryview, pos: int) -> Tuple[Any, int]:
        out: dict = {}
        for step in self.steps:
            pos = step(data, pos, out)
        obj = self.cls.__new__(self.cls)
        obj.__dict__.update(out)
        return obj, pos


def _assign(run: _Run, values: Sequence[Any], out: dict) -> None:
    if not run.has_arrays:
        out.update(zip(run.paths, values))
        return
    i = 0
    for path, base, count in run.items:
        if count == 1:
            out[path] = values[i]
        else:
            out[path] = list(values[i:i + count])
        i += count


def _read_u32(data: memoryview, pos: int) -> Tuple[int, int]:
    pos += _pad(pos, 4)
    return _U32.unpack_from(data, pos)[0], pos + 4


def _read_string(data: memoryview, pos: int) -> Tuple[str, int]:
    n, pos = _read_u32(data, pos)
    if n == 0:  # tolerated: some writers send an empty string as length 0
        return '', pos
    return bytes(data[pos:pos + n - 1]).decode('utf-8'), pos + n


def _complex_step(spec: FieldSpec) -> Callable[[memoryview, int, dict], int]:
    name = spec.name
    if spec.base == 'string':
        if spec.container is Container.SINGLE:
            def step_str(data, pos, out):
                out[name], pos = _read_string(data, pos)
                return pos
            return step_str

        def step_strs(data, pos, out):
            if spec.container is Container.SEQUENCE:
                n, pos = _read_u32(data, pos)
            else:
                n = spec.length
            values = []
            for _ in range(n):
                value, pos = _read_string(data, pos)
                values.append(value)
            out[name] = values
            return pos
        return step_strs

    if spec.base in _PRIM:  # sequence of primitives
        code, size, typecode = _PRIM[spec.base]

        def step_prims(data, pos, out):
            n, pos = _read_u32(data, pos)
            if n:
                pos += _pad(pos, size)
            chunk = data[pos:pos + n * size]
            if typecode is not None:
                values = array.array(typecode)
                values.frombytes(chunk)
            elif spec.base == 'bool':
                values = [b != 0 for b in bytes(chunk)]
            else:  # byte
                values = [bytes((b,)) for b in bytes(chunk)]
            out[name] = values
            return pos + n * size
        return step_prims

    nested = spec.nested
    if spec.container is Container.SINGLE:
        def step_nested(data, pos, out):
            out[name], pos = _reader(nested).read(data, pos)
            return pos
        return step_nested

    def step_structs(data, pos, out):
        if spec.container is Container.SEQUENCE:
            n, pos = _read_u32(data, pos)
        else:
            n = spec.length
        reader = _reader(nested)
        run = reader.plain_run
        if n and run is not None and not run.has_arrays:
            pos += _pad(pos, run.alignment)
            element = run.struct_at(0)
            k = len(run.items)
            flat = struct.unpack_from('<' + element.format[1:] * n, data, pos)
            cls = reader.cls
            out[name] = [cls(*flat[i:i + k]) for i in range(0, n * k, k)]
            return pos + element.size * n
        values = []
        for _ in range(n):
            value, pos = reader.read(data, pos)
            values.append(value)
        out[name] = values
        return pos
    return step_structs


@functools.lru_cache(maxsize=None)
def _reader(cls: type) -> _Reader:
    """The compiled deserializer of ``cls`` (one per class)."""
    return _Reader(cls)


# --- public -----------------------------------------------------------------

def serialize(msg) -> bytes:
    """CDR bytes of ``msg``, starting with the 4-byte XCDR1 little-endian header."""
    buf = bytearray(_HEADER_LE)
    for op in _layout(type(msg)).ops:
        op(buf, msg)
    return bytes(buf)


def deserialize(cls: type, data: bytes, has_header: bool = True):
    """Message of class ``cls`` from CDR bytes (XCDR1 little endian)."""
    view = memoryview(data)
    if has_header:
        if len(view) < 4 or bytes(view[:2]) != b'\x00\x01':
            raise ValueError('data: expected a plain CDR little-endian header 00 01, '
                             f'got {bytes(view[:4]).hex()}')
        view = view[4:]
    obj, _ = _reader(cls).read(view, 0)
    return obj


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
