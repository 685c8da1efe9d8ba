"""Build script of the cmdf_ros ament_python package."""

from glob import glob
import os
import stat

from setuptools import find_packages
from setuptools import setup

package_name = 'cmdf_ros'

# Every executable: the name `ros2 run cmdf_ros <name>` and the PATH both know, and its module.
EXECUTABLES = {
    'plant': 'cmdf_ros.nodes.plant',
    'sensor': 'cmdf_ros.nodes.sensor',
    'sensor_group': 'cmdf_ros.nodes.sensor_group',
    'monitor': 'cmdf_ros.nodes.monitor',
    'drivers': 'cmdf_ros.nodes.drivers',
    'cmdf-analyze': 'cmdf_ros.tools.analyze',
    'cmdf-launch': 'cmdf_ros.tools.launch',
    'cmdf-echo': 'cmdf_ros.tools.echo',
}

_WRAPPER = '''#!/bin/sh
# `ros2 run {pkg} {name}` looks for <prefix>/lib/{pkg}/{name}. A pip install puts the console
# scripts in <prefix>/bin only, so this file is installed beside them as a data file. It prefers
# the interpreter of its own prefix (a virtual environment), else python3 on PATH.
here=$(dirname "$0")
py="$here/../../bin/python3"
[ -x "$py" ] || py=python3
exec "$py" -m {module} "$@"
'''


def _ros2_run_wrappers():
    """Write the lib/cmdf_ros launchers into build/ and return their paths."""
    out_dir = os.path.join('build', 'ros2_run')
    os.makedirs(out_dir, exist_ok=True)
    paths = []
    for name, module in sorted(EXECUTABLES.items()):
        path = os.path.join(out_dir, name)
        with open(path, 'w') as f:
            f.write(_WRAPPER.format(pkg=package_name, name=name, module=module))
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
    install_requires=['setuptools', 'numpy', 'scipy', 'PyYAML'],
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
