"""Strict CDR decoding of our IdlStruct messages: every malformed sample is one DecodeError.

A sample from the wire is untrusted: its encapsulation header, every length
field and every string are checked before they are used, and each failure
raises :class:`DecodeError` with a :class:`DropReason` (never a bare
``struct.error``, ``UnicodeDecodeError`` or ``IndexError``, and never a
silently short sequence), so a subscription can drop the sample, count it
by reason and go on.

Encapsulations decoded (little endian only, as every ROS 2 host):

- ``00 01`` plain CDR (XCDR1), what ROS 2 peers send;
- ``00 07`` plain CDR2 (XCDR2) of a final struct: as XCDR1 except that the
  largest alignment is 4 bytes and that a sequence or array of strings or
  structs is preceded by a DHEADER (its size in bytes, uint32), as in the
  DDS-XTypes 1.3 spec 7.4.3 and cyclonedds-python's ``use_version_2``.

Every other header (big endian ``00 00`` / ``00 06``, parameter lists ``00 02``
/ ``00 03`` / ``00 0a`` / ``00 0b``, delimited ``00 08`` / ``00 09``) is
refused with :attr:`DropReason.ENCAPSULATION`.
"""
import array
import enum
import functools
import struct
from typing import Any, Callable, List, Optional, Tuple

from ros_runtime._cdr_primitives import PRIM, U32, Run, pad
from ros_runtime._typeinfo import Container, FieldSpec, field_specs

__all__ = ['DropReason', 'DecodeError', 'deserialize', 'ENCAPSULATION_NAMES']


class DropReason(str, enum.Enum):
    """Why a sample was dropped; the values are the keys of the drop counts."""

    ENCAPSULATION = 'encapsulation'
    """Unknown or unsupported encapsulation header (XCDR2 delimited/mutable, big endian)."""
    TRUNCATED = 'truncated'
    """The buffer ends inside a field."""
    LENGTH = 'length'
    """A length or count field points past the end of the buffer."""
    UTF8 = 'utf8'
    """A string is not valid UTF-8."""
    STRING_SIZE = 'string_size'
    """A string is longer than the subscription's ``max_string_bytes``."""
    BOUND = 'bound'
    """A bounded string or sequence is longer than its bound."""
    MALFORMED = 'malformed'
    """Anything else the decoder refused (a string without its NUL, a bad DHEADER)."""
    TAKE_ERROR = 'take_error'
    """The middleware failed to take or deserialise the sample (rclpy backend)."""


ENCAPSULATION_NAMES = {
    b'\x00\x00': 'XCDR1 big endian', b'\x00\x01': 'XCDR1',
    b'\x00\x02': 'XCDR1 parameter list big endian', b'\x00\x03': 'XCDR1 parameter list',
    b'\x00\x06': 'XCDR2 big endian', b'\x00\x07': 'XCDR2',
    b'\x00\x08': 'XCDR2 delimited big endian', b'\x00\x09': 'XCDR2 delimited (appendable)',
    b'\x00\x0a': 'XCDR2 parameter list big endian', b'\x00\x0b': 'XCDR2 parameter list (mutable)',
}
"""Names of the DDS-XTypes encapsulation identifiers, for drop messages."""

_XCDR1_LE = b'\x00\x01'
_XCDR2_LE = b'\x00\x07'


class DecodeError(ValueError):
    """A sample that cannot be decoded.

    Args:
        reason: why (a :class:`DropReason`).
        text: what, naming the field (offending bytes shortened).
    """

    def __init__(self, reason: DropReason, text: str):
        super().__init__(text)
        self.reason = reason


def _short(raw: bytes, limit: int = 32) -> str:
    """``raw`` as a repr of at most ``limit`` bytes, for messages."""
    if len(raw) <= limit:
        return repr(bytes(raw))
    return f'{bytes(raw[:limit])!r}... ({len(raw)} bytes)'


def _read_u32(data: memoryview, pos: int, what: str) -> Tuple[int, int]:
    pos += pad(pos, 4)
    if pos + 4 > len(data):
        raise DecodeError(DropReason.TRUNCATED,
                          f'{what}: buffer ends at byte {len(data)} before its length field')
    return U32.unpack_from(data, pos)[0], pos + 4


def _check_count(n: int, item_size: int, data: memoryview, pos: int, what: str) -> None:
    if n * item_size > len(data) - pos:
        raise DecodeError(DropReason.LENGTH,
                          f'{what}: count {n} needs at least {n * item_size} bytes, '
                          f'{len(data) - pos} left')


