#!/usr/bin/env python3
"""The other side of the bag interop tests: the official MCAP tools and rosbags.

  bag_tools.py read BAG EXPECTED.jsonl
      Reads BAG (a .mcap file or a rosbag2 directory) twice, with mcap + mcap-ros2-support and with
      rosbags, decoding every message, and compares topic, type, log/publish time and the decoded
      values with EXPECTED.jsonl. Also checks the rosbag2 specifics: profile ros2, ros2msg schemas,
      cdr, offered_qos_profiles per channel, the rosbag2 metadata record.
  bag_tools.py summary BAG
      Decodes every message with both tools; prints {"mcap": {topic: count}, "rosbags": {...}} as JSON.
  bag_tools.py write-mcap OUT.mcap zstd|lz4|none EXPECTED.jsonl
      Writes a bag with mcap-ros2-support's writer and the values it wrote.
  bag_tools.py write-rosbags OUTDIR EXPECTED.jsonl
      Writes a rosbag2 directory (metadata.yaml + .mcap) with rosbags and the values it wrote.
"""
import json
from collections import defaultdict
import random
import sys
from pathlib import Path

import numpy as np
from mcap.reader import make_reader
from mcap.well_known import MessageEncoding, SchemaEncoding
from mcap.writer import CompressionType
from mcap_ros2.decoder import DecoderFactory
from mcap_ros2.writer import Writer as Ros2Writer
from rosbags.highlevel import AnyReader
from rosbags.rosbag2 import StoragePlugin, Writer as RosbagsWriter
from rosbags.typesys import Stores, get_typestore, get_types_from_msg

from msg_layout import random_message, reference_store, to_plain

ROOT = Path(__file__).resolve().parents[2]

# Topics the foreign writers produce: the arm's real topic shapes plus nested sequences.
FOREIGN_TOPICS = [
    ('/imu/l1', 'sensor_msgs/msg/Imu'),
    ('/pressure/command', 'tensegrity_denkf_msgs/msg/PressureCommand'),
    ('/mocap/tip', 'geometry_msgs/msg/PoseStamped'),
    ('/diagnostics', 'diagnostic_msgs/msg/DiagnosticArray'),
    ('/tf', 'tf2_msgs/msg/TFMessage'),
]


def plain_dynamic(value):
    """mcap-ros2-support's decoded objects (with __slots__) to plain values."""
    if hasattr(value, '__slots__') and not isinstance(value, (str, bytes)):
        return {name: plain_dynamic(getattr(value, name)) for name in value.__slots__}
    if isinstance(value, (list, tuple)):
        return [plain_dynamic(v) for v in value]
    if isinstance(value, (bytes, bytearray)):
        return list(value)
    if isinstance(value, np.ndarray):
        return value.tolist()
    return value


def compare(tool, got, expected):
    problems = []
    if len(got) != len(expected):
        problems.append(f'{tool}: {len(got)} messages, expected {len(expected)}')
    for i, (g, e) in enumerate(zip(got, expected)):
        if g != e:
            problems.append(f'{tool}: message {i} differs:\n  got      {g}\n  expected {e}')
            if len(problems) > 5:
                break
    return problems


def mcap_files(bag: Path):
    return sorted(bag.glob('*.mcap')) if bag.is_dir() else [bag]


def read_with_mcap(bag: Path):
    out, problems = [], []
    for path in mcap_files(bag):
        with path.open('rb') as f:
            reader = make_reader(f, decoder_factories=[DecoderFactory()])
            header = reader.get_header()
            if header.profile != 'ros2':
                problems.append(f'{path.name}: profile {header.profile!r}, expected ros2')
            summary = reader.get_summary()
            for channel in summary.channels.values():
                schema = summary.schemas[channel.schema_id]
                if schema.encoding != SchemaEncoding.ROS2:
                    problems.append(f'{channel.topic}: schema encoding {schema.encoding}')
                if channel.message_encoding != MessageEncoding.CDR:
                    problems.append(f'{channel.topic}: message encoding {channel.message_encoding}')
                if 'offered_qos_profiles' not in channel.metadata:
                    problems.append(f'{channel.topic}: no offered_qos_profiles')
            names = [m.name for m in reader.iter_metadata()]
            if 'rosbag2' not in names:
                problems.append(f'{path.name}: no rosbag2 metadata record (found {names})')
            for schema, channel, message, decoded in reader.iter_decoded_messages(log_time_order=False):
                out.append({'topic': channel.topic, 'type': schema.name,
                            'log_time_ns': message.log_time, 'publish_time_ns': message.publish_time,
                            'message': plain_dynamic(decoded)})
    return out, problems


