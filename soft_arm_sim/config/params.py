"""Configuration as data: parameter specs, ROS parameter files, validation.

Every physical and control constant of the stack is a ROS parameter. Each module that
needs constants declares them once as a list of :class:`Param` specs (key, default,
unit, allowed range). The same specs are used

* by the ROS nodes, which declare every spec as a ROS parameter, and
* by the offline tools, which read the same ``config/*.yaml`` ROS parameter files with
  :func:`~soft_arm_sim.config.param_files.load_param_files`: the sections that match the
  node's fully-qualified name (``/**``, ``/**/controller``, ``/ns/controller``,
  ``controller``; ``*`` one name token, ``**`` any number), merged as rcl does.

:func:`resolve` checks every value against its spec and raises :class:`ConfigError`
naming the bad key and the allowed range.
"""
from __future__ import annotations

import math
import os
import re
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable, Sequence

import numpy as np
import yaml


class ConfigError(ValueError):
    """A configuration value is missing, of the wrong type or out of range."""


@dataclass(frozen=True)
class Param:
    """Spec of one parameter: ``key`` (dotted), ``default``, ``doc`` with unit.

    ``lo``/``hi`` bound a number (or each element of a list), ``choices`` a string,
    ``length`` a list (an int, or a tuple of allowed lengths; ``None``: any).
    ``dynamic``: a running node accepts a new value (``ros2 param set``); else the
    parameter is read-only once the node has started.
    """

    key: str
    default: Any
    doc: str
    lo: float | None = None
    hi: float | None = None
    choices: tuple[str, ...] | None = None
    length: Any = None
    dynamic: bool = False

    def allowed(self) -> str:
        parts = []
        if self.choices is not None:
            parts.append('one of ' + ', '.join(self.choices))
        if self.lo is not None or self.hi is not None:
            lo = '-inf' if self.lo is None else repr(self.lo)
            hi = 'inf' if self.hi is None else repr(self.hi)
            parts.append(f'in [{lo}, {hi}]')
        if self.length is not None:
            parts.append(f'length {self.length}')
        return ' and '.join(parts) or 'any value'


def _check_number(spec: Param, value: Any, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(f'{where}: expected a number ({spec.allowed()}), got {value!r}')
    x = float(value)
    if not math.isfinite(x) or (spec.lo is not None and x < spec.lo) or \
            (spec.hi is not None and x > spec.hi):
        raise ConfigError(f'{where} = {value!r} is out of range: must be {spec.allowed()}')
    return x


def check_value(spec: Param, value: Any) -> Any:
    """Return ``value`` checked against ``spec`` (ints kept, lists as float lists)."""
    key = spec.key
    if spec.choices is not None:
        if value not in spec.choices:
            raise ConfigError(f'{key} = {value!r} is not allowed: must be {spec.allowed()}')
        return value
    if isinstance(spec.default, str):
        if not isinstance(value, str):
            raise ConfigError(f'{key}: expected a string, got {value!r}')
        return value
    if isinstance(spec.default, bool):
        if not isinstance(value, bool):
            raise ConfigError(f'{key}: expected true or false, got {value!r}')
        return value
    if isinstance(spec.default, (list, tuple)):
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            value = [value]
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f'{key}: expected a list of numbers, got {value!r}')
        if isinstance(spec.length, int) and len(value) != spec.length or \
                isinstance(spec.length, tuple) and len(value) not in spec.length:
            raise ConfigError(f'{key} has {len(value)} elements: must have {spec.length}')
        if spec.default and isinstance(list(spec.default)[0], str):     # a list of strings
            bad = [v for v in value if not isinstance(v, str)]
            if bad:
                raise ConfigError(f'{key}: expected a list of strings, got {bad[0]!r}')
            return list(value)
        return [_check_number(spec, v, f'{key}[{i}]') for i, v in enumerate(value)]
    x = _check_number(spec, value, key)
    if isinstance(spec.default, int):
        if x != int(x):
            raise ConfigError(f'{key} = {value!r}: must be a whole number {spec.allowed()}')
        return int(x)
    return x


