#!/usr/bin/env python3
"""
A soak: a long rate-mode run with sensors killed from outside at random and restarted.

    python bench/bench_soak.py [--steps 20000] [--rate 50] [--kill-every 30] [--seed 1]
                               [--restart-after 1.0] [--scenario config/scenarios/cv2d.yaml]
                               [--sample-every 2.0] [--json]

One run of `cmdf-launch SCENARIO --mode rate --rate HZ --steps K --restart-after T --record F`
(the record in a temporary directory, removed at the end unless cmdf-launch failed or --keep
is given). While it runs, this script SIGKILLs a sensor process it finds by its command line
(`__node:=sensor_<i>`, a child of the launcher), as a `kill -9` from another terminal would:
a random live sensor, at random times (exponential gaps with mean --kill-every seconds), from
the first recorded step until --quiet-end seconds before the last; cmdf-launch takes each
death as a fault and starts the sensor again T s later. Every --sample-every seconds it reads
VmRSS (/proc/<pid>/status) and the CPU time of the launcher, the plant, the monitor and every
sensor process, and the machine's load average; a restarted sensor is a new process of the
same role. The record is read as it grows, line by line, keeping only each step's stamp and
every sensor's estimate stamp and rejoin.

Figures:

- steps recorded (and any step missing from the record), wall time, steps/s;
- faults: kills done, the deaths (and those this script did not cause) and restarts
  cmdf-launch reported (stderr, and the 'faults' of its JSON rows), rejoins seen in the
  record (exact: from a neighbour's estimate; fallback: from x0, P0), the time from each kill
  to the sensor's next estimate;
- the longest stall: the largest gap between consecutive record stamps (the monitor handing
  out steps; split into gaps within --kill-window s after a kill and the others), and per
  sensor the largest gap between its estimates of consecutive steps (a live sensor's stall;
  its outages, steps without an estimate after a kill, are counted apart);
- memory per role: RSS after warm-up (the first sample at --warmup of the steps), at the end
  (the last sample while steps were still coming), the peak, and the slope in MB per 1000
  steps after warm-up (least squares within each process, pooled over the role's processes;
  a restarted process's first --settle seconds left out), and the CPU time of each role.

Aims, printed next to the figures: no memory growth after warm-up, and no stall longer than
two round deadlines (the plant-mode auto deadline is at least AUTO_DEADLINE_FLOOR = 2 s, so
about 4 s; a kill should cost about one). Not a test: nothing is asserted, and the figures
depend on the machine (2 shared cores here). Everything runs with
ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST, a free domain id and ROS_LOG_DIR in the temporary
directory.
"""

import argparse
import json
import os
import random
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import time

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, REPO)
sys.path.insert(0, os.path.join(REPO, 'test'))

from cmdf_ros.core.scenario import load_scenario  # noqa: E402
from cmdf_ros.nodes.params import AUTO_DEADLINE_FLOOR  # noqa: E402
from cmdf_ros.tools import launch  # noqa: E402
import netutil  # noqa: E402

CV2D = os.path.join(REPO, 'config', 'scenarios', 'cv2d.yaml')
DIED = re.compile(r'fault: sensor (\d+) \(pid (\d+)\) died by ([^,]+), not by cmdf-launch')
RESTARTED = re.compile(r'fault: restarted sensor (\d+) \(pid (\d+)\)')
MB = 1024.0


# Processes ------------------------------------------------------------------------------------

