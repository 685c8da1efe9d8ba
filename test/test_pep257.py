"""The house style: ament_pep257 docstring conventions."""

from ament_pep257.main import main
import pytest


@pytest.mark.linter
@pytest.mark.pep257
def test_pep257():
    """Check docstrings of the package, tests, tools and benchmarks."""
    rc = main(argv=['cmdf_ros', 'test', 'bench', 'setup.py'])
    assert rc == 0, 'Found code style errors / warnings'
