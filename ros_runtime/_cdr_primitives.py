"""The CDR building blocks the encoder (:mod:`._codec`) and decoder (:mod:`._cdr_decode`) share.

A :class:`Run` is a list of consecutive primitive scalars and fixed primitive
arrays (nested fixed-size structs inlined) that one ``struct.Struct`` packs or
unpacks at once; its padding depends only on the run's start offset modulo 8
and on the largest alignment of the encoding (8 in XCDR1, 4 in XCDR2).
"""
import operator
import struct
from typing import Any, Dict, List, Optional, Sequence, Tuple

__all__ = ['PRIM', 'U32', 'pad', 'Run', 'as_list']

PRIM: Dict[str, Tuple[str, int, Optional[str]]] = {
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
"""ROS primitive -> (struct code, size [bytes] == XCDR1 alignment, array.array code)."""

U32 = struct.Struct('<I')


def pad(offset: int, alignment: int) -> int:
    """Bytes of padding that align ``offset`` to ``alignment``."""
    return (-offset) % alignment


class Run:
    """Consecutive primitive scalars / fixed primitive arrays, packed at once.

    Args:
        items: (attribute path, ROS primitive, count) with count > 1 for ``T[N]``.
        max_align: largest alignment of the encoding [bytes]: 8 (XCDR1) or 4 (XCDR2).
    """

    def __init__(self, items: List[Tuple[str, str, int]], max_align: int = 8):
        self.items = items
        self.max_align = max_align
        self.paths = [path for path, _, _ in items]
        self.has_arrays = any(count != 1 for _, _, count in items)
        self.alignment = min(max_align, max(PRIM[base][1] for _, base, _ in items))
        self._structs: List[Optional[struct.Struct]] = [None] * 8
        getter = operator.attrgetter(*self.paths)
        self.getter = getter if len(self.paths) > 1 else (lambda obj: (getter(obj),))

    def struct_at(self, offset: int) -> struct.Struct:
        """The packer for a run starting at ``offset`` (only offset % 8 matters)."""
        cached = self._structs[offset & 7]
        if cached is None:
            fmt, pos = ['<'], offset & 7
            for _, base, count in self.items:
                code, size, _ = PRIM[base]
                gap = pad(pos, min(size, self.max_align))
                codes = f'{count}{code}' if code == 'c' or count == 1 else code * count
                fmt.append('x' * gap + codes)
                pos += gap + size * count
            cached = struct.Struct(''.join(fmt))
            self._structs[offset & 7] = cached
        return cached

    def is_plain(self) -> bool:
        """Whether every element of a sequence of this run shares one layout.

        True when the run's size is a multiple of its alignment, so each
        element starts at the same offset modulo the alignment.
        """
        first = self.struct_at(0)
        return (first.size % self.alignment == 0
                and first.format == self.struct_at(self.alignment).format)

    def values(self, obj) -> Sequence[Any]:
        """The flat values of the run's fields of ``obj`` (arrays expanded)."""
        raw = self.getter(obj)
        if not self.has_arrays:
            return raw
        flat: List[Any] = []
        for value, (path, base, count) in zip(raw, self.items):
            if count == 1:
                flat.append(value)
            else:
                seq = as_list(value, base)
                if len(seq) != count:
                    raise ValueError(f'{path}: expected {count} values, got {len(seq)}')
                flat.extend(seq)
        return flat


def as_list(value, base: str) -> Sequence[Any]:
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
