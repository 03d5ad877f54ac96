"""One way to declare, read and check a node's parameters, for both nodes.

A node lists its parameters once, as ``{name: Param(...)}``, and calls
:func:`declare_parameters`, which declares each with its descriptor (type from the
default, range, read-only unless ``live``), accepts the names it had before
(``renamed_from``) for one release with a warning, converts closed choices to
their Enum member and checks vector lengths. What comes back is a plain
``{name: value}`` dict the node builds its core objects from.

Naming scheme (both nodes): lower_snake names with the SI unit as suffix
(``_m``, ``_s``, ``_hz``, ``_n``, ``_n_per_m``), grouped with a dot by the object
they configure (``input.max_age_s``, ``coupling.stiffness_n_per_m``,
``mock.depth_m``); a frame is ``*_frame``; a file is ``*_path``.

A node that cannot start because of a parameter exits with
:data:`EXIT_BAD_PARAMETERS` after one line naming the parameter.
"""
from __future__ import annotations

import dataclasses
import enum
import sys
from typing import Any, Mapping, Optional, Sequence, Type

import ros_runtime as rt

from deformable_haptics_common.validation import check_choice

EXIT_BAD_PARAMETERS = 2
"""Exit status of a node whose parameters (or the files they name) are unusable."""

EXIT_DEVICE_FAULT = 1
"""Exit status of the bridge when the haptic device does not open or faults at start."""

EXIT_SECURITY_REFUSED = 3
"""Exit status of a node that refuses to start because the DDS security it was asked for
(``ROS_SECURITY_ENABLE``, ``ROS_SECURITY_STRATEGY=Enforce``) cannot be provided."""


@dataclasses.dataclass(frozen=True)
class Param:
    """One parameter: default (its type is the parameter's type), description and checks.

    Attributes:
        default: the default value; floats written as floats so the type is DOUBLE.
        description: what it sets, with the unit in brackets.
        live: a set at run time takes effect (the node's set callback applies it);
            otherwise the parameter is read-only and a restart changes it.
        lo, hi: inclusive range (floating-point or integer by the default's type).
        choices: an Enum whose values are the accepted strings; the read value is the member.
        length: required length of an array parameter.
        renamed_from: names this parameter had before; still accepted at start-up, with
            a warning, for one release.
    """

    default: Any
    description: str
    live: bool = False
    lo: Optional[float] = None
    hi: Optional[float] = None
    choices: Optional[Type[enum.Enum]] = None
    length: Optional[int] = None
    renamed_from: Sequence[str] = ()

    def descriptor(self) -> 'rt.ParameterDescriptor':
        """The ROS parameter descriptor (read-only unless live, range, constraints)."""
        kwargs: dict = {'description': self.full_description(), 'read_only': not self.live}
        if self.lo is not None or self.hi is not None:
            key = 'integer_range' if isinstance(self.default, int) and \
                not isinstance(self.default, bool) else 'floating_point_range'
            kwargs[key] = (self.lo, self.hi)
        if self.choices is not None:
            kwargs['additional_constraints'] = 'one of ' + ', '.join(
                str(m.value) for m in self.choices)
        elif self.length is not None:
            kwargs['additional_constraints'] = f'{self.length} numbers'
        return rt.ParameterDescriptor(**kwargs)

    def full_description(self) -> str:
        """The description, with the accepted choices appended when there are any."""
        if self.choices is None:
            return self.description
        return f'{self.description}: ' + ', '.join(str(m.value) for m in self.choices)


def check_value(name: str, spec: Param, value):
    """Check what the range in the descriptor cannot: choices and lengths. Returns the value.

    Raises ValueError naming the parameter.
    """
    if spec.choices is not None:
        try:
            return check_choice(f'parameter {name!r}', value, spec.choices)
        except ValueError as exc:
            raise ValueError(str(exc)) from None
    if spec.length is not None and len(value) != spec.length:
        raise ValueError(f'parameter {name!r} must be {spec.length} numbers, got {list(value)!r}')
    return value


def declare_parameters(node, schema: Mapping[str, Param]) -> dict:
    """Declare every parameter of ``schema`` on ``node`` and return ``{name: checked value}``.

    An old name from ``renamed_from`` is declared too (read-only, described as
    deprecated); when it was given a value that differs from the default and the
    new name was not, its value is used for the new name and the node logs a
    warning naming both.
    """
    values: dict = {}
    logger = node.get_logger()
    for name, spec in schema.items():
        default = spec.default
        for old in spec.renamed_from:
            node.declare_parameter(old, spec.default, rt.ParameterDescriptor(
                description=f'deprecated: renamed to {name}; accepted at start-up until the '
                            'next release', read_only=True))
            old_value = node.get_parameter(old).value
            if old_value != spec.default:
                logger.warning(f'parameter {old!r} is deprecated: use {name!r} '
                               '(the old name goes in the next release)')
                default = old_value
        node.declare_parameter(name, default, spec.descriptor())
        values[name] = check_value(name, spec, node.get_parameter(name).value)
    return values


def deprecated_names(schema: Mapping[str, Param]) -> dict:
    """``{old name: new name}`` of every rename in ``schema``."""
    return {old: name for name, spec in schema.items() for old in spec.renamed_from}


def start_runtime(node_name: str, args) -> Optional[int]:
    """``rt.init(args)``; None when the runtime is up, else the exit status to return.

    A security refusal (:class:`ros_runtime.SecurityError`) is one line on stderr and
    :data:`EXIT_SECURITY_REFUSED`, never a traceback.
    """
    try:
        rt.init(args=sys.argv if args is None else args)
    except rt.SecurityError as exc:
        return report_security_refusal(node_name, exc)
    return None


def report_security_refusal(node_name: str, exc: BaseException) -> int:
    """Write why the node will not start unsecured; return :data:`EXIT_SECURITY_REFUSED`."""
    sys.stderr.write(f'{node_name}: {exc}\n')
    sys.stderr.flush()
    return EXIT_SECURITY_REFUSED


def report_bad_parameters(node_name: str, exc: BaseException) -> int:
    """Write the one-line reason a node could not start; return :data:`EXIT_BAD_PARAMETERS`."""
    sys.stderr.write(f'{node_name}: {rt.describe_parameter_error(exc)}\n')
    sys.stderr.flush()
    return EXIT_BAD_PARAMETERS
