"""
cmdf-replay: feed the measurements of a recorded bag to running sensors, in the plant's place.

    cmdf-replay BAG [--domain-id D] [--namespace NS] [--steps K] [--no-monitor]
                [--auth-key-file F --run-id R] [--step-timeout T] [--ready-timeout T] [--json]

It stands in for the lockstep plant of the recorded run (cmdf-launch --bag): it waits for the
ready flag of every sensor (and of the monitor, unless --no-monitor) and for its own
endpoints to match, publishes each step's recorded ``s<i>/measurement`` (the recorded y,
the same doubles, in the measurement layout of the target network: tagged and signed with
its key and run id when --auth-key-file is given, as the sensors of an authenticated network
require; the recording's own tags belong to its run and would be rejected) and ``truth``
(the recorded bytes), and publishes step k + 1 only once every sensor's estimate of step k
came in. So the sensors get the same numbers in the same order as in the recording,
and with the same scenario and L their estimates are those of the bag bit for bit; at the end
it says whether x and Sigma^f of every estimate equal the recorded ones (and where the first
difference is). Start the sensors and the monitor first, on the same domain, with the bag's
scenario (the ``scenario`` text of its metadata) and ``-p steps:=`` the replayed steps, or
let ``cmdf-launch SCENARIO --replay BAG`` do all of it.

A bag of a time-triggered run (timing scenario) is replayed by tools.replay_timed: the
measurement each step used, on the drivers' topics at its stamp, with a /clock that steps the
sensors (started with ``use_sim_time`` and ``input_reliable``); --auth-key-file is not
needed there (driver messages carry no tag). Faults of the recording are not replayed: a
sensor killed in the recorded run runs through in the replay, so from that step on its
estimates (and its neighbours') differ. A step is replayed with the first recorded
measurement of each sensor.

Exit status: 0 every step replayed (identical or not: the summary says), 1 a sensor did not
report a step within --step-timeout or the start barrier timed out, 2 usage or an unusable
bag (one line naming the file), 130 interrupted.
"""

import json
import sys
import time

from .cli import CliError, EXIT_FAILED, EXIT_INTERRUPTED, EXIT_OK, EXIT_USAGE
from .cli import float_at_least, int_at_least, one_line, Parser

PROG = 'cmdf-replay'


def build_parser():
    """Return the argument parser of cmdf-replay."""
    p = Parser(prog=PROG, description='Replay the measurements of a cmdf_ros bag into running '
                                      'sensors, in the lockstep plant\'s place.')
    p.add_argument('bag', metavar='BAG', help='bag directory (cmdf-launch --bag) or .mcap file')
    p.add_argument('--domain-id', type=int_at_least(0), default=None, metavar='D',
                   help='ROS domain id (default: ROS_DOMAIN_ID)')
    p.add_argument('--namespace', metavar='NS', default=None,
                   help="namespace of the network (default: the recorded run's)")
    p.add_argument('--steps', type=int_at_least(1), default=None, metavar='K',
                   help='replay the first K recorded steps (default: all)')
    p.add_argument('--no-monitor', action='store_true',
                   help='do not wait for the monitor\'s ready flag (no monitor runs)')
    p.add_argument('--auth-key-file', metavar='F', default=None,
                   help='network key of the sensors (codec.auth): sign every measurement '
                        'for them (default: untagged, for sensors without a key)')
    p.add_argument('--run-id', metavar='R', default='',
                   help='run id of the sensors, which the tags cover (with --auth-key-file)')
    p.add_argument('--step-timeout', type=float_at_least(0.0), default=30.0, metavar='T',
                   help='seconds to wait for the estimates of a step (default 30; 0 = forever)')
    p.add_argument('--ready-timeout', type=float_at_least(0.0), default=60.0, metavar='T',
                   help='seconds to wait for the sensors to be ready (default 60; 0 = forever)')
    p.add_argument('--json', action='store_true', help='print the summary as JSON')
    return p


