"""Parameter specs as ROS parameters: declared with their descriptors, validated, and
either applied while the node runs or refused as read-only (rclpy).

Every :class:`~soft_arm_sim.config.params.Param` spec becomes one ROS parameter whose
``ParameterDescriptor`` carries the spec's documentation with its unit and allowed range,
a ``floating_point_range`` / ``integer_range`` for bounded scalars and ``read_only`` unless
the spec is ``dynamic``. ``ros2 param describe`` shows all of it; ``ros2 param set`` on a
read-only parameter is refused by rclpy, on a dynamic one the new value is validated by
the same :func:`~soft_arm_sim.config.params.resolve` as at start-up and by the node's own
check (e.g. a gain matrix must be positive definite), then applied — or refused with the
reason.
"""
from __future__ import annotations

import math
from typing import Any, Callable, Iterable

from rcl_interfaces.msg import (FloatingPointRange, IntegerRange, ParameterDescriptor,
                                SetParametersResult)
from rclpy.exceptions import InvalidParameterValueException
from rclpy.node import Node
from rclpy.parameter import Parameter

from soft_arm_sim.config.params import ConfigError, Param, resolve

#: Parameters every node accepts and ignores (used by the offline loader).
IGNORED_PARAMS = [Param('base_files', [''], 'parameter files an experiment file is layered on (loader only)')]


def to_python(value: Any) -> Any:
    """ROS parameter value (arrays may come back as array.array) → plain Python."""
    if isinstance(value, (str, bool, int, float)) or value is None:
        return value
    return list(value)


def descriptor(spec: Param) -> ParameterDescriptor:
    """The ParameterDescriptor of ``spec`` (description, range, read-only)."""
    desc = ParameterDescriptor(description=f'{spec.doc} ({spec.allowed()})',
                               additional_constraints=spec.allowed(), dynamic_typing=True,
                               read_only=not spec.dynamic)
    scalar = isinstance(spec.default, (int, float)) and not isinstance(spec.default, bool)
    if scalar and spec.lo is not None and spec.hi is not None and \
            math.isfinite(spec.lo) and math.isfinite(spec.hi):
        if isinstance(spec.default, int):
            desc.integer_range = [IntegerRange(from_value=int(spec.lo), to_value=int(spec.hi),
                                               step=0)]
        else:
            desc.floating_point_range = [FloatingPointRange(
                from_value=float(spec.lo), to_value=float(spec.hi), step=0.0)]
    return desc


def _overrides(node: Node) -> dict[str, Any]:
    """Values given to the node (``--params-file``/``-p``) for parameters it may not
    declare — rclpy keeps them only in this attribute (no public accessor)."""
    return getattr(node, '_parameter_overrides', {}) or {}


def declare_params(node: Node, specs: Iterable[Param],
                   on_change: Callable[[dict, set], None] | None = None) -> dict[str, Any]:
    """Declare ``specs`` (and IGNORED_PARAMS) on ``node``; return the validated values.

    Raises :class:`ConfigError` naming the key for a value out of range, and for an
    override in one of the specs' namespaces that no spec declares (a typo must not be
    silently ignored). With ``on_change(values, changed)`` a ``ros2 param set`` of a
    dynamic spec is validated with every other value as it is, passed to ``on_change``
    (which may raise ConfigError to refuse it) and then kept.
    """
    specs = list(specs)
    for spec in specs + IGNORED_PARAMS:
        if node.has_parameter(spec.key):
            continue
        default = list(spec.default) if isinstance(spec.default, (list, tuple)) else spec.default
        try:
            node.declare_parameter(spec.key, default, descriptor(spec))
        except InvalidParameterValueException as exc:
            raise ConfigError(f'{spec.key} is out of range: must be {spec.allowed()} '
                              f'({exc})') from None
    values = {s.key: to_python(node.get_parameter(s.key).value) for s in specs}
    spaces = {s.key.split('.')[0] for s in specs if '.' in s.key}
    declared = {s.key for s in specs} | {s.key for s in IGNORED_PARAMS}
    for key, param in _overrides(node).items():
        if key not in declared and key.split('.')[0] in spaces:
            values[key] = to_python(param.value if isinstance(param, Parameter) else param)
    current = resolve(specs, values)
    if on_change is not None:
        by_key = {s.key: s for s in specs}

        def check(params: list[Parameter]) -> SetParametersResult:
            mine = [p for p in params if p.name in by_key]
            if not mine:
                return SetParametersResult(successful=True)
            new = dict(current)
            new.update({p.name: to_python(p.value) for p in mine})
            try:
                new = resolve(specs, new)
                on_change(new, {p.name for p in mine})
            except ValueError as exc:            # ConfigError, or a value of no use
                return SetParametersResult(successful=False, reason=f'{exc}')
            current.update(new)
            return SetParametersResult(successful=True)
        node.add_on_set_parameters_callback(check)
    return current
