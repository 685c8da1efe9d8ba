"""
YAML text to data for scenario files: LibYAML's speed, PyYAML's error messages.

The loader is a SafeLoader that refuses a key given twice and reads ``1e-3`` as a number
(YAML 1.1 needs a dot in a float). It parses with LibYAML when PyYAML has it (the wheels do):
about 7 times faster, and every node of a network loads its scenario at its start. The
constructor and resolver, and so the values, are PyYAML's Python ones either way (every
shipped and broken scenario loads to the same data). LibYAML's syntax errors say less (no
offending character, no alias name), so on one the text is parsed again in Python for the
message.
"""

import re

import yaml


class YamlProblem(ValueError):
    """Text that is not valid YAML; the message says where and what."""


class _Checks:
    """What the scenario loaders add to a SafeLoader: no duplicate keys, ``1e-3`` a number."""

    def construct_mapping(self, node, deep=False):
        """Construct a mapping, refusing a key that appears twice."""
        if isinstance(node, yaml.MappingNode):
            seen = set()
            for key_node, _ in node.value:
                if key_node.tag == 'tag:yaml.org,2002:merge':
                    continue
                key = self.construct_object(key_node, deep=True)
                try:
                    duplicate = key in seen
                except TypeError:
                    # Unhashable keys get their own error from SafeLoader below.
                    continue
                if duplicate:
                    raise yaml.constructor.ConstructorError(
                        None, None, f'duplicate key {key!r}', key_node.start_mark)
                seen.add(key)
        return super().construct_mapping(node, deep=deep)


class _PyLoader(_Checks, yaml.SafeLoader):
    """The pure-Python loader: its syntax errors say more (the character, the alias)."""


class _Loader(_Checks, getattr(yaml, 'CSafeLoader', yaml.SafeLoader)):
    """LibYAML's parser when PyYAML has it; on a syntax error `load` asks _PyLoader why."""


# YAML 1.1 needs a dot in a float, so PyYAML reads 1e-3 as the string '1e-3'.
for _cls in (_Loader, _PyLoader):
    _cls.add_implicit_resolver(
        'tag:yaml.org,2002:float',
        re.compile(r'^[-+]?(?:[0-9][0-9_]*(?:\.[0-9_]*)?|\.[0-9_]+)[eE][-+]?[0-9]+$'),
        list('-+0123456789.'))


def load(text):
    """Return the data of YAML `text`; raise YamlProblem (line, column, problem) if invalid."""
    try:
        return yaml.load(text, Loader=_Loader)
    except yaml.YAMLError as err:
        raise YamlProblem(_yaml_problem(_py_error(text) or err)) from None


def _py_error(text):
    """Return the pure-Python loader's error for `text`, or None if it loads."""
    try:
        yaml.load(text, Loader=_PyLoader)
    except yaml.YAMLError as err:
        return err
    return None


def _yaml_problem(err):
    mark = getattr(err, 'problem_mark', None)
    problem = getattr(err, 'problem', None) or str(err)
    if mark is not None:
        return f'invalid YAML at line {mark.line + 1}, column {mark.column + 1}: {problem}'
    return f'invalid YAML: {problem}'