class Recording:
    """What a replay needs from a bag: scenario, namespace, per step the bytes to publish."""

    def __init__(self, path, steps=None):
        """Read the bag at `path` (BagError / CliError on anything unusable)."""
        from .. import codec
        from ..protocol.bag import BagError, open_bag
        from ..protocol.bagrecord import scenario_of, Tolerant

        with open_bag(path) as bag:
            self.scenario = scenario = scenario_of(bag)
            if scenario.timing is not None:
                raise BagError(path, 'a bag of a time-triggered run (timing scenario): only '
                               'plant runs can be replayed')
            ns = bag.meta.get('namespace', '/') or '/'
            self.namespace = ns
            prefix = ns.rstrip('/') + '/'
            topics = {f'{prefix}s{s.id}/measurement': ('y', s.id) for s in scenario.sensors}
            topics[prefix + 'truth'] = ('truth', 0)
            topics.update({f'{prefix}s{s.id}/estimate': ('est', s.id)
                           for s in scenario.sensors})
            missing = [t for t, (kind, _) in topics.items()
                       if kind != 'est' and t not in bag.topics]
            if missing:
                raise BagError(path, f'no {", ".join(missing[:3])}'
                               + (' ...' if len(missing) > 3 else '')
                               + ' in the bag: nothing to replay')
            ms = {s.id: s.m for s in scenario.sensors}
            meas = {i: Tolerant(lambda t, i=i, m=m: codec.MeasurementCodec(m, i, tagged=t))
                    for i, m in ms.items()}
            ests = {i: _estimates(scenario, m) for i, m in ms.items()}
            truth = codec.TruthCodec(scenario.n, list(ms.values()))
            self.steps = {}              # k -> {sensor id: y, 0: the truth's raw bytes}
            self.recorded = {}           # (k, sensor id) -> (x, sigma_f)
            for name, _, data in bag.messages([t for t in topics if t in bag.topics]):
                kind, i = topics[name]
                try:
                    if kind == 'y':
                        got = meas[i].decode(data)
                        k, data = got.step, got.y
                    elif kind == 'truth':
                        k = truth.decode(data).step
                    else:
                        est = ests[i].decode(data, i)
                        self.recorded.setdefault((est.step, i), (est.x, est.sigma_f))
                        continue
                except codec.CodecError as err:
                    raise BagError(path, f'{name} does not decode with its scenario: '
                                   f'{err}') from None
                self.steps.setdefault(k, {}).setdefault(i, data)
        if not self.steps:
            raise BagError(path, 'no measurements in the bag: nothing to replay')
        last = max(self.steps)
        short = [k for k in range(1, last + 1) if len(self.steps.get(k, ())) != scenario.N + 1]
        if short:
            raise BagError(path, f'step {short[0]} lacks the truth or a sensor\'s measurement '
                           f'(steps 1..{last} recorded): cannot replay')
        self.order = list(range(1, (min(steps, last) if steps else last) + 1))


def _estimates(scenario, m):
    """Return an estimate decoder of a sensor with m values, tagged or not (codec.auth)."""
    from .. import codec
    from ..protocol.bagrecord import Tolerant

    return Tolerant(lambda t: codec.EstimateCodec(scenario.n, scenario.N, m, tagged=t))


