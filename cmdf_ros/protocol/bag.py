"""
The rosbag2 bag of a network run (MCAP storage): its one writer and its one reader.

A bag is a directory, as rosbag2 makes it: ``<dir>/<name>_0.mcap`` (MCAP, profile ``ros2``,
one schema per message type in the ``ros2msg`` encoding with its dependencies, messages in
``cdr``, written through the ``mcap`` package) and ``<dir>/metadata.yaml`` (rosbag2's storage
metadata, version 8, as Jazzy writes it: topics with types, offered QoS, type hashes and
counts), so rosbags' AnyReader and the MCAP tools read it, and so should rosbag2 (not
installable here, so ``ros2 bag`` itself was not tried).
Messages are stored as the serialized bytes that arrived, with the receive time (ns) as log
and publish time. The run's own metadata (`META`: the scenario file's text, seed, L, steps,
package version, namespace) is an MCAP metadata record named ``cmdf_ros`` and the
``custom_data`` of metadata.yaml.

The MCAP file is complete only once `BagWriter.close` ran (its summary and metadata.yaml are
written last): a recorder killed by SIGKILL leaves a bag that neither this reader nor
rosbags opens. `open_bag` also takes the .mcap file alone. Every problem of reading is a
`BagError` '<path>: <problem>'. No rclpy here.
"""

import os
import struct

import yaml

from ..codec import msgdefs

META = 'cmdf_ros'
"""Name of the MCAP metadata record with the run's metadata."""

METADATA_FILE = 'metadata.yaml'
ROSBAG2_VERSION = 8


class BagError(ValueError):
    """A bag that cannot be written or read; the message is '<path>: <problem>'."""

    def __init__(self, path, problem):
        """Join the path and the problem."""
        super().__init__(f'{path}: {problem}')
        self.path = path


def storage_file(bag_dir):
    """Return the MCAP file rosbag2 names inside a bag directory: <dir>/<name>_0.mcap."""
    name = os.path.basename(os.path.normpath(bag_dir))
    return os.path.join(bag_dir, f'{name}_0.mcap')


def check_new_bag(path):
    """Return a problem with writing a new bag at `path` (a directory to create), or None."""
    folder = os.path.dirname(os.path.abspath(path))
    if not os.path.isdir(folder):
        return f'no such directory: {folder}'
    if os.path.lexists(path):
        return f'{path} already exists (a bag is a new directory; remove it or give another)'
    return None


def qos_text(profiles):
    """Return offered QoS profiles (dicts of rmw enum values) as metadata v8 writes them."""
    return yaml.safe_dump(list(profiles), default_flow_style=False).strip() if profiles else ''


class BagWriter:
    """
    Write a bag: `add_topic` once per topic, `write` per message, `close` at the end.

    `meta` is a dict of strings (the run's metadata, `META`). The directory is created here
    and must not exist yet.
    """

    def __init__(self, path, meta, chunk_size=256 * 1024):
        """Create the bag directory and start the MCAP file (BagError when it cannot)."""
        from mcap.well_known import Profile
        from mcap.writer import Writer

        problem = check_new_bag(path)
        if problem:
            raise BagError(path, problem)
        self.path = path
        self.meta = {str(k): str(v) for k, v in meta.items()}
        self.file = storage_file(path)
        try:
            os.makedirs(path)
            self._stream = open(self.file, 'wb')
        except OSError as err:
            raise BagError(path, f'cannot write ({err.strerror or err})') from None
        self._mcap = Writer(self._stream, chunk_size=chunk_size)
        self._mcap.start(profile=Profile.ROS2, library='cmdf_ros (mcap-python)')
        self._schemas = {}
        self.topics = {}        # name -> [channel id, type, qos text, count]
        self.count = 0
        self.first = None
        self.last = None

    def add_topic(self, name, type_name, qos=()):
        """Register topic `name` of `type_name` (e.g. std_msgs/msg/Float64MultiArray)."""
        if name in self.topics:
            return self.topics[name][0]
        schema = self._schemas.get(type_name)
        if schema is None:
            package, short = msgdefs.split_type(type_name)
            text = msgdefs.definition(type_name)
            schema = self._mcap.register_schema(f'{package}/msg/{short}', 'ros2msg',
                                                text.encode('utf-8'))
            self._schemas[type_name] = schema
        text = qos_text(qos)
        channel = self._mcap.register_channel(name, 'cdr', schema,
                                              {'offered_qos_profiles': text})
        self.topics[name] = [channel, type_name, text, 0]
        return channel

    def write(self, name, data, log_time, publish_time=None):
        """Append one serialized message of topic `name` received at `log_time` (ns)."""
        entry = self.topics[name]
        entry[3] += 1
        self.count += 1
        self.first = log_time if self.first is None else min(self.first, log_time)
        self.last = log_time if self.last is None else max(self.last, log_time)
        self._mcap.add_message(entry[0], log_time=log_time, data=bytes(data),
                               publish_time=log_time if publish_time is None else publish_time,
                               sequence=entry[3])

    def metadata_yaml(self):
        """Return the text of metadata.yaml (rosbag2 storage metadata, version 8)."""
        start = self.first or 0
        duration = (self.last - self.first) if self.count else 0
        rel = os.path.basename(self.file)
        topics = [{'topic_metadata': {'name': name, 'type': type_name,
                                      'serialization_format': 'cdr',
                                      'offered_qos_profiles': qos,
                                      'type_description_hash': msgdefs.type_hash(type_name)},
                   'message_count': count}
                  for name, (_, type_name, qos, count) in sorted(self.topics.items())]
        info = {'version': ROSBAG2_VERSION, 'storage_identifier': 'mcap',
                'relative_file_paths': [rel],
                'duration': {'nanoseconds': duration},
                'starting_time': {'nanoseconds_since_epoch': start},
                'message_count': self.count, 'topics_with_message_count': topics,
                'compression_format': '', 'compression_mode': '',
                'files': [{'path': rel, 'starting_time': {'nanoseconds_since_epoch': start},
                           'duration': {'nanoseconds': duration},
                           'message_count': self.count}],
                'custom_data': dict(self.meta), 'ros_distro': 'jazzy'}
        return yaml.safe_dump({'rosbag2_bagfile_information': info}, sort_keys=False)

    def close(self):
        """Write the run's metadata, the MCAP summary and metadata.yaml (idempotent)."""
        if self._mcap is None:
            return
        text = self.metadata_yaml()
        self._mcap.add_metadata(META, self.meta)
        # What rosbag2's MCAP storage writes too: the storage metadata inside the file.
        self._mcap.add_metadata('rosbag2', {'serialized_metadata': text})
        self._mcap.finish()
        self._mcap = None
        self._stream.close()
        with open(os.path.join(self.path, METADATA_FILE), 'w', encoding='utf-8') as f:
            f.write(text)


