"""ROS 2 message types as rmw_cyclonedds registers them, for the Cyclone DDS peers of the tests,
built at import from the message definitions: the standard ROS 2 Jazzy .msg files that rosbags
ships, and this project's msgs/*/msg/*.msg and msgs/*/srv/*.srv. Nothing is spelled by hand:
a field added to a .msg file is on the wire here too.

Each type becomes a final struct (plain CDR, not XCDR2) named <pkg>::msg::dds_::<Type>_ with
the fields in .msg order, exported under its short name (`Imu`, `EnsembleState`, ...). Every
field has a default (zeros, empty strings and sequences, default-built nested messages), so a
peer can build a message with only the fields it cares about.

Services: rmw_cyclonedds sends a request on rq/<service>Request typed
<pkg>::srv::dds_::<Srv>_Request_ and the reply on rr/<service>Reply typed ..._Response_; each
sample starts with a 16-byte header, a uint64 client id and an int64 sequence number, which the
server echoes in its reply (the client matches replies on both). The classes (`SetPoseRequest`,
`TriggerResponse`, ...) spell that header as their first two members, `client_id` and
`sequence`, so their CDR is exactly what rmw_cyclonedds puts on the wire.
"""
import dataclasses
import types as _types
from pathlib import Path

from cyclonedds.idl import IdlStruct
from cyclonedds.idl import types as _idl
from rosbags.typesys import Stores, get_typestore, get_types_from_msg
from rosbags.typesys.base import Nodetype

MSG_ROOT = Path(__file__).resolve().parents[2] / 'msgs'

# Standard services the project uses, as their upstream .srv files define them (rosbags ships
# messages only).
STANDARD_SRVS = {
    'std_srvs/srv/Trigger': '---\nbool success\nstring message\n',
    # The parameter services every ROS 2 node serves.
    'rcl_interfaces/srv/ListParameters':
        'string[] prefixes\nuint64 depth\n---\nrcl_interfaces/msg/ListParametersResult result\n',
    'rcl_interfaces/srv/GetParameters':
        'string[] names\n---\nrcl_interfaces/msg/ParameterValue[] values\n',
    'rcl_interfaces/srv/GetParameterTypes': 'string[] names\n---\nuint8[] types\n',
    'rcl_interfaces/srv/DescribeParameters':
        'string[] names\n---\nrcl_interfaces/msg/ParameterDescriptor[] descriptors\n',
    'rcl_interfaces/srv/SetParameters':
        'rcl_interfaces/msg/Parameter[] parameters\n---\n'
        'rcl_interfaces/msg/SetParametersResult[] results\n',
    'rcl_interfaces/srv/SetParametersAtomically':
        'rcl_interfaces/msg/Parameter[] parameters\n---\n'
        'rcl_interfaces/msg/SetParametersResult result\n',
}

# The standard messages the peers use (their dependencies come along).
STANDARD_MSGS = [
    'builtin_interfaces/msg/Time',
    'std_msgs/msg/Header',
    'std_msgs/msg/Empty',
    'geometry_msgs/msg/PoseStamped',
    'geometry_msgs/msg/PoseWithCovarianceStamped',
    'geometry_msgs/msg/WrenchStamped',
    'geometry_msgs/msg/Vector3Stamped',
    'sensor_msgs/msg/Imu',
    'tf2_msgs/msg/TFMessage',
    'diagnostic_msgs/msg/DiagnosticArray',
    'rosgraph_msgs/msg/Clock',
    'rcl_interfaces/msg/Parameter',
]

_BASE = {
    'bool': (bool, False),
    'byte': (_idl.uint8, 0),
    'char': (_idl.uint8, 0),
    'int8': (_idl.int8, 0),
    'uint8': (_idl.uint8, 0),
    'int16': (_idl.int16, 0),
    'uint16': (_idl.uint16, 0),
    'int32': (_idl.int32, 0),
    'uint32': (_idl.uint32, 0),
    'int64': (_idl.int64, 0),
    'uint64': (_idl.uint64, 0),
    'float32': (_idl.float32, 0.0),
    'float64': (_idl.float64, 0.0),
    'string': (str, ''),
}