def _node_class():
    """Return the replay node class (built here: rclpy is imported only when it runs)."""
    from rclpy.node import Node
    from std_msgs.msg import Float64MultiArray

    from .. import codec
    from ..codec.auth import load_key, Signer
    from ..nodes import common
    from ..protocol.joins import StepCollector
    from ..protocol.startup import EndpointBarrier, ReadyFlags, start_wait

    class ReplayNode(Node):
        """The lockstep plant's stand-in: recorded measurements, paced by the estimates."""

        def __init__(self, rec, args):
            super().__init__('replay', namespace=args.namespace or rec.namespace,
                             start_parameter_services=False)
            self.rec, self.args, sc = rec, args, rec.scenario
            self.signer = None
            if args.auth_key_file:
                self.signer = Signer(load_key(args.auth_key_file), args.run_id)
            self.encoders = {s.id: codec.MeasurementCodec(s.m, s.id, tagged=bool(self.signer))
                             for s in sc.sensors}
            self.failure, self.finished, self.k, self.pos = None, False, 0, 0
            self.diff, self.compared = None, 0
            qos = common.RELIABLE_ALL
            ids = [s.id for s in sc.sensors]
            self.pubs = {i: self.create_publisher(
                Float64MultiArray, common.sensor_topic(i, 'measurement'), qos) for i in ids}
            self.pubs[0] = self.create_publisher(Float64MultiArray, common.TRUTH_TOPIC, qos)
            self.codecs = {i: _estimates(sc, sc.sensors[i - 1].m) for i in ids}
            self.ready = ReadyFlags(ids, monitor=not args.no_monitor)
            self.create_subscription(Float64MultiArray, common.READY_TOPIC, self._on_ready,
                                     common.LATCHED_READER)
            subs = [self.create_subscription(
                Float64MultiArray, common.sensor_topic(i, 'estimate'), self._on_estimate(i),
                qos, raw=True) for i in ids]
            self.barrier = EndpointBarrier()
            for i in ids:
                self.barrier.expect(common.sensor_topic(i, 'measurement'),
                                    self.pubs[i].get_subscription_count, 1)
                self.barrier.expect(common.sensor_topic(i, 'estimate'),
                                    subs[i - 1].get_publisher_count, 1)
            if not args.no_monitor:
                self.barrier.expect(common.TRUTH_TOPIC, self.pubs[0].get_subscription_count, 1)
            self.collector = StepCollector(ids)
            self.wait = start_wait(args.ready_timeout)
            self.began = self.last = None
            self.timer = self.create_timer(common.BARRIER_PERIOD, self._check_start)

        def _on_ready(self, msg):
            try:
                role, sender = codec.decode_ready(msg, self.rec.scenario.N)[:2]
            except codec.CodecError:
                return
            self.ready.add('sensor' if role == codec.ROLE_SENSOR else 'monitor', sender)

        def _check_start(self):
            now = time.monotonic()
            if self.ready.complete() and self.barrier.ready():
                self.destroy_timer(self.timer)
                self.began = now
                self.timer = self.create_timer(0.1, self._check_stall)
                self._publish_next()
            elif self.wait.overdue(now):
                self.failure = ('the sensors were not ready within '
                                f'{self.args.ready_timeout:g} s; missing: '
                                + ', '.join(self.ready.missing() + self.barrier.missing()))

        def _publish_next(self):
            if self.pos >= len(self.rec.order):
                self.finished = True
                return
            self.k = self.rec.order[self.pos]
            self.pos += 1
            got = self.rec.steps[self.k]
            # Measurements first, as the plant does: they start the sensors.
            for i in sorted(got, key=lambda j: (j == 0, j)):
                pub = self.pubs[i]
                raw = got[i] if i == 0 else self.encoders[i].encode_raw(self.k, got[i])
                if i and self.signer is not None:
                    raw = self.signer.sign(pub.topic_name, raw)
                pub.publish(raw)
            self.last = time.monotonic()

        def _on_estimate(self, i):
            def callback(raw):
                try:
                    est = self.codecs[i].decode(raw, i)
                except codec.CodecError:
                    return
                self._compare(est, i)
                if self.collector.add(est.step, i) and est.step == self.k:
                    self.collector.forget_through(self.k)
                    self._publish_next()
            return callback

        def _compare(self, est, i):
            old = self.rec.recorded.get((est.step, i))
            if old is None:
                return
            self.compared += 1
            same = (old[0].tobytes() == est.x.tobytes()
                    and old[1].tobytes() == est.sigma_f.tobytes())
            if not same and (self.diff is None or (est.step, i) < self.diff[:2]):
                self.diff = (est.step, i, float(abs(old[0] - est.x).max()))

        def _check_stall(self):
            timeout = self.args.step_timeout
            if timeout and not self.finished and time.monotonic() - self.last > timeout:
                missing = self.collector.missing(self.k)
                self.failure = (f'step {self.k}: no estimate from sensor(s) {missing} within '
                                f'{timeout:g} s')

    return ReplayNode


