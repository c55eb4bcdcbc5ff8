"""docs/parameters.md is what the specs say (regenerate: see its first lines)."""
from pathlib import Path

from soft_arm_control.bringup.param_docs import markdown


def test_parameter_reference_is_generated_from_the_specs():
    doc = Path(__file__).resolve().parent.parent / 'docs' / 'parameters.md'
    assert doc.read_text() == markdown(), \
        'docs/parameters.md is stale: python -m soft_arm_control.bringup.param_docs > docs/parameters.md'
