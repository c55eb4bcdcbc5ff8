"""The parameter reference, generated from the specs every node declares.

``python -m soft_arm_control.bringup.param_docs > docs/parameters.md`` writes it; a test
checks that the committed file is what the specs say (one source, as
generate_parameter_library has it).
"""
from __future__ import annotations

import sys


def node_specs() -> dict:
    """{node: [Param, …]} of every node, as it declares them."""
    from soft_arm_control.ros import controller_node, estimator_node, trajectory_node
    from soft_arm_sim.recording import player_node, record_plan
    from soft_arm_sim.ros import simulator_node
    from soft_arm_sim.ros.realtime import SCHED_PARAMS
    return {'simulator': simulator_node.SPECS, 'controller': controller_node.SPECS,
            'estimator': estimator_node.SPECS, 'trajectory': trajectory_node.SPECS, 'recorder': record_plan.RECORDER_PARAMS,
            'player': player_node.PLAYER_PARAMS, 'every node': SCHED_PARAMS}


def _cell(text: str) -> str:
    return str(text).replace('|', '\\|').replace('\n', ' ')


def markdown() -> str:
    out = ['# Parameters', '',
           'Generated from the parameter specs (`python -m soft_arm_control.bringup.param_docs`);',
           '`ros2 param describe` shows the same text, range and read-only flag. **live**:',
           '`ros2 param set` changes the running node (validated, refused with the reason);',
           'the others are read-only once the node runs. Shared keys (`arm.*`, `synergy.*`,',
           '`sim.*`) are listed under each node that declares them.', '']
    for node, specs in node_specs().items():
        out += [f'## {node}', '', '| parameter | default | allowed | live | meaning |',
                '|---|---|---|---|---|']
        for s in specs:
            out.append(f'| `{s.key}` | `{_cell(s.default)}` | {_cell(s.allowed())} | '
                       f'{"live" if s.dynamic else ""} | {_cell(s.doc)} |')
        out.append('')
    return '\n'.join(out)


def main() -> int:
    sys.stdout.write(markdown())
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
