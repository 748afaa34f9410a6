#!/usr/bin/env python3
"""Independent check of the crate's message layouts with rosbags.typesys.

Types come from the standard ROS 2 Jazzy definitions shipped with rosbags, from our .msg files,
and from the .srv files (ours, and the standard ones below, which rosbags does not ship), split
at their `---` line into the `<Service>_Request` and `<Service>_Response` messages rosidl makes.
rosbags has no service kind: it files `pkg/srv/Name` under `pkg/srv/msg/Name`, which is only a
key here.

  msg_layout.py generate DIR MSGDIR TYPE...   random values -> DIR/<T>.json and DIR/<T>.py.cdr
  msg_layout.py check DIR MSGDIR TYPE...      DIR/<T>.rs.cdr must decode to DIR/<T>.json, byte-equal
                                              to DIR/<T>.py.cdr, and DIR/<T>.schema (our ros2msg schema
                                              text) must parse to the same fields as the reference.
"""
import json
import random
import sys
from pathlib import Path

import numpy as np
from rosbags.typesys import Stores, get_typestore, get_types_from_msg
from rosbags.typesys.base import Nodetype
from rosbags.typesys.msg import normalize_msgtype

# Standard services the crate mirrors, as their upstream .srv files define them (comments out).
STANDARD_SRVS = {
    'std_srvs/srv/Trigger': '---\nbool success\nstring message\n',
}


def srv_parts(text: str):
    """The request and response halves of a .srv text."""
    lines = text.splitlines(keepends=True)
    cut = next(i for i, line in enumerate(lines) if line.strip() == '---')
    return ''.join(lines[:cut]), ''.join(lines[cut + 1:])


def reference_store(msgdir: Path):
    store = get_typestore(Stores.ROS2_JAZZY)
    types = {}
    for path in sorted(msgdir.glob('*/msg/*.msg')):
        name = f'{path.parent.parent.name}/msg/{path.stem}'
        types.update(get_types_from_msg(path.read_text(), name))
    srvs = dict(STANDARD_SRVS)
    for path in sorted(msgdir.glob('*/srv/*.srv')):
        srvs[f'{path.parent.parent.name}/srv/{path.stem}'] = path.read_text()
    for name, text in srvs.items():
        request, response = srv_parts(text)
        types.update(get_types_from_msg(request, f'{name}_Request'))
        types.update(get_types_from_msg(response, f'{name}_Response'))
    store.register(types)
    return store


def key(typename: str) -> str:
    """The store's key for a ROS 2 type name (`pkg/srv/X` is filed as `pkg/srv/msg/X`)."""
    return normalize_msgtype(typename)


def safe(typename: str) -> str:
    return typename.replace('/', '__')


INT_RANGES = {
    # ROS 2 maps byte to octet (unsigned); rosbags packs it signed, so stay in the common range.
    'bool': None, 'byte': (0, 127), 'char': (0, 255), 'uint8': (0, 255), 'int8': (-128, 127),
    'uint16': (0, 65535), 'int16': (-32768, 32767), 'uint32': (0, 2**32 - 1),
    'int32': (-2**31, 2**31 - 1), 'uint64': (0, 2**64 - 1), 'int64': (-2**63, 2**63 - 1),
}


def random_base(rng: random.Random, kind: str):
    if kind == 'bool':
        return rng.random() < 0.5
    if kind in INT_RANGES:
        lo, hi = INT_RANGES[kind]
        return rng.randint(lo, hi)
    if kind == 'float64':
        return rng.uniform(-1e3, 1e3) * rng.choice([1.0, 1e-6, 1e6])
    if kind == 'float32':
        return float(np.float32(rng.uniform(-1e3, 1e3)))
    if kind == 'string':
        alphabet = 'abcdefghijklmnopqrstuvwxyz_/0123456789 äß'
        return ''.join(rng.choice(alphabet) for _ in range(rng.randint(0, 12)))
    raise ValueError(f'unsupported base type {kind}')