def _srv_halves(text):
    """The request and response halves of a .srv text."""
    lines = text.splitlines(keepends=True)
    cut = next(i for i, line in enumerate(lines) if line.strip() == '---')
    return ''.join(lines[:cut]), ''.join(lines[cut + 1:])


def _definitions():
    """rosbags' field definitions: the standard store plus our messages and service halves;
    and the names to build (services as (name, is_request))."""
    store = get_typestore(Stores.ROS2_JAZZY)
    ours = {}
    for path in sorted(MSG_ROOT.glob('*/msg/*.msg')):
        ours.update(get_types_from_msg(path.read_text(), f'{path.parent.parent.name}/msg/{path.stem}'))
    srvs = dict(STANDARD_SRVS)
    for path in sorted(MSG_ROOT.glob('*/srv/*.srv')):
        srvs[f'{path.parent.parent.name}/srv/{path.stem}'] = path.read_text()
    halves = []
    for name, text in srvs.items():
        request, response = _srv_halves(text)
        pkg, _, srv = name.split('/')
        for suffix, part in (('Request', request), ('Response', response)):
            # rosbags files a service half under pkg/msg/; only our key here.
            key = f'{pkg}/msg/{srv}_{suffix}__srv'
            defs = get_types_from_msg(part, key)
            ours.update(defs)
            halves.append((key, f'{pkg}::srv::dds_::{srv}_{suffix}_', f'{srv}{suffix}'))
    store.register(ours)
    wanted = STANDARD_MSGS + sorted(k for k in ours if not k.endswith('__srv'))
    return store.fielddefs, wanted, halves


class _Builder:
    def __init__(self, fielddefs):
        self.fielddefs = fielddefs
        self.classes = {}

    def field(self, spec):
        """(annotation, default factory) of one rosbags field spec."""
        kind, rest = spec
        if kind == Nodetype.BASE:
            name, maxlen = rest
            ty, zero = _BASE[name]
            if name == 'string' and maxlen:
                ty = _idl.bounded_str[maxlen]
            return ty, (lambda z=zero: z)
        if kind == Nodetype.NAME:
            cls = self.message(rest)
            return cls, cls
        if kind == Nodetype.ARRAY:
            (sub, length) = rest
            ty, make = self.field(sub)
            return _idl.array[ty, length], (lambda: [make() for _ in range(length)])
        if kind == Nodetype.SEQUENCE:
            (sub, maxlen) = rest
            ty, _ = self.field(sub)
            return (_idl.sequence[ty, maxlen] if maxlen else _idl.sequence[ty]), list
        raise ValueError(f'unsupported field kind {kind}')

    def struct(self, class_name, typename, fields):
        annotations, namespace = {}, {}
        for name, (ty, make) in fields:
            annotations[name] = ty
            namespace[name] = dataclasses.field(default_factory=make)
        namespace['__annotations__'] = annotations
        namespace['__module__'] = __name__
        cls = _types.new_class(class_name, (IdlStruct,), {'typename': typename},
                               lambda ns: ns.update(namespace))
        return dataclasses.dataclass(cls)

    def message(self, ros_name):
        if ros_name not in self.classes:
            pkg, _, name = ros_name.split('/')
            _, fields = self.fielddefs[ros_name]
            built = [(f, self.field(spec)) for f, spec in fields]
            self.classes[ros_name] = self.struct(name, f'{pkg}::msg::dds_::{name}_', built)
        return self.classes[ros_name]

    def service_half(self, key, typename, class_name):
        _, fields = self.fielddefs[key]
        header = [('client_id', (_idl.uint64, lambda: 0)), ('sequence', (_idl.int64, lambda: 0))]
        built = header + [(f, self.field(spec)) for f, spec in fields]
        return self.struct(class_name, typename, built)


def _build():
    fielddefs, wanted, halves = _definitions()
    builder = _Builder(fielddefs)
    exported = {}
    for ros_name in wanted:
        builder.message(ros_name)
    for ros_name, cls in builder.classes.items():
        short = ros_name.rsplit('/', 1)[1]
        if short in exported and exported[short] is not cls:
            raise ValueError(f'two message types named {short}')
        exported[short] = cls
    for key, typename, class_name in halves:
        exported[class_name] = builder.service_half(key, typename, class_name)
    return exported


_EXPORTED = _build()
globals().update(_EXPORTED)
__all__ = sorted(_EXPORTED)
