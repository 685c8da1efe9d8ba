"""
Suite-wide fixtures: shared memory left by killed DDS processes is cleaned after each module.

Many network tests SIGKILL nodes; each death leaves Fast DDS shared-memory ports and
segments in /dev/shm. Thousands of them were seen on this machine, and with them two
processes of a later test that did not discover each other for a minute. After every test
module the files whose owner is gone are removed (cmdf_ros.tools.launch.shm.clean_shm,
the `fastdds shm clean` tool of the Fast DDS wheels); files in use are left alone.
"""

import os

from cmdf_ros.tools.launch.shm import clean_shm
import pytest


@pytest.fixture(autouse=True, scope='module')
def _clean_dead_shared_memory():
    yield
    clean_shm(dict(os.environ))
