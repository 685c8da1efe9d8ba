"""core.yamltext: LibYAML's parse gives PyYAML's pure-Python data, and its error messages."""

import glob
import os

from cmdf_ros.core import yamltext
import netutil
import pytest
import yaml

SHIPPED = sorted(glob.glob(os.path.join(netutil.SCENARIOS, '*.yaml')))


def _python(text):
    return yaml.load(text, Loader=yamltext._PyLoader)


def test_the_fast_loader_is_libyaml_here():
    # The wheels ship PyYAML with LibYAML; without it `load` is the Python parser alone.
    assert yaml.__with_libyaml__ and issubclass(yamltext._Loader, yaml.CSafeLoader)


@pytest.mark.parametrize('path', SHIPPED, ids=os.path.basename)
def test_every_shipped_scenario_loads_to_the_pure_python_data(path):
    with open(path) as f:
        text = f.read()
    assert repr(yamltext.load(text)) == repr(_python(text))


@pytest.mark.parametrize('text, expected', [
    ('x: 1e-3\ny: [1E5, -2.5e-2]', {'x': 1e-3, 'y': [1e5, -2.5e-2]}),
    ('x: &a 1\ny: *a\n<<: {z: 2}', {'x': 1, 'y': 1, 'z': 2}),
    ('x: yes\ny: 0x1f\nz: .inf', {'x': True, 'y': 31, 'z': float('inf')}),
])
def test_values_are_those_of_a_yaml_1_1_safe_loader_with_exponent_floats(text, expected):
    assert yamltext.load(text) == expected == _python(text)


@pytest.mark.parametrize('text, message', [
    ('\tx: 1', "line 1, column 1: found character '\\t' that cannot start any token"),
    ('x: *nope', "line 1, column 4: found undefined alias 'nope'"),
    ('a: [1, 2', "line 1, column 9: expected ',' or ']', but got '<stream end>'"),
    ('a: 1\na: 2', "line 2, column 1: duplicate key 'a'"),
])
def test_a_syntax_error_gets_the_python_parsers_message(text, message):
    with pytest.raises(yamltext.YamlProblem) as err:
        yamltext.load(text)
    assert str(err.value) == f'invalid YAML at {message}'


def test_python_objects_are_refused():
    with pytest.raises(yamltext.YamlProblem, match='could not determine a constructor'):
        yamltext.load('x: !!python/object/apply:os.system [echo]')