def _read_string(data: memoryview, pos: int, what: str, bound: Optional[int],
                 limit: Optional[int]) -> Tuple[str, int]:
    n, pos = _read_u32(data, pos, what)
    if n == 0:  # tolerated: some writers send an empty string as length 0
        return '', pos
    end = pos + n
    if end > len(data):
        raise DecodeError(DropReason.LENGTH, f'{what}: string length {n} runs past the end '
                          f'({len(data) - pos} bytes left)')
    if data[end - 1] != 0:
        raise DecodeError(DropReason.MALFORMED, f'{what}: string of {n} bytes has no NUL')
    size = n - 1
    if bound is not None and size > bound:
        raise DecodeError(DropReason.BOUND, f'{what}: string of {size} bytes exceeds its '
                          f'bound {bound}')
    if limit is not None and size > limit:
        raise DecodeError(DropReason.STRING_SIZE, f'{what}: string of {size} bytes exceeds '
                          f'max_string_bytes {limit}')
    try:
        return str(data[pos:end - 1], 'utf-8'), end
    except UnicodeDecodeError as exc:
        raise DecodeError(DropReason.UTF8, f'{what}: invalid UTF-8 at byte {exc.start}: '
                          f'{_short(data[pos:end - 1])}') from None


Step = Callable[[memoryview, int, dict, Optional[int]], int]


class _Reader:
    """Compiled deserializer of one message class for one encoding (builds objects).

    Args:
        cls: the message class.
        xcdr2: XCDR2 (largest alignment 4, DHEADERs) instead of XCDR1.
    """

    def __init__(self, cls: type, xcdr2: bool):
        self.cls = cls
        self.xcdr2 = xcdr2
        self.max_align = 4 if xcdr2 else 8
        self.steps: List[Step] = []
        items: List[Tuple[str, str, int]] = []
        self._last_run: Optional[Run] = None
        for spec in field_specs(cls):
            if spec.base in PRIM and spec.container is not Container.SEQUENCE:
                count = spec.length if spec.container is Container.ARRAY else 1
                items.append((spec.name, spec.base, count))
                continue
            if items:
                self._emit_run(items)
            self.steps.append(_complex_step(cls, spec, self))
        if items:
            self._emit_run(items)
        self.plain_run: Optional[Run] = None
        run = self._last_run
        if len(self.steps) == 1 and run is not None and run.is_plain():
            self.plain_run = run

    def _emit_run(self, items: List[Tuple[str, str, int]]) -> None:
        run = Run(list(items), self.max_align)
        items.clear()
        self._last_run = run
        what = f'{self.cls.__name__}.{run.paths[0]}'

        def step(data: memoryview, pos: int, out: dict, limit, run=run) -> int:
            packer = run.struct_at(pos)
            if pos + packer.size > len(data):
                raise DecodeError(DropReason.TRUNCATED, f'{what}: buffer ends at byte '
                                  f'{len(data)}, the field needs {pos + packer.size}')
            _assign(run, packer.unpack_from(data, pos), out)
            return pos + packer.size
        self.steps.append(step)

    def read(self, data: memoryview, pos: int, limit: Optional[int]) -> Tuple[Any, int]:
        """(message, position after it) from ``data`` at ``pos``."""
        out: dict = {}
        for step in self.steps:
            pos = step(data, pos, out, limit)
        obj = self.cls.__new__(self.cls)
        obj.__dict__.update(out)
        return obj, pos


def _assign(run: Run, values, out: dict) -> None:
    if not run.has_arrays:
        out.update(zip(run.paths, values))
        return
    i = 0
    for path, _base, count in run.items:
        if count == 1:
            out[path] = values[i]
        else:
            out[path] = list(values[i:i + count])
        i += count


def _delimited(step: Step, what: str) -> Step:
    """``step`` behind an XCDR2 DHEADER: the size [bytes] of what follows, then the data."""
    def read(data, pos, out, limit):
        size, pos = _read_u32(data, pos, what)
        end = pos + size
        if end > len(data):
            raise DecodeError(DropReason.LENGTH, f'{what}: DHEADER {size} runs past the end '
                              f'({len(data) - pos} bytes left)')
        step(data[:end], pos, out, limit)  # the slice keeps it inside its DHEADER
        return end
    return read


def _complex_step(cls: type, spec: FieldSpec, owner: _Reader) -> Step:
    name = spec.name
    what = f'{cls.__name__}.{name}'
    step = _string_step(spec, what) if spec.base == 'string' else (
        _prims_step(spec, what, owner.max_align) if spec.base in PRIM
        else _nested_step(spec, what, owner.xcdr2))
    if owner.xcdr2 and spec.container is not Container.SINGLE and spec.base not in PRIM:
        return _delimited(step, what)
    return step


