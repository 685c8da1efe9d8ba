"""Tests of what the tools share: one_line, and the entry points setup.py installs."""

import ast
import importlib
import os
import pathlib
import subprocess
import sys

from cmdf_ros.tools.cli import one_line
import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]


def executables():
    """Return setup.py's EXECUTABLES of the tools (name -> module), read without running it."""
    tree = ast.parse((ROOT / 'setup.py').read_text())
    for node in tree.body:
        if isinstance(node, ast.Assign) and node.targets[0].id == 'EXECUTABLES':
            table = ast.literal_eval(node.value)
            return {k: v for k, v in table.items() if v.startswith('cmdf_ros.tools.')}
    raise AssertionError('no EXECUTABLES in setup.py')


@pytest.mark.parametrize('text, line', [
    ('one', 'one'), ('  padded \n', 'padded'), ('a\n  b\n\nc', 'a b c'), ('', ''),
    (ValueError('bad value'), 'bad value'), (OSError(2, 'No such file'), '[Errno 2] No such file'),
])
def test_one_line(text, line):
    """Messages become one line: non-blank lines stripped and joined by a space."""
    assert one_line(text) == line


def test_every_tool_entry_point_resolves():
    """Both the console script (module:main) and `python -m module` find the tool."""
    table = executables()
    assert set(table) == {'cmdf-analyze', 'cmdf-launch', 'cmdf-echo', 'cmdf-replay'}
    for name, module in table.items():
        assert callable(importlib.import_module(module).main), name
        spec = importlib.util.find_spec(module)
        if spec.submodule_search_locations:     # a package: `-m` runs its __main__
            assert importlib.util.find_spec(module + '.__main__') is not None, name


@pytest.mark.parametrize('module, prog', [
    ('cmdf_ros.tools.analyze', 'cmdf-analyze'), ('cmdf_ros.tools.launch', 'cmdf-launch'),
])
def test_python_m_help(module, prog):
    """`python -m cmdf_ros.tools.<tool> --help` prints the usage on stdout and exits 0."""
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    proc = subprocess.run([sys.executable, '-m', module, '--help'], capture_output=True,
                          text=True, env=env, timeout=60, check=False)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.startswith(f'usage: {prog} ') and proc.stderr == ''


def test_analyze_subcommand_help_lists_its_options():
    """Each subcommand module adds its own options to the parser."""
    from cmdf_ros.tools import analyze

    parser = analyze.build_parser()
    for argv, option in ((['montecarlo', 'x.yaml', '--runs', '3'], 'runs'),
                         (['sweep-L', 'x.yaml', '--L-max', '4'], 'L_max'),
                         (['plot-k', 'x.yaml', '--plot', 'k.png'], 'plot')):
        args = parser.parse_args(argv)
        assert getattr(args, option) in (3, 4, 'k.png')
        assert callable(args.main)
