"""
Find a scenario by name among the installed ones, as ``ros2 run`` users expect.

``-p scenario:=cv2d.yaml`` (or ``cv2d``) names a shipped scenario: a bare name that is not a
file here is looked up in ``<prefix>/share/cmdf_ros/config/scenarios`` of every prefix on
AMENT_PREFIX_PATH (a colcon install), of this Python's prefix (a pip install), and in the
source tree this module comes from (a checkout). A path with a folder in it is never looked up.
"""

import os
import sys

PACKAGE = 'cmdf_ros'


def scenario_dirs():
    """Return the folders of installed scenarios, in the order they are searched."""
    prefixes = [p for p in os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep) if p]
    prefixes.append(sys.prefix)
    dirs = [os.path.join(p, 'share', PACKAGE, 'config', 'scenarios') for p in prefixes]
    here = os.path.dirname(os.path.abspath(__file__))
    dirs.append(os.path.join(here, '..', '..', 'config', 'scenarios'))
    out = []
    for d in dirs:
        d = os.path.normpath(d)
        if d not in out and os.path.isdir(d):
            out.append(d)
    return out


def find_scenario(name):
    """Return the file `name` means: itself if it exists or has a folder, else a shipped one."""
    name = str(name)
    if os.path.exists(name) or os.path.dirname(name):
        return name
    for folder in scenario_dirs():
        for candidate in (name, name + '.yaml'):
            path = os.path.join(folder, candidate)
            if os.path.isfile(path):
                return path
    return name
