"""ROS 2 parameters without rclpy: types, descriptors, validation.

Mirrors rclpy's semantics so node code behaves the same on both backends:
a parameter's type is fixed by its default (an override of another type is
an error, e.g. ``-p dt:=1`` for a double: write ``1.0``), ranges are
inclusive, read-only parameters cannot be set after declaration, and every
error names the parameter.
"""
import enum
import math
import numbers
from dataclasses import dataclass
from typing import Any, Optional, Tuple

__all__ = [
    'ParameterType', 'ParameterDescriptor', 'Parameter', 'SetParametersResult',
    'ParameterException', 'InvalidParameterValueException', 'InvalidParameterTypeException',
    'ParameterNotDeclaredException', 'ParameterAlreadyDeclaredException',
    'ParameterUninitializedException', 'ParameterImmutableException',
    'VALUE_FIELDS', 'infer_type', 'check_value',
]


class ParameterType(enum.IntEnum):
    """rcl_interfaces/msg/ParameterType values."""

    NOT_SET = 0
    BOOL = 1
    INTEGER = 2
    DOUBLE = 3
    STRING = 4
    BYTE_ARRAY = 5
    BOOL_ARRAY = 6
    INTEGER_ARRAY = 7
    DOUBLE_ARRAY = 8
    STRING_ARRAY = 9


VALUE_FIELDS = {
    ParameterType.BOOL: 'bool_value', ParameterType.INTEGER: 'integer_value',
    ParameterType.DOUBLE: 'double_value', ParameterType.STRING: 'string_value',
    ParameterType.BYTE_ARRAY: 'byte_array_value', ParameterType.BOOL_ARRAY: 'bool_array_value',
    ParameterType.INTEGER_ARRAY: 'integer_array_value',
    ParameterType.DOUBLE_ARRAY: 'double_array_value',
    ParameterType.STRING_ARRAY: 'string_array_value',
}
"""The field of rcl_interfaces/msg/ParameterValue that holds a value of each type."""


class ParameterException(Exception):
    """Base of the parameter errors (each message names the parameter)."""


class InvalidParameterValueException(ParameterException, ValueError):
    """A value outside the descriptor's range (or otherwise rejected)."""

    def __init__(self, name: str, value: Any, reason: str):
        self.name, self.value, self.reason = name, value, reason
        super().__init__(f'Invalid value {value!r} for parameter {name!r}: {reason}')


class InvalidParameterTypeException(ParameterException, TypeError):
    """A value whose type differs from the declared type."""

    def __init__(self, name: str, value: Any, expected: 'ParameterType'):
        self.name, self.value, self.expected = name, value, expected
        got = infer_type(value)
        hint = ' (write it with a decimal point, e.g. 1.0)' if (
            expected is ParameterType.DOUBLE and got is ParameterType.INTEGER) else ''
        super().__init__(
            f'Trying to set parameter {name!r} to {value!r} of type {got.name}, '
            f'expecting type {expected.name}{hint}')


class ParameterNotDeclaredException(ParameterException, KeyError):
    """Access to a parameter that was never declared."""

    def __init__(self, name: str):
        self.name = name
        super().__init__(f'Parameter {name!r} has not been declared')

    def __str__(self) -> str:
        return self.args[0]


class ParameterAlreadyDeclaredException(ParameterException, ValueError):
    """A second declaration of one name."""

    def __init__(self, name: str):
        super().__init__(f'Parameter {name!r} has already been declared')


class ParameterUninitializedException(ParameterException, ValueError):
    """A statically typed parameter declared without a value and never set."""

    def __init__(self, name: str):
        super().__init__(f'Parameter {name!r} is declared without a value and was not set '
                         '(pass it with -p or --params-file)')


class ParameterImmutableException(ParameterException, ValueError):
    """An attempt to change a read-only parameter."""

    def __init__(self, name: str):
        super().__init__(f'Parameter {name!r} is read-only')


def _is_int(value: Any) -> bool:
    return isinstance(value, numbers.Integral) and not isinstance(value, bool)


def _is_float(value: Any) -> bool:
    return isinstance(value, numbers.Real) and not isinstance(value, numbers.Integral)


def infer_type(value: Any) -> ParameterType:
    """ParameterType of a Python value (as rclpy's Parameter.Type.from_parameter_value).

    Raises:
        TypeError: the value has no parameter type (e.g. a dict or a mixed list).
    """
    if value is None:
        return ParameterType.NOT_SET
    if isinstance(value, bool):
        return ParameterType.BOOL
    if _is_int(value):
        return ParameterType.INTEGER
    if _is_float(value):
        return ParameterType.DOUBLE
    if isinstance(value, str):
        return ParameterType.STRING
    if isinstance(value, (bytes, bytearray)):
        return ParameterType.BYTE_ARRAY
    if isinstance(value, (list, tuple)) or hasattr(value, 'tolist'):
        items = value.tolist() if hasattr(value, 'tolist') else list(value)
        if all(isinstance(v, bytes) for v in items):
            return ParameterType.BYTE_ARRAY
        if all(isinstance(v, bool) for v in items):
            return ParameterType.BOOL_ARRAY
        if all(_is_int(v) for v in items):
            return ParameterType.INTEGER_ARRAY
        if all(_is_float(v) for v in items):
            return ParameterType.DOUBLE_ARRAY
        if all(isinstance(v, str) for v in items):
            return ParameterType.STRING_ARRAY
        raise TypeError(f'parameter value {value!r}: list items must all have one type')
    raise TypeError(f'parameter value {value!r}: type {type(value).__name__} is not a '
                    'parameter type (bool, int, float, str, bytes or a list of one)')


