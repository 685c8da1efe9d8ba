"""
The recorder node: every topic of the network into a rosbag2 bag (MCAP), as it arrives.

    python -m cmdf_ros.nodes.recorder --ros-args -p scenario:=case5.yaml -p bag:=run_bag

It subscribes with ``raw=True`` and writes the serialized bytes unchanged
(protocol.bag.BagWriter), each with the time it was received (the node's clock, so sim time
with ``use_sim_time``). Topics: every sensor's measurement (plant mode), consensus (L > 0),
estimate and, with timing and ``output``, odometry; each sensor's driver topic (timing);
``truth``, ``ready``, ``monitor/indices``, ``monitor/steady`` and ``/diagnostics``; with
``all_topics`` also any other topic that appears in the node's namespace later (with a QoS
compatible with its publishers, from the moment it is discovered). The bag's metadata holds
the scenario file's text, the seed, L, the steps and the package version.

To see step 1, the nodes that publish must wait for the recorder before they start:
cmdf-launch ``--bag`` gives the plant and the sensors ``extra_readers:=1`` and the monitor
``indices_subscribers:=1``; the latched topics need nothing. Started by hand next to a
running network, it records from the moment its readers match.

It ends by itself once the monitor's indices of every sensor came for ``steps`` steps (so
it must have seen the run from its first step), or when every publisher it records has left
the graph, and nothing came for ``quiet`` seconds since; Ctrl-C ends it too. Either way
the bag is closed properly (MCAP summary, metadata.yaml); only a SIGKILL leaves it unreadable.
"""

from dataclasses import dataclass
from importlib import metadata as importlib_metadata
import os
import re
import time

from rclpy.qos import DurabilityPolicy
from rclpy.qos import HistoryPolicy
from rclpy.qos import qos_profile_sensor_data
from rclpy.qos import QoSProfile
from rclpy.qos import ReliabilityPolicy

from . import common
from .common import param
from .. import codec
from ..codec.inputs import message_class
from ..codec.msgdefs import MsgDefError
from ..core.errors import ScenarioError
from ..protocol.bag import BagError
from ..protocol.bag import BagWriter

FLOAT64_ARRAY = 'std_msgs/msg/Float64MultiArray'
IGNORED = ('/rosout', '/parameter_events')
"""Topics of every ROS node, never recorded."""


def _bag_path(value):
    return None if value else 'required: give the bag directory to write, e.g. -p bag:=run_bag'


@dataclass(frozen=True)
class RecorderParams(common.NodeParams):
    """The recorder's parameters, read once at start."""

    bag: str = param('', 'Bag directory to create (rosbag2, MCAP storage); must not exist.',
                     _bag_path)
    seed: int = param(-1, 'Seed of the run, for the bag\'s metadata; -1 = the scenario value.',
                      common.at_least(-1))
    consensus_rounds: int = param(-1, 'Consensus rounds L of the run, for the metadata; -1 = '
                                  'the scenario value.', common.at_least(-1))
    all_topics: bool = param(True, 'Also record topics of the namespace that are not the '
                             'network\'s known ones, from when they are discovered.')
    quiet: float = param(0.5, 'Seconds without a message after the last step\'s indices (or '
                         'after every publisher left) before the bag is closed.',
                         common.at_least(0.0))