def resolve(specs: Iterable[Param], values: dict[str, Any] | None = None) -> dict[str, Any]:
    """Validated ``{key: value}`` for ``specs``, defaults filled in.

    Keys of other namespaces (the first dotted component) are ignored, so one merged
    parameter set can feed every component. Raises :class:`ConfigError` for a key of one
    of ``specs``' namespaces that no spec names (a typo must not be silently ignored)
    or for a value out of its allowed range.
    """
    specs = list(specs)
    values = dict(values or {})
    known = {s.key for s in specs}
    spaces = {s.key.split('.')[0] for s in specs}
    unknown = sorted(k for k in values if k not in known and k.split('.')[0] in spaces)
    if unknown:
        raise ConfigError(f'unknown parameter(s) {", ".join(unknown)}; known: '
                          + ', '.join(sorted(known)))
    return {s.key: check_value(s, values.get(s.key, s.default)) for s in specs}


def flatten(tree: dict, prefix: str = '') -> dict[str, Any]:
    """Nested YAML mapping to ROS-style dotted keys."""
    out: dict[str, Any] = {}
    for k, v in tree.items():
        key = f'{prefix}{k}'
        if isinstance(v, dict):
            out.update(flatten(v, key + '.'))
        else:
            out[key] = v
    return out


def config_dir() -> Path:
    """The ``config/`` folder: the source tree's, else the installed share folder."""
    here = Path(__file__).resolve().parents[2] / 'config'
    if here.is_dir():
        return here
    for prefix in [sys.prefix] + os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep):
        cand = Path(prefix) / 'share' / 'soft_arm' / 'config'
        if prefix and cand.is_dir():
            return cand
    raise ConfigError('cannot find the soft_arm config/ folder')


def find_config(name: str | os.PathLike, folder: str | os.PathLike | None = None) -> Path:
    """A config file by path, or by name (with or without ``.yaml``) in ``folder``
    (default :func:`config_dir`)."""
    p = Path(name)
    if p.is_file():
        return p
    folder = Path(folder) if folder is not None else config_dir()
    cand = folder / (p.name if p.suffix == '.yaml' else p.name + '.yaml')
    if cand.is_file():
        return cand
    raise ConfigError(f'config file {name!s} not found (looked in {folder})')


class ParamFileLoader(yaml.SafeLoader):
    """YAML's safe loader, reading the ``!!python/tuple`` sequences that launch_ros writes
    into the parameter files it generates as lists (rcl reads them so too)."""


ParamFileLoader.add_constructor('tag:yaml.org,2002:python/tuple',
                                lambda loader, node: loader.construct_sequence(node))
# a float without a dot (1e-4) is a float, as rcl reads it (YAML 1.1 alone: the string '1e-4')
ParamFileLoader.add_implicit_resolver(
    'tag:yaml.org,2002:float', re.compile(r'^[-+]?[0-9][0-9_]*(?:\.[0-9_]*)?[eE][-+]?[0-9]+$'),
    list('-+0123456789'))


#: The sections a parameter file of the stack may hold: every node, ``/**`` (all nodes)
#: and ``experiment`` (the offline runner's own keys); see :func:`check_sections`.
NODE_SECTIONS = ('**', 'experiment', 'simulator', 'controller', 'estimator', 'trajectory',
                 'recorder', 'player')


def _yaml(text, where: str, loader=yaml.SafeLoader) -> Any:
    """``yaml.load(text, loader)`` (safe); a syntax error is one ConfigError line naming
    ``where`` and the line / column of the problem."""
    try:
        return yaml.load(text, Loader=loader)
    except yaml.YAMLError as exc:
        mark = getattr(exc, 'problem_mark', None)
        at = f' at line {mark.line + 1}, column {mark.column + 1}' if mark else ''
        problem = getattr(exc, 'problem', None) or str(exc).splitlines()[0]
        raise ConfigError(f'{where}: malformed YAML{at}: {problem}') from None