def _recording(path, steps):
    """Return the `Recording` of a plant run's bag, or the TimedRecording of a timing run's."""
    from .replay_timed import TimedRecording
    from ..protocol.bag import open_bag
    from ..protocol.bagrecord import scenario_of

    with open_bag(path) as bag:
        timing = scenario_of(bag).timing is not None
    return TimedRecording(path, steps) if timing else Recording(path, steps)


def replay(args, rec, out):
    """Run the replay of `rec`; return the exit status (the summary goes to `out`)."""
    import rclpy
    from rclpy.executors import ExternalShutdownException

    from ..nodes.common import flush, make_executor

    try:
        rclpy.init(args=None, domain_id=args.domain_id)
    except Exception as err:  # noqa: B902 - rcl errors have no public class
        raise CliError(one_line(err) or repr(err), EXIT_USAGE) from None
    node = None
    from ..codec.auth import AuthKeyError

    try:
        from .replay_timed import node_class, TimedRecording

        node = (node_class() if isinstance(rec, TimedRecording) else _node_class())(rec, args)
        executor = make_executor()
        executor.add_node(node)
        while not node.finished and node.failure is None:
            executor.spin_once(timeout_sec=0.1)
        if node.failure is not None:
            raise CliError(node.failure, EXIT_FAILED)
        flush(*node.pubs.values())
        seconds = time.monotonic() - node.began
        sc = rec.scenario
        summary = {'bag': str(args.bag), 'scenario': sc.name, 'N': sc.N,
                   'steps': len(rec.order), 'seconds': round(seconds, 3),
                   'compared': node.compared, 'identical': node.diff is None,
                   'first_difference': None if node.diff is None else
                   {'k': node.diff[0], 'sensor': node.diff[1], 'max_abs_dx': node.diff[2]}}
        if args.json:
            out.write(json.dumps(summary) + '\n')
        else:
            same = ('x and Sigma^f identical to the bag in all '
                    f'{node.compared} estimates' if node.diff is None else
                    f'estimates differ from the bag from step {node.diff[0]}, sensor '
                    f'{node.diff[1]} on (max |dx| {node.diff[2]:.3g})')
            out.write(f'{PROG}: replayed {len(rec.order)} steps of {sc.name} (N={sc.N}) in '
                      f'{seconds:.2f} s; {same}\n')
        return EXIT_OK
    except AuthKeyError as err:
        raise CliError(f'--auth-key-file: {one_line(err)}') from None
    except (KeyboardInterrupt, ExternalShutdownException):
        return EXIT_INTERRUPTED
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()


def main(argv=None):
    """Run cmdf-replay with `argv` (default sys.argv[1:]); return the exit status."""
    from ..protocol.bag import BagError

    parser = build_parser()
    argv = sys.argv[1:] if argv is None else list(argv)
    try:
        args = parser.parse_args(argv)
        if args.domain_id is not None and args.domain_id > 232:
            raise CliError(f'--domain-id: must be in 0..232, got {args.domain_id}')
        try:
            rec = _recording(args.bag, args.steps)
        except BagError as err:
            raise CliError(one_line(err)) from None
        return replay(args, rec, sys.stdout)
    except CliError as err:
        print(f'{PROG}: error: {err}', file=sys.stderr)
        return err.status


if __name__ == '__main__':
    sys.exit(main())
