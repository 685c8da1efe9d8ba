"""
The package's shape: imports run one way, modules stay small, the lower layers need no rclpy.

Layers, lowest first: core (the math), codec (message layouts), protocol (the nodes' logic
as plain classes), nodes (thin rclpy nodes), tools (command-line programs). A module may
import its own layer and the ones below it, never one above.
"""

import ast
import os
import subprocess
import sys

import pytest

ROOT = os.path.join(os.path.dirname(__file__), '..')
PACKAGE = os.path.join(ROOT, 'cmdf_ros')
LAYERS = ('core', 'codec', 'protocol', 'nodes', 'tools')
MAX_LINES = 400
LONGER_ALLOWED = {'nodes/monitor.py': 250}
"""Exceptions to MAX_LINES: a monitor node cap (tighter)."""


def _modules():
    for folder, _, files in os.walk(PACKAGE):
        for name in sorted(files):
            if name.endswith('.py'):
                path = os.path.join(folder, name)
                yield os.path.relpath(path, PACKAGE).replace(os.sep, '/'), path


def _layer(relpath):
    top = relpath.split('/')[0]
    top = top[:-3] if top.endswith('.py') else top
    return LAYERS.index(top) if top in LAYERS else None


def _imported(relpath, path):
    """Yield (line, absolute module name) of every import of a cmdf_ros module."""
    package = ['cmdf_ros'] + relpath[:-3].split('/')[:-1]
    if relpath.endswith('__init__.py'):
        package = ['cmdf_ros'] + relpath.split('/')[:-1]
    with open(path, encoding='utf-8') as f:
        tree = ast.parse(f.read(), path)
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            if node.level:
                base = package[:len(package) - node.level + 1]
                name = '.'.join(base + ([node.module] if node.module else []))
            else:
                name = node.module or ''
            names = [name] if node.module else [f'{name}.{a.name}' for a in node.names]
            for full in names:
                yield node.lineno, full
        elif isinstance(node, ast.Import):
            for a in node.names:
                yield node.lineno, a.name


def test_imports_run_one_way():
    """No module imports a layer above its own (core < codec < protocol < nodes < tools)."""
    upward = []
    for rel, path in _modules():
        mine = _layer(rel)
        if mine is None:
            continue
        for line, name in _imported(rel, path):
            parts = name.split('.')
            if parts[0] != 'cmdf_ros' or len(parts) < 2:
                continue
            theirs = _layer(parts[1] + ('' if parts[1] in LAYERS else '.py'))
            if theirs is not None and theirs > mine:
                upward.append(f'{rel}:{line} imports {name}')
    assert not upward, 'imports upward:\n' + '\n'.join(upward)


def test_the_layer_check_sees_an_upward_import(tmp_path):
    """The check itself: a relative import from core into nodes is found."""
    path = tmp_path / 'x.py'
    path.write_text('from ..nodes import common\nfrom . import cmdf\n')
    found = [name for _, name in _imported('core/x.py', str(path))]
    assert found == ['cmdf_ros.nodes', 'cmdf_ros.core.cmdf']
    assert _layer('nodes/common.py') > _layer('core/x.py')


@pytest.mark.parametrize('layer', ['core', 'protocol'])
def test_core_and_protocol_never_import_rclpy(layer):
    """Neither names rclpy anywhere, and importing all of them loads no rclpy."""
    for rel, path in _modules():
        if rel.startswith(layer + '/'):
            names = [name for _, name in _imported(rel, path)]
            assert not [n for n in names if n.split('.')[0] == 'rclpy'], rel
    mods = [('cmdf_ros.' + rel[:-3].replace('/', '.')).removesuffix('.__init__')
            for rel, _ in _modules() if rel.startswith(layer + '/')]
    code = ('import sys\n' + ''.join(f'import {m}\n' for m in mods)
            + "assert 'rclpy' not in sys.modules\n")
    subprocess.run([sys.executable, '-c', code], check=True, cwd=ROOT)


@pytest.mark.parametrize('node', ['plant', 'sensor', 'sensor_group', 'monitor', 'drivers',
                                  'recorder'])
def test_no_node_imports_scipy_to_start(node):
    """
    Start-up: scipy (0.3-0.5 CPU s) is imported only when a node needs it, not by its module.

    The monitor's truth-free checks import it once its ready flag is out (MonitorNode.on_start).
    """
    code = (f'import sys\nimport cmdf_ros.nodes.{node}\n'
            "print(sorted(m for m in sys.modules if m.split('.')[0] == 'scipy'))\n")
    out = subprocess.run([sys.executable, '-c', code], check=True, cwd=ROOT,
                         capture_output=True, text=True).stdout
    assert out.strip() == '[]'


def test_modules_stay_small():
    """Every module is at most MAX_LINES lines (with the two declared exceptions)."""
    long = []
    for rel, path in _modules():
        with open(path, encoding='utf-8') as f:
            count = sum(1 for _ in f)
        if count > LONGER_ALLOWED.get(rel, MAX_LINES):
            long.append(f'{rel}: {count} lines')
    assert not long, 'modules too long:\n' + '\n'.join(long)