def _cpu_s(pid):
    """Return the CPU seconds (user + system) a process has used, or None when it is gone."""
    fields = netutil.stat_fields(pid)
    if fields is None:
        return None
    return (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')


def _rss_kb(pid):
    """Return VmRSS of a process in kB, or None when it is gone."""
    return netutil.status_kb(pid, 'VmRSS:')


def _loadavg():
    """Return the 1-minute load average of the machine."""
    with open('/proc/loadavg') as f:
        return float(f.read().split()[0])


def run_processes(launcher):
    """Return {pid: role} of the launcher and its live children (zombies left out)."""
    out = {launcher: 'launcher'}
    for entry in os.listdir('/proc'):
        if not entry.isdigit():
            continue
        stat = netutil.parent_and_state(entry)
        # Its children, or forks of its preload server (netutil.node_name reads their title).
        if stat is None or stat[1] == 'Z' or not netutil.descends_from(entry, launcher):
            continue
        role = netutil.node_name(entry)
        if role is not None:
            out[int(entry)] = role
    return out


# The record -----------------------------------------------------------------------------------

class Follower:
    """Read the record as it grows; keep per step only its stamps and rejoins."""

    def __init__(self, path, N):
        """Follow `path` (it may not exist yet) of a network of N sensors."""
        self.path = path
        self.keys = [str(i) for i in range(1, N + 1)]
        self.ks = []            # k of each line
        self.stamps = []        # the monitor's stamp of each line
        self.est = {key: [] for key in self.keys}   # estimate stamp of each line, or None
        self.rejoins = []       # (k, sensor, source, s) of every estimate that rejoined
        self._pos = 0
        self._partial = b''

    def poll(self):
        """Take in the complete lines appended since the last call; return the line count."""
        try:
            with open(self.path, 'rb') as f:
                f.seek(self._pos)
                chunk = f.read()
        except OSError:
            return len(self.ks)
        self._pos += len(chunk)
        lines = (self._partial + chunk).split(b'\n')
        self._partial = lines.pop()
        for line in lines:
            if line.strip():
                self._take(json.loads(line))
        return len(self.ks)

    def _take(self, row):
        self.ks.append(row['k'])
        self.stamps.append(row.get('stamp'))
        estimates = row.get('estimates', {})
        for key in self.keys:
            e = estimates.get(key)
            self.est[key].append(None if e is None else e.get('stamp'))
        late = [(key, e) for key, got in row.get('late_estimates', {}).items() for e in got]
        for key, e in list(estimates.items()) + late:
            source, s = (list(e.get('rejoin') or [0, 0]) + [0, 0])[:2]
            if source or s:
                self.rejoins.append((e.get('k', row['k']), int(key), int(source), int(s)))


# Figures --------------------------------------------------------------------------------------

def _gaps(stamps):
    """Return [(gap, index of the later one)] between consecutive non-null stamps of lines."""
    out = []
    for j in range(1, len(stamps)):
        if stamps[j] is not None and stamps[j - 1] is not None:
            out.append((stamps[j] - stamps[j - 1], j))
    return out


def stall_figures(rec, kills, kill_window):
    """Return the stall figures of a followed record and the kills (wall times) done."""
    times = sorted(k['wall'] for k in kills)

    def after_kill(t):
        return any(0.0 <= t - tk <= kill_window for tk in times)

    gaps = _gaps(rec.stamps)
    near = [g for g in gaps if after_kill(rec.stamps[g[1]])]
    other = [g for g in gaps if not after_kill(rec.stamps[g[1]])]
    long_gaps = []
    for g, j in sorted(gaps, reverse=True):
        if g <= 1.0:
            break
        before = [k for k in kills if k['wall'] <= rec.stamps[j]]
        last = max(before, key=lambda k: k['wall']) if before else None
        long_gaps.append({'k': rec.ks[j], 'gap_s': g,
                          'after_kill_s': None if last is None else rec.stamps[j] - last['wall'],
                          'killed': None if last is None else last['sensor']})

    def worst(items):
        if not items:
            return {'gap_s': None, 'k': None}
        g, j = max(items)
        return {'gap_s': g, 'k': rec.ks[j]}

    sensors = {}
    for key, stamps in rec.est.items():
        own = _gaps(stamps)
        absent, run, longest = 0, 0, 0
        outages = 0
        for s in stamps:
            if s is None:
                absent += 1
                run += 1
                longest = max(longest, run)
            else:
                outages += 1 if run else 0
                run = 0
        outages += 1 if run else 0
        w = worst(own)
        sensors[key] = {'stall_s': w['gap_s'], 'stall_k': w['k'], 'absent_steps': absent,
                        'outages': outages, 'longest_outage_steps': longest}
    return {'record': worst(gaps), 'record_after_kill': worst(near),
            'record_elsewhere': worst(other),
            'record_gaps_over_1s': long_gaps,
            'sensors': sensors}


def recovery_times(rec, kills):
    """Return, per kill, seconds from it to the killed sensor's next estimate (None: never)."""
    out = []
    for kill in kills:
        stamps = rec.est[str(kill['sensor'])]
        later = [s for s in stamps if s is not None and s > kill['wall']]
        out.append(min(later) - kill['wall'] if later else None)
    return out


def _slope(groups):
    """Return the pooled within-group least-squares slope of [(x, y)] groups, or None."""
    num = den = 0.0
    for points in groups:
        if len(points) < 3:
            continue
        mx = sum(p[0] for p in points) / len(points)
        my = sum(p[1] for p in points) / len(points)
        num += sum((p[0] - mx) * (p[1] - my) for p in points)
        den += sum((p[0] - mx) ** 2 for p in points)
    return num / den if den > 0 else None


def memory_figures(samples, warm_step, final_step, settle):
    """
    Return per role: processes, RSS at warm-up and at the end, peak, slope (MB/1000 steps).

    `samples` are {role: [(monotonic time, step, pid, rss kB, cpu s)]}; the end is the last
    sample taken before step `final_step` was recorded (the run's teardown left out). 'cpu_s'
    is the CPU time of all the role's processes, 'cpu_share' that over the wall time sampled.
    """
    out = {}
    for role, rows in sorted(samples.items()):
        pids = list(dict.fromkeys(r[2] for r in rows))
        born = {}
        for r in rows:
            born.setdefault(r[2], r[0])
        # The first process of a role has its warm-up in warm_step; a restarted one also
        # needs a few seconds to import, discover and rejoin before its memory settles.
        settled = [r for r in rows if r[1] >= warm_step
                   and (r[2] == pids[0] or r[0] - born[r[2]] >= settle)]
        running = [r for r in rows if r[1] < final_step] or rows
        warm = next((r for r in settled if r[1] < final_step), None)
        end = running[-1]
        groups = [[(r[1] / 1000.0, r[3] / MB) for r in settled
                   if r[2] == pid and r[1] < final_step] for pid in pids]
        cpu = sum(max(r[4] for r in rows if r[2] == pid) for pid in pids)
        span = rows[-1][0] - rows[0][0]
        out[role] = {
            'processes': len(pids),
            'warm_mb': None if warm is None else warm[3] / MB,
            'warm_step': None if warm is None else warm[1],
            'end_mb': end[3] / MB, 'end_step': end[1],
            'same_process': warm is not None and warm[2] == end[2],
            'peak_mb': max(r[3] for r in rows) / MB,
            'slope_mb_per_1000_steps': _slope(groups),
            'cpu_s': cpu, 'cpu_share': cpu / span if span > 0 else None,
            'samples': len(rows)}
    return out


# The run --------------------------------------------------------------------------------------

def soak(a, tmp):
    """Run the soak; return the figures as a dict."""
    scenario = load_scenario(a.scenario)
    N = scenario.N
    record = os.path.join(tmp, 'record.jsonl')
    err_path = os.path.join(tmp, 'launch.stderr')
    out_path = os.path.join(tmp, 'launch.stdout')
    rng = random.Random(a.seed)
    timeout = a.timeout or (1.5 * a.steps / max(a.rate, 1.0) + 300.0)
    quiet_steps = int(a.quiet_end * a.rate)
    warm_step = max(1, int(a.warmup * a.steps))
    samples, kills, load = {}, [], []
    domain, lock = launch.pick_domain()
    try:
        argv = [sys.executable, '-m', 'cmdf_ros.tools.launch', a.scenario, '--mode', 'rate',
                '--rate', str(a.rate), '--steps', str(a.steps), '--seed', str(a.seed),
                '--restart-after', str(a.restart_after), '--record', record, '--json',
                '--domain-id', str(domain), '--timeout', str(timeout)]
        if a.keep:
            argv.append('--keep-logs')     # the children's stderr, in cmdf-launch's run folder
        env = netutil.ros_env(domain, os.path.join(tmp, 'log'))
        rec = Follower(record, N)
        began = time.monotonic()
        with open(out_path, 'w') as out, open(err_path, 'w') as err:
            proc = subprocess.Popen(argv, env=env, stdout=out, stderr=err, text=True)
        try:
            next_sample, next_kill = began, None
            while proc.poll() is None:
                time.sleep(0.1)
                done = rec.poll()
                now = time.monotonic()
                if now >= next_sample:
                    next_sample = now + a.sample_every
                    load.append(_loadavg())
                    for pid, role in run_processes(proc.pid).items():
                        rss, cpu = _rss_kb(pid), _cpu_s(pid)
                        if rss is not None and cpu is not None:
                            samples.setdefault(role, []).append((now, done, pid, rss, cpu))
                if done < 1 or a.kill_every <= 0:
                    continue
                if next_kill is None:
                    next_kill = now + rng.expovariate(1.0 / a.kill_every)
                if now < next_kill:
                    continue
                next_kill = now + rng.expovariate(1.0 / a.kill_every)
                if done >= a.steps - quiet_steps:
                    continue
                live = sorted((role, pid) for pid, role in run_processes(proc.pid).items()
                              if role.startswith('sensor_'))
                if not live:
                    continue
                role, pid = rng.choice(live)
                try:
                    os.kill(pid, signal.SIGKILL)
                except ProcessLookupError:
                    continue
                kills.append({'sensor': int(role.split('_')[1]), 'pid': pid,
                              'wall': time.time(), 'elapsed_s': now - began, 'step': done})
                if not a.json:
                    print(f'  +{now - began:6.1f} s step {done:6d}: SIGKILL {role} '
                          f'(pid {pid})', flush=True)
        finally:
            netutil.stop(proc)
        wall = time.monotonic() - began
        ended = time.time()
        rec.poll()
    finally:
        if lock is not None:
            lock.close()
    with open(err_path) as f:
        stderr = f.read()
    with open(out_path) as f:
        stdout = f.read()
    try:
        result = json.loads(stdout)
    except ValueError:
        result = {}
    died = [(int(m.group(1)), int(m.group(2)), m.group(3)) for m in DIED.finditer(stderr)]
    restarted = [(int(m.group(1)), int(m.group(2))) for m in RESTARTED.finditer(stderr)]
    json_faults = ', '.join(row.get('faults', '') for row in result.get('sensors', []))
    for kill, t in zip(kills, recovery_times(rec, kills)):
        kill['next_estimate_s'] = t
    recovery = [k['next_estimate_s'] for k in kills if k['next_estimate_s'] is not None]
    missing = sorted(set(range(1, a.steps + 1)) - set(rec.ks))
    if a.samples:
        with open(a.samples, 'w') as f:
            for role, rows in sorted(samples.items()):
                for t, step, pid, rss, cpu in rows:
                    f.write(json.dumps({'role': role, 't': t - began, 'step': step, 'pid': pid,
                                        'rss_kb': rss, 'cpu_s': cpu}) + '\n')
    # Memory at the end: before the last step was recorded (teardown left out), or the last
    # sample of a run whose record stopped short.
    final_step = a.steps if len(rec.ks) >= a.steps else a.steps + 1
    last_stamp = next((t for t in reversed(rec.stamps) if t is not None), None)
    return {
        'scenario': scenario.name, 'N': N, 'L': scenario.L, 'rate_hz': a.rate,
        'steps': a.steps, 'seed': a.seed, 'kill_every_s': a.kill_every,
        'restart_after_s': a.restart_after, 'launch_status': proc.returncode,
        'launch_stderr_tail': [] if proc.returncode == 0 else stderr.splitlines()[-15:],
        'recorded': len(rec.ks), 'missing_steps': missing[:20],
        'missing_count': len(missing), 'wall_s': wall,
        'steps_per_s': result.get('steps_per_s'),
        'kills': kills, 'kills_done': len(kills),
        'deaths_seen': len(died), 'restarts_seen': len(restarted),
        'deaths_not_killed': [{'sensor': i, 'pid': pid, 'how': how} for i, pid, how in died
                              if pid not in {k['pid'] for k in kills}],
        'json_died': json_faults.count('died'), 'json_restarted': json_faults.count('restarted'),
        'rejoins_exact': sum(1 for r in rec.rejoins if r[2] > 0),
        'rejoins_fallback': sum(1 for r in rec.rejoins if r[2] == 0),
        'recovery_s': {'count': len(recovery),
                       'median': sorted(recovery)[len(recovery) // 2] if recovery else None,
                       'max': max(recovery) if recovery else None},
        'stalls': stall_figures(rec, kills, a.kill_window),
        'record_stopped_s': None if last_stamp is None else ended - last_stamp,
        'memory': memory_figures(samples, warm_step, final_step, a.settle),
        'loadavg_1min': {'min': min(load, default=None), 'max': max(load, default=None),
                         'mean': sum(load) / len(load) if load else None},
        'warm_step': warm_step, 'aim_stall_s': 2 * AUTO_DEADLINE_FLOOR,
        'aim_kill_cost_s': AUTO_DEADLINE_FLOOR}


def _f(value, fmt='.2f'):
    return '-' if value is None else format(value, fmt)


def print_figures(r):
    """Print the figures of a soak as text and a table."""
    st = r['stalls']
    print(f"\nsoak: {r['scenario']} N={r['N']} L={r['L']}, {r['steps']} steps at "
          f"{r['rate_hz']:g} Hz, a kill every ~{r['kill_every_s']:g} s (seed {r['seed']}), "
          f"restart after {r['restart_after_s']:g} s; cmdf-launch exit {r['launch_status']}")
    for line in r['launch_stderr_tail']:
        print(f'    {line}')
    print(f"steps: {r['recorded']} of {r['steps']} recorded ({r['missing_count']} missing), "
          f"{r['wall_s']:.0f} s wall, {_f(r['steps_per_s'], '.1f')} steps/s; machine load "
          f"(1 min, {os.cpu_count()} cores) {_f(r['loadavg_1min']['min'], '.1f')}-"
          f"{_f(r['loadavg_1min']['max'], '.1f')}, mean {_f(r['loadavg_1min']['mean'], '.1f')}")
    others = ', '.join(f"sensor {d['sensor']} by {d['how']}" for d in r['deaths_not_killed'])
    print(f"faults: {r['kills_done']} kills done; cmdf-launch saw {r['deaths_seen']} deaths "
          f"({len(r['deaths_not_killed'])} not by a kill{': ' + others if others else ''}) "
          f"and {r['restarts_seen']} restarts (stderr), its JSON rows {r['json_died']} died, "
          f"{r['json_restarted']} restarted; rejoins in the record: {r['rejoins_exact']} exact, "
          f"{r['rejoins_fallback']} from x0, P0; kill to the sensor's next estimate "
          f"({r['recovery_s']['count']} of {r['kills_done']} came back): median "
          f"{_f(r['recovery_s']['median'])} s, max {_f(r['recovery_s']['max'])} s")
    rw, rk, ro = st['record'], st['record_after_kill'], st['record_elsewhere']
    print(f"longest stall (record stamps): {_f(rw['gap_s'])} s at k={rw['k']}; within "
          f"{r.get('kill_window_s', 10):g} s after a kill {_f(rk['gap_s'])} s, elsewhere "
          f"{_f(ro['gap_s'])} s; {len(st['record_gaps_over_1s'])} gaps over 1 s")
    if r['record_stopped_s'] is not None and r['recorded'] < r['steps']:
        print(f"    the record stopped at k={r['recorded']}, {r['record_stopped_s']:.1f} s before "
              'cmdf-launch ended')
    for g in st['record_gaps_over_1s'][:8]:
        since = ('no kill before' if g['killed'] is None else
                 f"{g['after_kill_s']:.2f} s after the kill of sensor {g['killed']}")
        print(f"    {g['gap_s']:.2f} s before k={g['k']} ({since})")
    print('\n| sensor | longest gap between estimates of consecutive steps (s) | at k '
          '| steps absent | outages | longest outage (steps) |')
    print('| --- | --- | --- | --- | --- | --- |')
    for key, s in st['sensors'].items():
        print(f"| {key} | {_f(s['stall_s'])} | {s['stall_k']} | {s['absent_steps']} | "
              f"{s['outages']} | {s['longest_outage_steps']} |")
    print(f"\n| process | processes | RSS at warm-up (MB, step) | RSS at end (MB, step) | "
          f"peak (MB) | slope after step {r['warm_step']} (MB/1000 steps) | CPU (s, share) |")
    print('| --- | --- | --- | --- | --- | --- | --- |')
    for role, m in r['memory'].items():
        print(f"| {role} | {m['processes']} | {_f(m['warm_mb'], '.1f')} ({m['warm_step']}) | "
              f"{m['end_mb']:.1f} ({m['end_step']}) | {m['peak_mb']:.1f} | "
              f"{_f(m['slope_mb_per_1000_steps'], '+.3f')} | {m['cpu_s']:.0f} "
              f"({_f(m['cpu_share'])}) |")
    worst_stall = max([s['stall_s'] or 0.0 for s in st['sensors'].values()]
                      + [rw['gap_s'] or 0.0])
    slopes = [m['slope_mb_per_1000_steps'] for role, m in r['memory'].items()
              if role != 'launcher' and m['slope_mb_per_1000_steps'] is not None]
    print(f"\naims: no stall longer than two round deadlines ({r['aim_stall_s']:g} s; a kill "
          f"about one, {r['aim_kill_cost_s']:g} s): longest {worst_stall:.2f} s, after a kill "
          f"{_f(rk['gap_s'])} s; no growth after warm-up (slope 0): largest slope "
          f"{_f(max(slopes) if slopes else None, '+.3f')} MB per 1000 steps")


def main():
    """Run the soak and print its figures (or JSON)."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    ap.add_argument('--steps', type=int, default=20000)
    ap.add_argument('--rate', type=float, default=50.0, help='steps per second (Hz)')
    ap.add_argument('--kill-every', type=float, default=30.0, metavar='S',
                    help='mean seconds between kills (exponential; 0 = no kills)')
    ap.add_argument('--restart-after', type=float, default=1.0, metavar='T')
    ap.add_argument('--seed', type=int, default=1, help='kills and the plant\'s noise')
    ap.add_argument('--scenario', default=CV2D)
    ap.add_argument('--sample-every', type=float, default=2.0, metavar='S',
                    help='seconds between RSS samples')
    ap.add_argument('--warmup', type=float, default=0.1,
                    help='fraction of the steps before memory counts (default 0.1)')
    ap.add_argument('--settle', type=float, default=10.0, metavar='S',
                    help='seconds of a restarted process left out of the slope')
    ap.add_argument('--quiet-end', type=float, default=20.0, metavar='S',
                    help='no kills in the last S seconds of steps')
    ap.add_argument('--kill-window', type=float, default=10.0, metavar='S',
                    help='a record gap this soon after a kill counts as its cost')
    ap.add_argument('--timeout', type=float, default=None,
                    help='seconds for cmdf-launch (default 1.5 x steps / rate + 300)')
    ap.add_argument('--keep', action='store_true',
                    help='keep the temporary directory (record, ROS logs; kept anyway when '
                         'cmdf-launch fails) and cmdf-launch\'s run folder (--keep-logs)')
    ap.add_argument('--samples', metavar='FILE', default=None,
                    help='also write every RSS and CPU sample as JSON Lines to FILE')
    ap.add_argument('--json', action='store_true')
    a = ap.parse_args()
    tmp = tempfile.mkdtemp(prefix='cmdf_bench_soak_')
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    os.environ['ROS_LOG_DIR'] = os.path.join(tmp, 'log')
    result = None
    try:
        result = soak(a, tmp)
    finally:
        if a.keep or result is None or result['launch_status'] != 0:
            print(f'kept {tmp}', file=sys.stderr)
        else:
            shutil.rmtree(tmp, ignore_errors=True)
    result['kill_window_s'] = a.kill_window
    if a.json:
        print(json.dumps(result))
    else:
        print_figures(result)
    return 0


if __name__ == '__main__':
    sys.exit(main())
