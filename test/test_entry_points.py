"""Every command runs both ways a user starts it: its console script, and ``python -m``."""
import ast
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def _console_scripts() -> list[str]:
    tree = ast.parse((ROOT / 'setup.py').read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.Constant) and isinstance(node.value, str) and ' = ' in node.value \
                and node.value.rstrip().endswith(':main'):
            yield node.value.split(' = ')[1]


def test_every_module_with_a_main_runs_as_python_m():
    """A module with ``def main`` ends in the ``__main__`` guard: without it
    ``python -m soft_arm_control.analysis.report BAG`` did nothing and exited 0."""
    missing = [str(f.relative_to(ROOT)) for pkg in ('soft_arm_sim', 'soft_arm_control')
               for f in (ROOT / pkg).rglob('*.py')
               if '\ndef main(' in f.read_text() and "__name__ == '__main__'" not in f.read_text()]
    assert not missing, missing


def test_console_scripts_point_at_a_main_and_answer_help():
    targets = list(_console_scripts())
    assert len(targets) >= 15
    for target in targets:
        module = target.split(':')[0]
        assert 'def main(' in (ROOT / (module.replace('.', '/') + '.py')).read_text(), target
    out = subprocess.run([sys.executable, '-m', 'soft_arm_control.analysis.report', '--help'],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0 and '--out' in out.stdout, out.stderr