NUMPY_DTYPES = {'float64': np.float64, 'float32': np.float32, 'uint8': np.uint8, 'byte': np.uint8,
                'int32': np.int32, 'uint32': np.uint32, 'int64': np.int64, 'uint64': np.uint64,
                'int16': np.int16, 'uint16': np.uint16, 'int8': np.int8, 'bool': np.bool_}


def random_value(store, rng, desc):
    nodetype, detail = desc
    if nodetype == Nodetype.BASE:
        return random_base(rng, detail[0])
    if nodetype == Nodetype.NAME:
        return random_message(store, rng, detail)
    sub, length = detail
    count = length if nodetype == Nodetype.ARRAY else rng.randint(0, 5)
    items = [random_value(store, rng, sub) for _ in range(count)]
    if sub[0] == Nodetype.BASE and sub[1][0] in NUMPY_DTYPES:
        return np.array(items, dtype=NUMPY_DTYPES[sub[1][0]])
    return items


def random_message(store, rng, typename):
    _, fields = store.fielddefs[typename]
    values = {name: random_value(store, rng, desc) for name, desc in fields}
    return store.types[typename](**values)


def to_plain(store, value):
    if hasattr(value, '__msgtype__'):
        _, fields = store.fielddefs[value.__msgtype__]
        return {name: to_plain(store, getattr(value, name)) for name, _ in fields}
    if isinstance(value, np.ndarray):
        return [to_plain(store, v) for v in value.tolist()]
    if isinstance(value, (list, tuple)):
        return [to_plain(store, v) for v in value]
    if isinstance(value, np.generic):
        return value.item()
    return value


def field_signature(store, typename):
    _, fields = store.fielddefs[typename]
    if not fields:
        # rosidl gives an empty structure one member; rosbags' IDL-sourced types show it.
        fields = [('structure_needs_at_least_one_member', (Nodetype.BASE, ('uint8', 0)))]
    return [(name, repr(desc)) for name, desc in fields]


def generate(out: Path, store, typenames):
    for typename in typenames:
        rng = random.Random(typename)
        msg = random_message(store, rng, key(typename))
        (out / f'{safe(typename)}.json').write_text(json.dumps(to_plain(store, msg)))
        (out / f'{safe(typename)}.py.cdr').write_bytes(bytes(store.serialize_cdr(msg, key(typename))))
    print(f'generated {len(typenames)} message types')


def check(out: Path, store, typenames):
    failures = []
    for typename in typenames:
        expected = json.loads((out / f'{safe(typename)}.json').read_text())
        ours = (out / f'{safe(typename)}.rs.cdr').read_bytes()
        theirs = (out / f'{safe(typename)}.py.cdr').read_bytes()
        try:
            decoded = to_plain(store, store.deserialize_cdr(ours, key(typename)))
        except Exception as exc:  # noqa: BLE001 - reported as a failure
            failures.append(f'{typename}: our bytes do not decode: {exc}')
            continue
        if decoded != expected:
            failures.append(f'{typename}: our bytes decode to {decoded}, expected {expected}')
        if ours != theirs:
            failures.append(f'{typename}: our bytes differ from rosbags\' ({len(ours)} vs {len(theirs)})')
        # Our schema text, parsed independently, must describe the reference layout of every type in it.
        schema = (out / f'{safe(typename)}.schema').read_text()
        parsed = get_types_from_msg(schema, key(typename))
        scratch = get_typestore(Stores.EMPTY)
        scratch.register(parsed)
        for name in parsed:
            if name not in store.fielddefs:
                failures.append(f'{typename}: schema defines unknown type {name}')
            elif field_signature(scratch, name) != field_signature(store, name):
                failures.append(f'{typename}: schema fields of {name} differ from the reference:\n'
                                f'  ours {field_signature(scratch, name)}\n  ref  {field_signature(store, name)}')
    for f in failures:
        print('FAIL', f)
    print(f'checked {len(typenames)} message types, {len(failures)} failures')
    return 1 if failures else 0


def main():
    mode, out, msgdir, *typenames = sys.argv[1:]
    store = reference_store(Path(msgdir))
    if mode == 'generate':
        generate(Path(out), store, typenames)
        return 0
    return check(Path(out), store, typenames)


if __name__ == '__main__':
    sys.exit(main())