def _range(value, name: str) -> Optional[Tuple[float, float, float]]:
    if value is None:
        return None
    items = tuple(value)
    if len(items) not in (2, 3):
        raise ValueError(f'{name}: expected (lo, hi) or (lo, hi, step), got {value!r}')
    lo, hi = items[0], items[1]
    step = items[2] if len(items) == 3 else 0
    if lo > hi:
        raise ValueError(f'{name}: lo {lo} must not exceed hi {hi}')
    return lo, hi, step


@dataclass(frozen=True)
class ParameterDescriptor:
    """What a parameter means and which values it accepts.

    Args:
        description: what the parameter does, with its unit.
        read_only: if True, the value can only come from the default or overrides.
        floating_point_range: (lo, hi) or (lo, hi, step), inclusive, for doubles.
        integer_range: (lo, hi) or (lo, hi, step), inclusive, for integers.
        additional_constraints: free text shown to users.
        dynamic_typing: allow values of another type than the default's.
    """

    description: str = ''
    read_only: bool = False
    floating_point_range: Optional[Tuple[float, ...]] = None
    integer_range: Optional[Tuple[int, ...]] = None
    additional_constraints: str = ''
    dynamic_typing: bool = False

    def __post_init__(self):
        object.__setattr__(self, 'floating_point_range',
                           _range(self.floating_point_range, 'floating_point_range'))
        object.__setattr__(self, 'integer_range', _range(self.integer_range, 'integer_range'))
        if self.floating_point_range is not None and self.integer_range is not None:
            raise ValueError('ParameterDescriptor: give floating_point_range or integer_range, '
                             'not both')


def check_value(name: str, value: Any, expected: ParameterType,
                descriptor: ParameterDescriptor) -> None:
    """Raise if ``value`` is not acceptable for parameter ``name``.

    Raises:
        InvalidParameterTypeException: wrong type (and not dynamically typed).
        InvalidParameterValueException: outside the range, or not finite in a range.
    """
    try:
        got = infer_type(value)
    except TypeError as exc:
        raise InvalidParameterValueException(name, value, str(exc)) from None
    if (not descriptor.dynamic_typing and expected is not ParameterType.NOT_SET
            and got is not expected):
        raise InvalidParameterTypeException(name, value, expected)
    if got is ParameterType.DOUBLE and descriptor.floating_point_range is not None:
        lo, hi, step = descriptor.floating_point_range
        if not math.isfinite(value):
            raise InvalidParameterValueException(name, value, f'must be finite, in [{lo}, {hi}]')
        # rclpy tolerates values within isclose() of a bound.
        if ((value < lo and not math.isclose(value, lo))
                or (value > hi and not math.isclose(value, hi))):
            raise InvalidParameterValueException(name, value, f'not within range [{lo}, {hi}]')
        if step and not math.isclose(value, hi):
            steps = (value - lo) / step
            if not math.isclose(steps, round(steps)):
                raise InvalidParameterValueException(
                    name, value, f'not a step of {step} from {lo}')
    if got is ParameterType.INTEGER and descriptor.integer_range is not None:
        lo, hi, step = descriptor.integer_range
        if not lo <= value <= hi:
            raise InvalidParameterValueException(name, value, f'not within range [{lo}, {hi}]')
        if step and value != hi and (value - lo) % step:
            raise InvalidParameterValueException(name, value, f'not a step of {step} from {lo}')


class Parameter:
    """A named parameter value (the rclpy.parameter.Parameter shape).

    Args:
        name: parameter name, dotted for nested YAML keys.
        type_: a :class:`ParameterType`; inferred from ``value`` when NOT_SET.
        value: the value.
    """

    Type = ParameterType

    def __init__(self, name: str, type_: ParameterType = ParameterType.NOT_SET,
                 value: Any = None):
        if not isinstance(name, str) or not name:
            raise TypeError(f'name: expected a non-empty str, got {name!r}')
        if not isinstance(type_, ParameterType):
            # Allow Parameter('x', value) the way rclpy users sometimes write it.
            type_, value = ParameterType.NOT_SET, type_
        if type_ is ParameterType.NOT_SET and value is not None:
            type_ = infer_type(value)
        self._name, self._type, self._value = name, type_, value

    @property
    def name(self) -> str:
        """Parameter name."""
        return self._name

    @property
    def type_(self) -> ParameterType:
        """Parameter type."""
        return self._type

    @property
    def value(self) -> Any:
        """Parameter value (None when not set)."""
        return self._value

    def get_parameter_value(self) -> 'ParameterValue':
        """The value in rcl_interfaces/msg/ParameterValue shape (``.double_value`` etc.)."""
        return ParameterValue(self._type, self._value)

    def __repr__(self) -> str:
        return f'Parameter({self._name!r}, {self._type.name}, {self._value!r})'

    def __eq__(self, other: object) -> bool:
        return (isinstance(other, Parameter) and other.name == self.name
                and other.type_ == self.type_ and other.value == self.value)


class ParameterValue:
    """rcl_interfaces/msg/ParameterValue look-alike: ``type`` and one ``*_value`` set."""

    def __init__(self, type_: ParameterType, value: Any):
        self.type = int(type_)
        self.bool_value, self.integer_value, self.double_value, self.string_value = (
            False, 0, 0.0, '')
        self.byte_array_value, self.bool_array_value, self.integer_array_value = [], [], []
        self.double_array_value, self.string_array_value = [], []
        name = VALUE_FIELDS.get(type_)
        if name is not None and value is not None:
            setattr(self, name, list(value) if name.endswith('array_value') else value)


@dataclass
class SetParametersResult:
    """rcl_interfaces/msg/SetParametersResult."""

    successful: bool = True
    reason: str = ''