def read_param_file(path: str | os.PathLike) -> dict[str, dict[str, Any]]:
    """``{section: {dotted_key: value}}`` of one ROS parameter file; ``section`` is the
    file's node-name key without its leading ``/`` (``**``, ``**/controller``, …).

    ConfigError (one line naming the file and the key) for malformed YAML, or a file that
    is not a mapping of node sections holding ``ros__parameters``. Sections for any node
    name are read (a renamed node); :func:`check_sections` refuses names that are no node
    of the stack."""
    try:
        with open(path, encoding='utf-8') as fh:
            tree = _yaml(fh, str(path), ParamFileLoader) or {}
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f'{path}: cannot read the parameter file ({exc})') from None
    if not isinstance(tree, dict):
        raise ConfigError(f'{path}: not a ROS parameter file (a mapping of node names to '
                          f'ros__parameters), got a {type(tree).__name__}')
    out = {}
    for node, section in tree.items():
        name = str(node).lstrip('/')
        if not isinstance(section, dict) or 'ros__parameters' not in section:
            raise ConfigError(f'{path}: top-level key {node!r} must hold ros__parameters')
        params = section['ros__parameters'] or {}
        if not isinstance(params, dict):
            raise ConfigError(f'{path}: {node}.ros__parameters must be a mapping')
        out[name] = flatten(params)
    return out


def check_sections(paths: Sequence[str | os.PathLike],
                   known: Sequence[str] = NODE_SECTIONS) -> None:
    """ConfigError (one line naming the file and the section) for a section of ``paths``
    that addresses no node of ``known`` (a typo such as ``simulatr:`` is otherwise
    silently ignored): the node name is the section's last component (``/**/controller``,
    ``/arm1/simulator``)."""
    for path in paths:
        for section in read_param_file(path):
            if section.rsplit('/', 1)[-1] not in known:
                raise ConfigError(f'{path}: unknown top-level key {section!r}: no node of the '
                                  'stack (' + ', '.join(known) + ')')


def per_item(value: Sequence[float], count: int, key: str, what: str) -> np.ndarray:
    """(count,) from a parameter of 1 value (the same for all) or ``count`` values;
    ConfigError naming ``key`` otherwise (``what``: the count's name, e.g. ``'n'``)."""
    v = np.asarray(value, dtype=float).ravel()
    if v.size not in (1, count):
        raise ConfigError(f'{key} has {v.size} values: must have 1 or {what} = {count}')
    return np.full(count, v[0]) if v.size == 1 else v


def matrix_param(value: Sequence[float], n: int, key: str) -> np.ndarray:
    """An n×n matrix from a parameter: 1 value ⇒ value·I, n values ⇒ diagonal,
    n·n values ⇒ full row-major matrix."""
    v = np.asarray(value, dtype=float).ravel()
    if v.size == 1:
        return float(v[0]) * np.eye(n)
    if v.size == n:
        return np.diag(v)
    if v.size == n * n:
        return v.reshape(n, n)
    raise ConfigError(f'{key} has {v.size} values: must have 1 (scalar·I), {n} (diagonal) '
                      f'or {n * n} (full {n}×{n}, row-major)')


def check_spd(mat: np.ndarray, key: str, allow_zero: bool = False) -> np.ndarray:
    """``mat`` if symmetric positive (semi-)definite, else ConfigError naming ``key``."""
    if not np.allclose(mat, mat.T, rtol=1e-12, atol=1e-12):
        raise ConfigError(f'{key} must be symmetric')
    w = np.linalg.eigvalsh(mat)
    if w.min() < 0 or (not allow_zero and w.min() <= 0):
        kind = 'positive semi-definite' if allow_zero else 'positive definite'
        raise ConfigError(f'{key} must be {kind}: smallest eigenvalue {w.min():.3g}')
    return mat


def check_shape(mat: np.ndarray, shape: tuple[int, ...], name: str) -> np.ndarray:
    """``mat`` as a float array of ``shape``, else ValueError naming the matrix."""
    arr = np.asarray(mat, dtype=float)
    if arr.shape != shape:
        raise ValueError(f'{name} must have shape {shape}, got {arr.shape}')
    return arr


def parse_overrides(items: Sequence[str]) -> dict[str, Any]:
    """``["key=value", …]`` (value in YAML syntax) to a dict, for ``--set`` options."""
    out = {}
    for item in items:
        key, sep, value = item.partition('=')
        if not sep or not key:
            raise ConfigError(f'--set {item!r}: expected key=value')
        out[key.strip()] = _yaml(value, f'--set {key.strip()}', ParamFileLoader)
    return out
