"""The parameter store of a Cyclone DDS node, with rclpy's methods and semantics.

Mixed into the backend's Node: declare / get / set / undeclare, on-set
callbacks, read-only and range checks (reasons in SetParametersResult),
list / describe / types for the parameter services, and a ParameterEvent
on /parameter_events for each declare, set and delete. The node provides
``_rt_parameter_events`` (a publisher or None), ``_rt_clock`` and
``get_fully_qualified_name``, and calls ``_rt_init_parameters`` first.
"""
from typing import Any, Callable, Dict, List, Optional, Sequence, Tuple

from ros_runtime._parameter_services import (descriptor_to_msg, list_parameter_names,
                                             parameter_event)
from ros_runtime.parameters import (InvalidParameterValueException, Parameter,
                                    ParameterAlreadyDeclaredException, ParameterDescriptor,
                                    ParameterImmutableException, ParameterNotDeclaredException,
                                    ParameterType, ParameterUninitializedException,
                                    SetParametersResult, check_value, infer_type)

__all__ = ['ParameterStore']


class _ParameterEntry:
    __slots__ = ('value', 'type_', 'descriptor')

    def __init__(self, value, type_, descriptor):
        self.value, self.type_, self.descriptor = value, type_, descriptor


class ParameterStore:
    """Parameters of a node (a mixin of the Cyclone backend's Node).

    The node calls :meth:`_rt_init_parameters` before declaring any.
    """

    _rt_allow_undeclared = False

    def _rt_init_parameters(self, overrides: Dict[str, Any], allow_undeclared: bool) -> None:
        """Start empty; ``overrides`` (name -> value) win over declared defaults."""
        self._rt_overrides = overrides
        self._rt_parameters: Dict[str, _ParameterEntry] = {}
        self._rt_allow_undeclared = allow_undeclared
        self._rt_set_callbacks: List[Callable[[List[Parameter]], SetParametersResult]] = []

    def declare_parameter(self, name: str, value: Any = None,
                          descriptor: Optional[ParameterDescriptor] = None,
                          ignore_override: bool = False) -> Parameter:
        """Declare a parameter with a typed default; an override (-p, params file) wins.

        Args:
            name: parameter name (dotted for nested YAML keys).
            value: default value, or a Parameter.Type to declare without a default.
            descriptor: description, read_only, ranges.
            ignore_override: ignore -p / params-file values.

        Raises:
            ParameterAlreadyDeclaredException: declared twice.
            InvalidParameterTypeException: an override of another type than the default.
            InvalidParameterValueException: the value is outside the descriptor's range.
        """
        if not isinstance(name, str) or not name:
            raise TypeError(f'name: expected a non-empty str, got {name!r}')
        descriptor = descriptor or ParameterDescriptor()
        if not isinstance(descriptor, ParameterDescriptor):
            raise TypeError(f'descriptor of {name!r}: expected a ros_runtime.ParameterDescriptor')
        if name in self._rt_parameters:
            raise ParameterAlreadyDeclaredException(name)
        if isinstance(value, ParameterType):
            type_, value = value, None
        else:
            try:
                type_ = infer_type(value)
            except TypeError as exc:
                raise InvalidParameterValueException(name, value, str(exc)) from None
        if not ignore_override and name in self._rt_overrides:
            value = self._rt_overrides[name]
            if type_ is ParameterType.NOT_SET:
                type_ = infer_type(value)
        if value is not None:
            check_value(name, value, type_, descriptor)
            value = list(value) if isinstance(value, tuple) else value
        entry = _ParameterEntry(value, type_, descriptor)
        if value is not None and self._rt_set_callbacks:
            self._rt_run_set_callbacks([Parameter(name, type_, value)], raise_on_failure=True)
        self._rt_parameters[name] = entry
        declared = Parameter(name, type_, value)
        self._rt_publish_parameter_event(new=[declared])
        return declared

    def declare_parameters(self, namespace: str,
                           parameters: Sequence[Tuple]) -> List[Parameter]:
        """Declare several ``(name, value[, descriptor])`` under ``namespace.``."""
        declared = []
        for item in parameters:
            pname = f'{namespace}.{item[0]}' if namespace else item[0]
            declared.append(self.declare_parameter(pname, *item[1:]))
        return declared

    def undeclare_parameter(self, name: str) -> None:
        """Forget a declared parameter."""
        entry = self._rt_parameters.get(name)
        if entry is None:
            raise ParameterNotDeclaredException(name)
        if entry.descriptor.read_only:
            raise ParameterImmutableException(name)
        del self._rt_parameters[name]

    def has_parameter(self, name: str) -> bool:
        """Whether ``name`` is declared."""
        return name in self._rt_parameters

    def get_parameter(self, name: str) -> Parameter:
        """The declared parameter ``name`` (``.value`` holds its value).

        Raises:
            ParameterNotDeclaredException: never declared.
            ParameterUninitializedException: declared by type only and never set.
        """
        entry = self._rt_parameters.get(name)
        if entry is None:
            raise ParameterNotDeclaredException(name)
        if entry.value is None and entry.type_ is not ParameterType.NOT_SET:
            raise ParameterUninitializedException(name)
        return Parameter(name, entry.type_, entry.value)

    def get_parameter_or(self, name: str, alternative_value: Optional[Parameter] = None):
        """The parameter, or ``alternative_value`` when it is not declared."""
        if name not in self._rt_parameters:
            return alternative_value if alternative_value is not None else Parameter(name)
        return self.get_parameter(name)

    def get_parameters(self, names: Sequence[str]) -> List[Parameter]:
        """get_parameter for each name."""
        return [self.get_parameter(n) for n in names]

    def get_parameters_by_prefix(self, prefix: str) -> Dict[str, Parameter]:
        """Declared parameters under ``prefix.``, keyed by the rest of the name."""
        start = prefix + '.' if prefix else ''
        return {n[len(start):]: self.get_parameter(n) for n in self._rt_parameters
                if n.startswith(start)}

    def get_parameter_descriptor(self, name: str) -> ParameterDescriptor:
        """Descriptor of a declared parameter."""
        entry = self._rt_parameters.get(name)
        if entry is None:
            raise ParameterNotDeclaredException(name)
        return entry.descriptor

    def add_on_set_parameters_callback(
            self, callback: Callable[[List[Parameter]], SetParametersResult]) -> Callable:
        """Call ``callback(parameters)`` before values change; it may refuse them."""
        self._rt_set_callbacks.insert(0, callback)
        return callback

    def remove_on_set_parameters_callback(self, callback: Callable) -> None:
        """Undo add_on_set_parameters_callback."""
        self._rt_set_callbacks.remove(callback)

    def _rt_run_set_callbacks(self, parameters: List[Parameter], *,
                           raise_on_failure: bool) -> SetParametersResult:
        for callback in self._rt_set_callbacks:
            result = callback(parameters)
            if not getattr(result, 'successful', False):
                if raise_on_failure:
                    raise InvalidParameterValueException(
                        parameters[0].name, parameters[0].value,
                        getattr(result, 'reason', '') or 'refused by the node')
                return result
        return SetParametersResult(successful=True)

    def set_parameters(self, parameter_list: Sequence[Parameter]) -> List[SetParametersResult]:
        """Set declared parameters one by one; a result per parameter (failures not raised).

        Raises:
            ParameterNotDeclaredException: a name was never declared (unless undeclared
                parameters are allowed).
        """
        return [self._rt_set_one(p) for p in parameter_list]

    def set_parameters_atomically(
            self, parameter_list: Sequence[Parameter]) -> SetParametersResult:
        """Set all or none (a value of type NOT_SET deletes a dynamically typed parameter)."""
        checks = [self._rt_check_set(p) for p in parameter_list]
        for result in checks:
            if not result.successful:
                return result
        result = self._rt_run_set_callbacks(list(parameter_list), raise_on_failure=False)
        if result.successful:
            self._rt_store_all(parameter_list)
        return result

    def _rt_store_all(self, parameter_list: Sequence[Parameter]) -> None:
        event: Dict[str, List[Parameter]] = {'new': [], 'changed': [], 'deleted': []}
        for parameter in parameter_list:
            event[self._rt_store(parameter)].append(parameter)
        self._rt_publish_parameter_event(**event)

    def _rt_publish_parameter_event(self, **lists: Sequence[Parameter]) -> None:
        publisher = self._rt_parameter_events
        if publisher is None:
            return
        publisher.publish(parameter_event(
            self.get_fully_qualified_name(), self._rt_clock.now().to_msg(), **lists))

    def _rt_check_set(self, parameter: Parameter) -> SetParametersResult:
        entry = self._rt_parameters.get(parameter.name)
        if entry is None:
            if not self._rt_allow_undeclared:
                raise ParameterNotDeclaredException(parameter.name)
            return SetParametersResult(successful=True)
        if entry.descriptor.read_only:
            return SetParametersResult(False, str(ParameterImmutableException(parameter.name)))
        if parameter.type_ is ParameterType.NOT_SET:
            if entry.descriptor.dynamic_typing:
                return SetParametersResult(successful=True)
            return SetParametersResult(
                False, f'Parameter {parameter.name!r} is statically typed: it cannot be '
                'undeclared (static parameter cannot be undeclared)')
        try:
            check_value(parameter.name, parameter.value, entry.type_, entry.descriptor)
        except (TypeError, ValueError) as exc:
            return SetParametersResult(False, str(exc))
        return SetParametersResult(successful=True)

    def _rt_store(self, parameter: Parameter) -> str:
        """Store a checked parameter; 'new', 'changed' or 'deleted' (for the event)."""
        entry = self._rt_parameters.get(parameter.name)
        if parameter.type_ is ParameterType.NOT_SET:
            self._rt_parameters.pop(parameter.name, None)
            return 'deleted'
        if entry is None:
            self._rt_parameters[parameter.name] = _ParameterEntry(
                parameter.value, parameter.type_, ParameterDescriptor(dynamic_typing=True))
            return 'new'
        was_set = entry.value is not None
        entry.value = parameter.value
        if entry.descriptor.dynamic_typing:
            entry.type_ = parameter.type_
        return 'changed' if was_set else 'new'

    def _rt_set_one(self, parameter: Parameter) -> SetParametersResult:
        result = self._rt_check_set(parameter)
        if not result.successful:
            return result
        result = self._rt_run_set_callbacks([parameter], raise_on_failure=False)
        if result.successful:
            self._rt_store_all([parameter])
        return result

    def list_parameters(self, prefixes: List[str], depth: int):
        """Names of the declared parameters (rclpy's Node.list_parameters).

        Args:
            prefixes: keep names equal to a prefix or under ``prefix.``; [] for all.
            depth: how many dotted levels below a prefix (0: any).

        Returns:
            rcl_interfaces/msg/ListParametersResult (``names``, ``prefixes``).

        Raises:
            TypeError: prefixes not a list of str, or depth not an int.
            ValueError: negative depth.
        """
        if not isinstance(prefixes, list) or not all(isinstance(p, str) for p in prefixes):
            raise TypeError('prefixes: expected a list of str')
        if not isinstance(depth, int):
            raise TypeError('depth: expected an int')
        return list_parameter_names(list(self._rt_parameters), prefixes, depth)

    def get_parameter_type(self, name: str) -> ParameterType:
        """Type of a declared parameter (NOT_SET for an undeclared one if allowed).

        Raises:
            ParameterNotDeclaredException: not declared, and undeclared ones not allowed.
        """
        entry = self._rt_parameters.get(name)
        if entry is not None:
            return entry.type_ if entry.value is not None else ParameterType.NOT_SET
        if self._rt_allow_undeclared:
            return ParameterType.NOT_SET
        raise ParameterNotDeclaredException(name)

    def get_parameter_types(self, names: Sequence[str]) -> List[ParameterType]:
        """get_parameter_type for each name."""
        return [self.get_parameter_type(n) for n in names]

    def describe_parameter(self, name: str) -> ParameterDescriptor:
        """Descriptor of ``name`` (a default one for an undeclared name if allowed).

        Raises:
            ParameterNotDeclaredException: not declared, and undeclared ones not allowed.
        """
        entry = self._rt_parameters.get(name)
        if entry is not None:
            return entry.descriptor
        if self._rt_allow_undeclared:
            return ParameterDescriptor()
        raise ParameterNotDeclaredException(name)

    def describe_parameters(self, names: Sequence[str]) -> List[ParameterDescriptor]:
        """describe_parameter for each name."""
        return [self.describe_parameter(n) for n in names]

    def _rt_describe_msg(self, name: str):
        """rcl_interfaces/msg/ParameterDescriptor of ``name`` (for describe_parameters)."""
        descriptor = self.describe_parameter(name)
        entry = self._rt_parameters.get(name)
        type_ = entry.type_ if entry is not None else ParameterType.NOT_SET
        return descriptor_to_msg(name, type_, descriptor)