def _check_bound(spec: FieldSpec, n: int, what: str) -> None:
    if spec.container is Container.SEQUENCE and spec.length is not None and n > spec.length:
        raise DecodeError(DropReason.BOUND, f'{what}: {n} elements exceed the bound '
                          f'{spec.length}')


def _string_step(spec: FieldSpec, what: str) -> Step:
    name, bound = spec.name, spec.string_bound
    if spec.container is Container.SINGLE:
        def step_str(data, pos, out, limit):
            out[name], pos = _read_string(data, pos, what, bound, limit)
            return pos
        return step_str

    def step_strs(data, pos, out, limit):
        if spec.container is Container.SEQUENCE:
            n, pos = _read_u32(data, pos, what)
            _check_bound(spec, n, what)
            _check_count(n, 4, data, pos, what)
        else:
            n = spec.length
        values = []
        for _ in range(n):
            value, pos = _read_string(data, pos, what, bound, limit)
            values.append(value)
        out[name] = values
        return pos
    return step_strs


def _prims_step(spec: FieldSpec, what: str, max_align: int) -> Step:
    """A sequence of primitives (fixed arrays of primitives are inlined in runs)."""
    name = spec.name
    _code, size, typecode = PRIM[spec.base]

    def step_prims(data, pos, out, limit):
        n, pos = _read_u32(data, pos, what)
        _check_bound(spec, n, what)
        if n:
            pos += pad(pos, min(size, max_align))
        _check_count(n, size, data, pos, what)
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


def _nested_step(spec: FieldSpec, what: str, xcdr2: bool) -> Step:
    name, nested = spec.name, spec.nested
    if spec.container is Container.SINGLE:
        def step_nested(data, pos, out, limit):
            out[name], pos = _reader(nested, xcdr2).read(data, pos, limit)
            return pos
        return step_nested

    def step_structs(data, pos, out, limit):
        if spec.container is Container.SEQUENCE:
            n, pos = _read_u32(data, pos, what)
            _check_bound(spec, n, what)
        else:
            n = spec.length
        reader = _reader(nested, xcdr2)
        run = reader.plain_run
        if n and run is not None and not run.has_arrays:
            pos += pad(pos, run.alignment)
            element = run.struct_at(0)
            _check_count(n, element.size, data, pos, what)
            k = len(run.items)
            flat = struct.unpack_from('<' + element.format[1:] * n, data, pos)
            cls = reader.cls
            out[name] = [cls(*flat[i:i + k]) for i in range(0, n * k, k)]
            return pos + element.size * n
        _check_count(n, 1, data, pos, what)
        values = []
        for _ in range(n):
            value, pos = reader.read(data, pos, limit)
            values.append(value)
        out[name] = values
        return pos
    return step_structs


@functools.lru_cache(maxsize=None)
def _reader(cls: type, xcdr2: bool = False) -> _Reader:
    """The compiled deserializer of ``cls`` for one encoding (one per class)."""
    return _Reader(cls, xcdr2)


def deserialize(cls: type, data, has_header: bool = True, *,
                max_string_bytes: Optional[int] = None):
    """Message of class ``cls`` from CDR bytes (XCDR1 or XCDR2 little endian).

    Args:
        cls: the message class.
        data: the sample (bytes-like), with its 4-byte encapsulation header
            unless ``has_header`` is False (then XCDR1).
        has_header: whether ``data`` starts with the encapsulation header.
        max_string_bytes: refuse strings longer than this [bytes] (None: no limit).

    Raises:
        DecodeError: the sample is malformed; ``reason`` says why.
    """
    view = memoryview(data).cast('B') if not isinstance(data, bytes) else memoryview(data)
    xcdr2 = False
    if has_header:
        head = bytes(view[:2])
        if len(view) < 4 or head not in (_XCDR1_LE, _XCDR2_LE):
            name = ENCAPSULATION_NAMES.get(head, 'unknown')
            raise DecodeError(DropReason.ENCAPSULATION, 'data: expected a little-endian plain '
                              f'CDR header 00 01 or 00 07, got {bytes(view[:4]).hex(" ")} '
                              f'({name})')
        xcdr2 = head == _XCDR2_LE
        view = view[4:]
    try:
        obj, _ = _reader(cls, xcdr2).read(view, 0, max_string_bytes)
    except DecodeError:
        raise
    except (struct.error, IndexError, ValueError, TypeError, OverflowError) as exc:
        raise DecodeError(DropReason.MALFORMED, f'{cls.__name__}: {exc}') from None
    return obj
