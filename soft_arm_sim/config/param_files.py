"""ROS parameter files as rcl reads them: which sections apply to a node, in which order.

A parameter file's top-level keys name the nodes a section is for: ``/**`` (every node),
``/**/controller`` (a node named controller in any namespace: the shipped files use this
form, so they work under ``-r __ns:=/arm1``), ``/ns/controller``, ``controller`` (=
``/controller``), ``/*/controller``. :func:`section_matches` is rcl's rule,
:func:`load_param_files` its precedence over several ``--params-file`` files, so that the
offline tools (soft-arm-experiment, the recorder's provenance, soft-arm-launch) see what
a node sees. :func:`experiment_files` layers an experiment on the files it builds on.
"""
from __future__ import annotations

import os
import re
from pathlib import Path
from typing import Any, Iterable, Sequence

from soft_arm_sim.config.params import ConfigError, find_config, flatten, read_param_file

_NAME_TOKEN = re.compile(r'[A-Za-z0-9_]+|\*\*?')     # a name, * or **, as rcl accepts


def _tokens(name: str, what: str) -> list[str]:
    tokens = str(name).strip('/').split('/')
    bad = [t for t in tokens if not _NAME_TOKEN.fullmatch(t)]
    if bad:
        raise ConfigError(f'{what} {name!r}: {bad[0]!r} is not a name, * or ** (rcl rules)')
    return tokens


def section_matches(section: str, node_fqn: str) -> bool:
    """Whether the parameter-file section ``section`` applies to the node ``node_fqn``.

    rcl's rule: both are split into ``/`` tokens; ``*`` matches exactly one token, ``**``
    any number (also none), a name itself; a relative section or node name is taken from
    the root (``controller`` is ``/controller``, not ``/ns/controller``). So ``/**`` is
    every node, ``/**/controller`` a node named controller in any namespace, ``/*/controller``
    one in a namespace of one token.
    """
    pat, name = _tokens(section, 'section'), _tokens(node_fqn, 'node name')

    def match(i: int, j: int) -> bool:
        if i == len(pat):
            return j == len(name)
        if pat[i] == '**':
            return any(match(i + 1, k) for k in range(j, len(name) + 1))
        return j < len(name) and pat[i] in ('*', name[j]) and match(i + 1, j + 1)
    return match(0, 0)


def _sections(source) -> dict[str, dict[str, Any]]:
    """:func:`read_param_file` of a path; a mapping as it returns, or a raw YAML tree
    (``{section: {'ros__parameters': {...}}}``), as is."""
    if isinstance(source, (str, os.PathLike)):
        return read_param_file(source)
    return {str(k).lstrip('/'): flatten(v['ros__parameters'] or {})
            if isinstance(v, dict) and 'ros__parameters' in v else dict(v)
            for k, v in source.items()}


def sections_for(source, node_fqn: str) -> list[str]:
    """The section keys of ``source`` (a parameter file's path, or a mapping as
    :func:`read_param_file` returns) that apply to node ``node_fqn``, in file order."""
    return [k for k in _sections(source) if section_matches(k, node_fqn)]


def has_own_section(sources: Iterable, node_fqn: str) -> bool:
    """Whether any of ``sources`` has a section that applies to ``node_fqn`` and names
    the node (not only ``*``/``**``): False means the node runs on ``/**`` and its
    built-in defaults, which a node should warn about."""
    return any(_tokens(k, 'section')[-1] not in ('*', '**')
               for src in sources for k in sections_for(src, node_fqn))


def load_param_files(sources: Sequence, node: str) -> dict[str, Any]:
    """Parameters node ``node`` (a name, ``/`` prepended, or a fully-qualified name)
    receives from ``sources`` (paths, or mappings as :func:`read_param_file` returns)
    given as ``--params-file`` in this order.

    rcl's precedence: the sections of all files form one list, each section key at its
    first appearance (a later file's ``/**`` adds to the first file's ``/**``); the
    matching sections are applied in that order, later values overriding earlier ones.
    So with files that open with ``/**``, a node's own section beats ``/**`` whatever
    the file: a key belongs in ``/**`` or in a node section, in every file alike.
    """
    fqn = node if str(node).startswith('/') else '/' + str(node)
    entries: dict[str, dict[str, Any]] = {}
    for src in sources:
        for key, params in _sections(src).items():
            entries.setdefault(key, {}).update(params)
    merged: dict[str, Any] = {}
    for key, params in entries.items():
        if section_matches(key, fqn):
            merged.update(params)
    return merged


def experiment_files(name: str | os.PathLike,
                     folder: str | os.PathLike | None = None) -> list[Path]:
    """Parameter files of an experiment, in ``--params-file`` order: the files its
    ``/**`` key ``base_files`` lists (found next to it, e.g. the stack defaults and the
    arm), then itself."""
    path = find_config(name, folder)
    base = read_param_file(path).get('**', {}).get('base_files') or []
    if isinstance(base, str):
        base = [base]
    return [find_config(b, path.parent) for b in base if b] + [path]


def node_overrides(overrides: dict[str, Any] | None, node: str) -> dict[str, Any]:
    """The ``--set`` overrides node ``node`` gets: unqualified ``key`` (every node) and
    ``node:key`` (this node only; the node's own beat the unqualified ones)."""
    common, own = {}, {}
    for key, value in (overrides or {}).items():
        target, sep, bare = str(key).rpartition(':')
        if not sep:
            common[key] = value
        elif target == node:
            own[bare] = value
    return {**common, **own}


def addressed_nodes(sources: Iterable) -> list[str]:
    """The node names the sections of ``sources`` are for (the last token of every section
    that names one: ``/**/controller`` → ``controller``), sorted."""
    return sorted({t[-1] for src in sources for t in map(lambda k: _tokens(k, 'section'),
                                                           _sections(src))
                   if t[-1] not in ('*', '**')})


def params_files_in(args: Sequence[str]) -> list[str]:
    """The ``--params-file`` files of a command line (``sys.argv``), in order."""
    args = list(args)
    return [b for a, b in zip(args, args[1:]) if a == '--params-file']


def no_own_section(files: Sequence, node_fqn: str) -> str | None:
    """The warning a node should log when ``files`` (its ``--params-file`` files) hold
    no section of its own (see :func:`has_own_section`), else None."""
    if not files or has_own_section(files, node_fqn):
        return None
    name = _tokens(node_fqn, 'node name')[-1]
    return (f'no section for {node_fqn} in {", ".join(map(str, files))}: it runs on the '
            f'files\' /** values and its built-in defaults (a section /**/{name} applies '
            'in any namespace)')


def experiment_params(name: str | os.PathLike, node: str,
                      overrides: dict[str, Any] | None = None) -> dict[str, Any]:
    """What ``node`` receives from experiment ``name`` (its files, :func:`experiment_files`),
    with ``overrides`` (:func:`node_overrides`) on top."""
    params = load_param_files(experiment_files(name), node)
    params.update(node_overrides(overrides, node))
    return params