def read_with_rosbags(bag: Path):
    out = []
    store = get_typestore(Stores.ROS2_JAZZY)
    with AnyReader([bag], default_typestore=store) as reader:
        for connection, timestamp, raw in reader.messages():
            msg = reader.deserialize(raw, connection.msgtype)
            out.append({'topic': connection.topic, 'type': connection.msgtype,
                        'log_time_ns': timestamp, 'message': to_plain(reader.typestore, msg)})
    return out


def cmd_read(bag: Path, expected_path: Path):
    expected = [json.loads(line) for line in expected_path.read_text().splitlines() if line]
    got_mcap, problems = read_with_mcap(bag)
    problems += compare('mcap-ros2-support', got_mcap, expected)
    got_rosbags = read_with_rosbags(bag)
    without_publish = [{k: v for k, v in e.items() if k != 'publish_time_ns'} for e in expected]
    # rosbags yields messages in log-time order; the expected list is written in that order too.
    problems += compare('rosbags', got_rosbags, without_publish)
    for p in problems:
        print('FAIL', p)
    print(f'read {len(got_mcap)} messages with mcap-ros2-support and {len(got_rosbags)} with rosbags, '
          f'{len(problems)} problems')
    return 1 if problems else 0


def foreign_messages(store, count=40):
    rng = random.Random(7)
    for i in range(count):
        topic, typename = FOREIGN_TOPICS[i % len(FOREIGN_TOPICS)]
        log_time = 1_700_000_000_000_000_000 + i * 10_000_000
        yield topic, typename, log_time, log_time - 1_000, random_message(store, rng, typename)


def cmd_write_mcap(out: Path, compression: str, expected_path: Path):
    store = reference_store(ROOT / 'msgs')
    kind = {'zstd': CompressionType.ZSTD, 'lz4': CompressionType.LZ4, 'none': CompressionType.NONE}
    lines = []
    with out.open('wb') as f:
        writer = Ros2Writer(output=f, compression=kind[compression], chunk_size=4096)
        schemas = {}
        for topic, typename, log_time, publish_time, msg in foreign_messages(store):
            if typename not in schemas:
                schemas[typename] = writer.register_msgdef(
                    typename, store.generate_msgdef(typename, ros_version=2)[0])
            plain = to_plain(store, msg)
            writer.write_message(topic=topic, schema=schemas[typename], message=plain,
                                 log_time=log_time, publish_time=publish_time)
            lines.append(json.dumps({'topic': topic, 'type': typename, 'log_time_ns': log_time,
                                     'publish_time_ns': publish_time, 'message': plain}))
        writer.finish()
    expected_path.write_text('\n'.join(lines) + '\n')
    print(f'wrote {len(lines)} messages')
    return 0


def cmd_write_rosbags(out: Path, expected_path: Path):
    store = reference_store(ROOT / 'msgs')
    lines = []
    with RosbagsWriter(out, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        connections = {}
        for topic, typename, log_time, _, msg in foreign_messages(store):
            if topic not in connections:
                connections[topic] = writer.add_connection(topic, typename, typestore=store)
            writer.write(connections[topic], log_time, store.serialize_cdr(msg, typename))
            lines.append(json.dumps({'topic': topic, 'type': typename, 'log_time_ns': log_time,
                                     'message': to_plain(store, msg)}))
    expected_path.write_text('\n'.join(lines) + '\n')
    print(f'wrote {len(lines)} messages')
    return 0


def cmd_summary(bag: Path):
    got_mcap, problems = read_with_mcap(bag)
    counts = {'mcap': defaultdict(int), 'rosbags': defaultdict(int), 'problems': problems}
    for m in got_mcap:
        counts['mcap'][m['topic']] += 1
    for m in read_with_rosbags(bag):
        counts['rosbags'][m['topic']] += 1
    print(json.dumps(counts))
    return 0


def main():
    cmd, *args = sys.argv[1:]
    if cmd == 'summary':
        return cmd_summary(Path(args[0]))
    if cmd == 'read':
        return cmd_read(Path(args[0]), Path(args[1]))
    if cmd == 'write-mcap':
        return cmd_write_mcap(Path(args[0]), args[1], Path(args[2]))
    if cmd == 'write-rosbags':
        return cmd_write_rosbags(Path(args[0]), Path(args[1]))
    raise SystemExit(f'unknown command {cmd}')


if __name__ == '__main__':
    sys.exit(main())
