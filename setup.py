"""Build script of the cmdf_ros ament_python package."""

from glob import glob
import os
import shlex
import stat
import sys

from setuptools import find_packages
from setuptools import setup

package_name = 'cmdf_ros'

# Every console script (name -> module with a main()). These, and only these, go on PATH
# (<prefix>/bin); every one is also in <prefix>/lib/cmdf_ros, where `ros2 run` looks.
EXECUTABLES = {
    'cmdf-plant': 'cmdf_ros.nodes.plant',
    'cmdf-sensor': 'cmdf_ros.nodes.sensor',
    'cmdf-sensor-group': 'cmdf_ros.nodes.sensor_group',
    'cmdf-monitor': 'cmdf_ros.nodes.monitor',
    'cmdf-drivers': 'cmdf_ros.nodes.drivers',
    'cmdf-recorder': 'cmdf_ros.nodes.recorder',
    'cmdf-analyze': 'cmdf_ros.tools.analyze',
    'cmdf-launch': 'cmdf_ros.tools.launch',
    'cmdf-echo': 'cmdf_ros.tools.echo',
    'cmdf-replay': 'cmdf_ros.tools.replay',
}

# The short names of the nodes for `ros2 run cmdf_ros <name>`: in <prefix>/lib/cmdf_ros only,
# never on PATH (generic names such as `monitor` would shadow other programs).
ROS2_RUN_NAMES = {
    'plant': 'cmdf-plant',
    'sensor': 'cmdf-sensor',
    'sensor_group': 'cmdf-sensor-group',
    'monitor': 'cmdf-monitor',
    'drivers': 'cmdf-drivers',
    'recorder': 'cmdf-recorder',
}

_WRAPPER = '''#!/bin/sh
# `ros2 run {pkg} {name}` runs <prefix>/lib/{pkg}/{name}. Installed as a data file, the same way
# by pip and by colcon. The interpreter: that of its own prefix (a virtual environment), else
# the one that built the package, else python3 on PATH.
here=$(dirname "$0")
py="$here/../../bin/python3"
[ -x "$py" ] || py={build_python}
[ -x "$py" ] || py=python3
exec "$py" -m {module} "$@"
'''


def _ros2_run_wrappers():
    """
    Write the lib/cmdf_ros launchers into build/ and return their paths.

    Every executable of lib/cmdf_ros is one of these data files; the console scripts go to
    bin/ (no setup.cfg install_scripts), so no two installed files ever share a name.
    """
    out_dir = os.path.join('build', 'ros2_run')
    os.makedirs(out_dir, exist_ok=True)
    modules = dict(EXECUTABLES)
    modules.update({short: EXECUTABLES[long] for short, long in ROS2_RUN_NAMES.items()})
    paths = []
    for name, module in sorted(modules.items()):
        path = os.path.join(out_dir, name)
        with open(path, 'w') as f:
            f.write(_WRAPPER.format(pkg=package_name, name=name, module=module,
                                    build_python=shlex.quote(sys.executable)))
        os.chmod(path, os.stat(path).st_mode | stat.S_IXUSR | stat.S_IXGRP | stat.S_IXOTH)
        paths.append(path)
    return paths


setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/config/scenarios', sorted(glob('config/scenarios/*.yaml'))),
        ('share/' + package_name + '/config/params', sorted(glob('config/params/*.yaml'))),
        ('share/' + package_name + '/config/dds', sorted(glob('config/dds/*.xml'))),
        ('lib/' + package_name, _ros2_run_wrappers()),
    ],
    install_requires=['setuptools', 'numpy', 'scipy', 'PyYAML', 'mcap', 'orjson',
                      'setproctitle'],
    zip_safe=True,
    maintainer='cmdf_ros maintainers',
    maintainer_email='cmdf-ros@example.invalid',
    description='Consensus-on-measurement distributed filtering over ROS 2, with the '
                'performance indices under mismatched noise covariances.',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [f'{name} = {module}:main' for name, module in EXECUTABLES.items()],
    },
)