def find_storage(path):
    """Return the MCAP file of a bag directory (or of a .mcap path); BagError if none."""
    if os.path.isdir(path):
        meta = os.path.join(path, METADATA_FILE)
        names = []
        if os.path.isfile(meta):
            try:
                with open(meta, encoding='utf-8') as f:
                    info = yaml.safe_load(f)['rosbag2_bagfile_information']
                names = [os.path.basename(p) for p in info['relative_file_paths']]
                storage = info.get('storage_identifier')
            except (OSError, yaml.YAMLError, KeyError, TypeError) as err:
                raise BagError(path, f'{METADATA_FILE} is not rosbag2 metadata '
                               f'({type(err).__name__}: {err})') from None
            if storage != 'mcap':
                raise BagError(path, f'storage {storage!r}: only MCAP bags are read')
        else:
            names = sorted(n for n in os.listdir(path) if n.endswith('.mcap'))
        if len(names) != 1:
            raise BagError(path, f'expected one .mcap file in the bag, found {len(names)}')
        path = os.path.join(path, names[0])
    if not os.path.isfile(path):
        raise BagError(path, 'no such bag (a bag directory or its .mcap file)')
    return path


def is_bag(path):
    """Tell whether `path` names a bag (a directory, or a file ending in .mcap)."""
    return os.path.isdir(path) or str(path).endswith('.mcap')


class Bag:
    """
    An opened bag: `meta` (the run's metadata), `topics` {name: type}, `counts` {name: n}.

    `messages(topics)` yields (topic, log_time ns, bytes) in log time order.
    """

    def __init__(self, path):
        """Open the bag at `path` and read its summary (BagError on any problem)."""
        from mcap.reader import make_reader

        self.path = path
        self.file = find_storage(path)
        try:
            self._stream = open(self.file, 'rb')
        except OSError as err:
            raise BagError(path, f'cannot read ({err.strerror or err})') from None
        try:
            _check_magic(self._stream)
            self._reader = make_reader(self._stream)
            header = self._reader.get_header()
            summary = self._reader.get_summary()
            if summary is None:
                raise ValueError('no summary (the recorder did not close it)')
            self.profile = header.profile
            self.schemas = {s.id: s for s in summary.schemas.values()}
            self.topics, self.counts = {}, {}
            counts = summary.statistics.channel_message_counts if summary.statistics else {}
            for ch in summary.channels.values():
                schema = self.schemas.get(ch.schema_id)
                self.topics[ch.topic] = schema.name if schema is not None else ''
                self.counts[ch.topic] = counts.get(ch.id, 0)
            self.meta = {}
            for record in self._reader.iter_metadata():
                if record.name == META:
                    self.meta = dict(record.metadata)
        except Exception as err:  # noqa: B902 - mcap raises many kinds on a broken file
            self.close()
            raise BagError(path, _broken(err)) from None

    def messages(self, topics=None):
        """Yield (topic, log_time, data) of the given topics (None: all), in log time order."""
        try:
            for _, channel, message in self._reader.iter_messages(topics=topics):
                yield channel.topic, message.log_time, message.data
        except Exception as err:  # noqa: B902 - as above
            raise BagError(self.path, _broken(err)) from None

    def close(self):
        """Close the file (idempotent)."""
        if self._stream is not None:
            self._stream.close()
            self._stream = None

    def __enter__(self):
        """Use as a context manager."""
        return self

    def __exit__(self, *exc):
        """Close the file."""
        self.close()


_MAGIC = b'\x89MCAP0\r\n'


def _check_magic(stream):
    """Raise ValueError unless the file starts and ends with the MCAP magic."""
    head = stream.read(len(_MAGIC))
    stream.seek(0, os.SEEK_END)
    size = stream.tell()
    stream.seek(max(0, size - len(_MAGIC)))
    tail = stream.read()
    stream.seek(0)
    if head != _MAGIC:
        raise ValueError('not an MCAP file')
    if tail != _MAGIC or size < 2 * len(_MAGIC):
        raise ValueError('truncated: no end of file (was the recorder killed?)')


def _broken(err):
    """Return one line on what is wrong with an unreadable MCAP file."""
    text = str(err).splitlines()[0] if str(err) else ''
    if isinstance(err, ValueError) and type(err) is ValueError:
        return f'not a readable MCAP bag ({text})'
    kind = 'truncated' if isinstance(err, (EOFError, struct.error)) else type(err).__name__
    return f'not a readable MCAP bag ({kind}{": " + text if text else ""})'


def open_bag(path):
    """Open a bag directory (or its .mcap file); BagError names the path and the problem."""
    return Bag(path)
