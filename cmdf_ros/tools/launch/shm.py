"""
What Fast DDS processes that died left in shared memory, removed (`clean_shm`).

Every run leaves SHM ports and segments of its nodes in /dev/shm (measured: 15 ports and 7
segments after a cv2d run, more with killed processes); this machine had 13 000 such files
(2.5 GB) after some hundred test runs, and new participants were seen not to discover some
of the others for a minute (Fast DDS #5053, #2790 and their kin). The Fast DDS wheels' own
tool (`fastdds shm clean`) removes what it can tell is dead from the files' locks; the ports
it does not see go here (`remove_dead_ports`).
"""

import os
import shutil
import subprocess
import sys
import time

SHM_DIR = '/dev/shm'
PORT_PREFIX = 'fastrtps_port'
MIN_AGE = 10.0
"""Seconds since a file last changed before it may count as dead: it may be on its way."""


def clean_shm(env):
    """Remove the shared-memory files of Fast DDS processes that are gone; never fails."""
    remove_dead_ports()
    script = os.path.join(sys.prefix, 'tools', 'fastdds', 'fastdds.py')
    if os.path.isfile(script):
        argv = [sys.executable, script]
    else:
        tool = shutil.which('fastdds', path=env.get('PATH'))
        if tool is None:
            return
        argv = [tool]
    try:
        subprocess.run(argv + ['shm', 'clean'], env=env, stdout=subprocess.DEVNULL,
                       stderr=subprocess.DEVNULL, timeout=30)
    except (OSError, subprocess.SubprocessError):
        pass


def _mapped():
    """Return the paths under SHM_DIR that some live process maps (a port in use is)."""
    out = set()
    prefix = SHM_DIR.rstrip('/') + '/'
    for pid in os.listdir('/proc'):
        if not pid.isdigit():
            continue
        try:
            with open(f'/proc/{pid}/maps', encoding='utf-8', errors='replace') as f:
                for line in f:
                    at = line.find(prefix)
                    if at >= 0:
                        out.add(line[at:].rstrip('\n').removesuffix(' (deleted)'))
        except OSError:
            pass
    return out


def remove_dead_ports(min_age=MIN_AGE):
    """
    Remove Fast DDS port files and port mutexes that no process holds or maps.

    The tool judges a port by its lock files (``_el``, ``_sl``); a process killed while it
    created or opened its port can leave a port without them, or the port's named mutex
    (``sem.fastrtps_port<N>_mutex``) locked. Every later participant given that port (the
    same domain and participant index) then opens the broken port, or waits on the mutex,
    for ever. Seen here: a sensor of domain 97 never discovered the monitor in 60 s, twice,
    until an empty fastrtps_port31675 was removed; a sensor of domain 93 never wrote a line
    in 60 s, twice in an afternoon, with fastrtps_port30665 of the day before (no lock files)
    and its mutex locked. Removed: a port file with neither lock file, and a port mutex, each
    older than `min_age` s and mapped by no live process (with the port's mutex and its port).
    """
    try:
        names = os.listdir(SHM_DIR)
    except OSError:
        return
    present = set(names)
    mapped = None
    now = time.time()
    doomed = []
    for name in names:
        if name.startswith(PORT_PREFIX) and not name.endswith(('_el', '_sl')):
            port = name
            if f'{port}_el' in present or f'{port}_sl' in present:
                continue
        elif name.startswith('sem.' + PORT_PREFIX) and name.endswith('_mutex'):
            port = name[len('sem.'):-len('_mutex')]
        else:
            continue
        try:
            if now - os.stat(os.path.join(SHM_DIR, name)).st_mtime <= min_age:
                continue
        except OSError:
            continue
        mapped = _mapped() if mapped is None else mapped
        group = [n for n in (port, f'sem.{port}_mutex') if n in present]
        if not any(os.path.join(SHM_DIR, n) in mapped for n in group):
            doomed += group
    for name in set(doomed):
        try:
            os.remove(os.path.join(SHM_DIR, name))
        except OSError:
            pass