def qos_dict(profile):
    """Return an rclpy QoSProfile as the plain dict rosbag2 stores as offered QoS."""
    def span(duration):
        ns = int(duration.nanoseconds)
        return {'sec': ns // 10**9, 'nsec': ns % 10**9}

    return {'history': int(profile.history.value), 'depth': int(profile.depth),
            'reliability': int(profile.reliability.value),
            'durability': int(profile.durability.value), 'deadline': span(profile.deadline),
            'lifespan': span(profile.lifespan), 'liveliness': int(profile.liveliness.value),
            'liveliness_lease_duration': span(profile.liveliness_lease_duration),
            'avoid_ros_namespace_conventions': bool(profile.avoid_ros_namespace_conventions)}


def package_version():
    """Return the version of the running cmdf_ros: its checkout's package.xml, else installed."""
    here = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    try:
        with open(os.path.join(here, 'package.xml'), encoding='utf-8') as f:
            found = re.search(r'<version>\s*([^<\s]+)\s*</version>', f.read())
        if found:
            return found.group(1)
    except OSError:
        pass
    try:
        return importlib_metadata.version('cmdf_ros')
    except importlib_metadata.PackageNotFoundError:
        return 'unknown'


class RecorderNode(common.CmdfNode):
    """Record the network's topics into a bag."""

    def __init__(self):
        """Declare parameters, load the scenario, create the bag and every subscription."""
        super().__init__('recorder', RecorderParams)
        cfg, scenario = self.cfg, self.scenario
        self.L = common.resolve_L(cfg.consensus_rounds, scenario)
        with open(scenario.source, encoding='utf-8') as f:
            text = f.read()
        meta = {'scenario': text, 'scenario_path': os.path.abspath(scenario.source),
                'name': scenario.name, 'seed': scenario.seed if cfg.seed < 0 else cfg.seed,
                'L': self.L, 'steps': common.resolve_steps(cfg.steps, scenario),
                'N': scenario.N, 'n': scenario.n, 'version': package_version(),
                'namespace': self.get_namespace(),
                'timing': 'true' if scenario.timing is not None else 'false'}
        try:
            self.bag = BagWriter(cfg.bag, meta)
        except BagError as err:
            raise common.ParamError('bag', str(err)) from None
        self.subs = {}
        self._last = time.monotonic()
        self._seen = False
        self.steps = common.resolve_steps(cfg.steps, scenario)
        self._indices_codec = codec.IndicesCodec(scenario.n, scenario.N)
        self._indices_seen = {}
        self._complete = 0
        for topic, type_name, qos, offered in self._known_topics():
            self._subscribe(topic, type_name, qos, [qos_dict(offered)])
        if cfg.all_topics:
            self.create_timer(0.5, self._discover)
        self.create_timer(0.1, self._check_done)
        self.get_logger().info(f'recording {len(self.subs)} topics of {scenario.name} into '
                               f'{cfg.bag}')

    def _known_topics(self):
        """Yield (topic, type, subscription QoS, offered QoS) of the network's topics."""
        scenario, timing = self.scenario, self.scenario.timing is not None
        reliable, latched = common.RELIABLE_ALL, common.LATCHED
        for s in scenario.sensors:
            if not timing:
                yield common.sensor_topic(s.id, 'measurement'), FLOAT64_ARRAY, reliable, reliable
            if self.L > 0:
                yield common.sensor_topic(s.id, 'consensus'), FLOAT64_ARRAY, reliable, reliable
            yield common.sensor_topic(s.id, 'estimate'), FLOAT64_ARRAY, reliable, reliable
            if timing and scenario.output is not None:
                yield common.sensor_topic(s.id, 'odometry'), 'nav_msgs/msg/Odometry', \
                    reliable, reliable
            if timing and s.input is not None:
                # Drivers publish as they like: a best effort reader matches them all.
                yield s.input.topic, s.input.type, qos_profile_sensor_data, reliable
        yield common.TRUTH_TOPIC, FLOAT64_ARRAY, reliable, reliable
        yield common.READY_TOPIC, FLOAT64_ARRAY, common.LATCHED_READER, latched
        yield common.INDICES_TOPIC, FLOAT64_ARRAY, reliable, reliable
        yield common.STEADY_TOPIC, FLOAT64_ARRAY, common.LATCHED_READER, latched
        yield common.DIAGNOSTICS_TOPIC, 'diagnostic_msgs/msg/DiagnosticArray', \
            common.DIAGNOSTICS_QOS, common.DIAGNOSTICS_QOS

    def _subscribe(self, topic, type_name, qos, offered):
        name = self.resolve_topic_name(topic)
        if name in self.subs:
            return
        try:
            cls = message_class(type_name, field=name)
            self.bag.add_topic(name, type_name, offered)
        except (ScenarioError, MsgDefError) as err:
            self.get_logger().warning(f'not recording {name}: {err}')
            return
        self.subs[name] = self.create_subscription(cls, name, self._callback(name), qos,
                                                   raw=True)

    def _callback(self, name):
        write, clock = self.bag.write, self.get_clock()
        watch = name == self.resolve_topic_name(common.INDICES_TOPIC)

        def callback(raw):
            write(name, raw, clock.now().nanoseconds)
            self._last = time.monotonic()
            if watch:
                self._on_indices(raw)
        return callback

    def _on_indices(self, raw):
        """Count the steps whose indices came for every sensor (the monitor's last output)."""
        try:
            got = self._indices_codec.decode(raw)
        except codec.CodecError:
            return
        senders = self._indices_seen.setdefault(got.step, set())
        senders.add(got.sender)
        if len(senders) == self.scenario.N:
            self._complete += 1

    def _discover(self):
        """Subscribe to topics of the namespace that appeared since the start."""
        ns = self.get_namespace().rstrip('/') + '/'
        for name, types in self.get_topic_names_and_types():
            if name in self.subs or name in IGNORED or len(types) != 1:
                continue
            if not (name.startswith(ns) or name == common.DIAGNOSTICS_TOPIC):
                continue
            infos = self.get_publishers_info_by_topic(name)
            if not infos:
                continue
            self._subscribe(name, types[0], _compatible(infos),
                            [qos_dict(i.qos_profile) for i in infos])

    def _check_done(self):
        anyone = any(sub.get_publisher_count() for sub in self.subs.values())
        self._seen = self._seen or anyone
        # A node that exits may stay in the graph for the DDS lease (20 s): the monitor's
        # indices of the last step tell sooner that the run is over.
        finished = self.steps and self._complete >= self.steps
        quiet = time.monotonic() - self._last >= self.cfg.quiet
        if (finished or (self._seen and not anyone)) and quiet and not self.done.done():
            self.get_logger().info(f'done: {self.bag.count} messages in {self.cfg.bag}')
            self._close()
            self.stop(0)

    def _close(self):
        if self.bag is not None:
            try:
                self.bag.close()
            except OSError as err:
                self.get_logger().error(f'{self.cfg.bag}: cannot finish the bag: {err}')
                self.exit_code = 1
            self.bag = None

    def destroy_node(self):
        """Close the bag (also after Ctrl-C) and destroy the node."""
        self._close()
        return super().destroy_node()


def _compatible(infos):
    """Return a reader QoS that matches every publisher of `infos` (and gets latched data)."""
    profiles = [i.qos_profile for i in infos]
    reliable = all(p.reliability == ReliabilityPolicy.RELIABLE for p in profiles)
    latched = all(p.durability == DurabilityPolicy.TRANSIENT_LOCAL for p in profiles)
    return QoSProfile(history=HistoryPolicy.KEEP_ALL, depth=1,
                      reliability=(ReliabilityPolicy.RELIABLE if reliable
                                   else ReliabilityPolicy.BEST_EFFORT),
                      durability=(DurabilityPolicy.TRANSIENT_LOCAL if latched
                                  else DurabilityPolicy.VOLATILE))


def main(args=None):
    """Run the recorder (ros2 run cmdf_ros recorder --ros-args -p scenario:=... -p bag:=...)."""
    return common.run(RecorderNode, 'recorder', args)


if __name__ == '__main__':
    raise SystemExit(main())
