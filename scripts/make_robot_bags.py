#!/usr/bin/env python3
"""Write the real-robot bags ``arm_6dof_500hz`` and ``wheel_base_50hz`` into bags/.

Usage: ``python scripts/make_robot_bags.py [--out DIR] [--force]``.

They stand in for bags recorded on robots by other people: jittered sample times,
encoders on their count lattice, joints in changing order, topics of types the Jazzy
typestore does not know. Each is written as Jazzy's rosbag2 writes MCAP with its
``zstd_small`` storage preset: zstd chunks, one schema per type (``ros2msg``, or empty
name-only for a type whose definition the recorder could not find), channel metadata
``offered_qos_profiles`` and ``topic_type_hash``, and a metadata.yaml of version 9.

Deterministic on every machine: every random draw comes from a numpy Generator seeded per
bag, and every float is computed with IEEE basic operations (``+ - * /``, each its own
rounding) in a fixed order, never with numpy's transcendental or power loops (numpy picks
them per CPU at import: AVX2, AVX-512, ..., and their last bits differ) nor libm: sin, cos
and tanh are :mod:`joint_observer.core.fixed_math`'s, powers are products. So a re-run
writes the same messages, byte for byte, on any CPU. ``/joint_states_true`` holds the true
position (rad) and velocity (rad/s) at the measurement's stamps.
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import NamedTuple

import numpy as np
import yaml
from mcap.writer import CompressionType, Writer
from rosbags.rosbag2.metadata import dump_qos_v9
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosbags.typesys.store import Typestore

from joint_observer.bags import QOS_PRESETS, TYPESTORE, msg_class
from joint_observer.bags.bag_writer import remove_bag
from joint_observer.core import fixed_math
from joint_observer.core.plant.simulation import quantize
from joint_observer.core.units import NS_PER_S

EPOCH_NS = 1_767_225_600 * NS_PER_S  # 2026-01-01 00:00:00 UTC, where the bags' clocks start
CHUNK_BYTES = 4 * 1024 * 1024  # rosbag2's zstd_small preset
JOINT_STATE = 'sensor_msgs/msg/JointState'

#: control_msgs (Jazzy) definitions, for the CDR of /dynamic_joint_states; never stored
CONTROL_MSGS = {
    'control_msgs/msg/InterfaceValue': 'string[] interface_names\nfloat64[] values\n',
    'control_msgs/msg/DynamicJointState': (
        'std_msgs/Header header\nstring[] joint_names\n'
        'control_msgs/InterfaceValue[] interface_values\n'
    ),
}
DYNAMIC_JOINT_STATE = 'control_msgs/msg/DynamicJointState'


class Motion(NamedTuple):
    """A trajectory sampled at times t: position, its rate, its acceleration, its integral."""

    position: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray
    integral: np.ndarray


def min_jerk(t: np.ndarray, t0: float, duration: float) -> Motion:
    """The quintic blend s = 10 tau^3 - 15 tau^4 + 6 tau^5 from 0 at t0 to 1 at t0 + duration."""
    tau = np.clip((t - t0) / duration, 0.0, 1.0)
    # products, never numpy's power (its loops are dispatched per CPU: see the module docstring)
    tau2 = tau * tau
    s = tau2 * tau * (10 - 15 * tau + 6 * tau2)
    ds = 30 * tau2 * ((1 - tau) * (1 - tau)) / duration
    dds = 60 * tau * (1 - tau) * (1 - 2 * tau) / (duration * duration)
    # int_t0^t s dt' = duration (2.5 tau^4 - 3 tau^5 + tau^6), then 1 per second after the end
    area = duration * (tau2 * tau2) * (2.5 - 3 * tau + tau2) + np.maximum(t - t0 - duration, 0.0)
    return Motion(s, ds, dds, area)


def moves(t: np.ndarray, start: float, steps: list[tuple[float, float, float]]) -> Motion:
    """Point-to-point moves from ``start``: (t0 s, duration s, target), holding in between."""
    total = Motion(np.full_like(t, start), np.zeros_like(t), np.zeros_like(t), start * t)
    previous = start
    for t0, duration, target in steps:
        blend = min_jerk(t, t0, duration)
        total = Motion(*(a + (target - previous) * b for a, b in zip(total, blend, strict=True)))
        previous = target
    return total


def sample_times(rng: np.random.Generator, rate: float, duration: float,
                 jitter: float) -> np.ndarray:
    """Sample times (s): the nominal grid k / rate, each moved by U(-jitter, +jitter) periods."""
    period = 1.0 / rate
    k = np.arange(round(duration * rate))
    return (k + 0.5 + rng.uniform(-jitter, jitter, k.size)) * period


def stamps_ns(t: np.ndarray, start_ns: int = EPOCH_NS) -> np.ndarray:
    """Times (s from the bag's start) as ns since ``start_ns`` (default the epoch)."""
    return start_ns + np.round(t * NS_PER_S).astype(np.int64)


def arrivals(rng: np.random.Generator, stamps: np.ndarray, base_s: float,
             mean_s: float, cap_s: float) -> np.ndarray:
    """Log times (ns): the stamp plus a transport delay base + Exp(mean), capped at base + cap."""
    delay = base_s + np.minimum(rng.exponential(mean_s, stamps.size), cap_s)
    return stamps + np.round(delay * NS_PER_S).astype(np.int64)


def encoder(rng: np.random.Generator, position: np.ndarray, counts: int,
            noise_counts: float) -> np.ndarray:
    """The encoder's reading (rad): true position plus N(0, noise) counts, on the count lattice."""
    return reading(rng, position, noise_counts * (2 * np.pi / counts),
                   np.full(position.shape[-1], counts))


def reading(rng: np.random.Generator, position: np.ndarray, sigma: float | np.ndarray,
            counts: np.ndarray) -> np.ndarray:
    """A sensor's reading (rad): position plus N(0, sigma) rad, on the lattice of ``counts``.

    ``sigma`` and ``counts`` (per revolution, 0 for no lattice) per joint or one for all.
    """
    noisy = position + rng.normal(0.0, sigma, position.shape)
    return quantize(noisy, np.broadcast_to(counts, position.shape[-1:]))


def driver_velocity(position: np.ndarray, t: np.ndarray) -> np.ndarray:
    """The driver's velocity (rad/s): finite difference of its readings over its sample period."""
    velocity = np.zeros_like(position)
    velocity[1:] = np.diff(position, axis=0) / np.diff(t)[:, None]
    return velocity


def header(stamp_ns: int, frame_id: str = '') -> object:
    """A std_msgs/Header at ``stamp_ns``."""
    time = msg_class('builtin_interfaces/msg/Time')(*map(int, divmod(int(stamp_ns), NS_PER_S)))
    return msg_class('std_msgs/msg/Header')(stamp=time, frame_id=frame_id)


def joint_state(stamp_ns: int, names: list[str], *columns: np.ndarray) -> bytes:
    """CDR of a JointState; ``columns`` are position, velocity, effort, each empty or per name."""
    empty = np.zeros(0)
    values = [np.ascontiguousarray(c, dtype=np.float64) for c in columns]
    values += [empty] * (3 - len(columns))
    msg = msg_class(JOINT_STATE)(header(stamp_ns), names, *values)
    return bytes(TYPESTORE.serialize_cdr(msg, JOINT_STATE))


@dataclass
class Topic:
    """One topic of a bag: its type, its QoS preset and whether its definition is stored."""

    msgtype: str
    qos: str = 'reliable'
    definition: bool = True
    messages: list[tuple[int, bytes]] = field(default_factory=list)


def write_bag(path: Path, topics: dict[str, Topic], custom_data: dict[str, str]) -> None:
    """Write a rosbag2 MCAP bag and its metadata.yaml, messages in log-time order."""
    path.mkdir(parents=True)
    store = control_msgs_store()
    schemas: dict[str, int] = {}  # one per type, as rosbag2 writes them
    channels: dict[str, int] = {}
    queue = []
    with (path / f'{path.name}.mcap').open('wb') as stream:
        mcap = Writer(stream, chunk_size=CHUNK_BYTES, compression=CompressionType.ZSTD)
        mcap.start(profile='ros2', library='joint_observer scripts/make_robot_bags.py')
        for order, (name, topic) in enumerate(topics.items()):
            if topic.msgtype not in schemas:
                text = TYPESTORE.generate_msgdef(topic.msgtype, ros_version=2)[0] \
                    if topic.definition else ''
                schemas[topic.msgtype] = mcap.register_schema(
                    topic.msgtype, 'ros2msg' if text else '', text.encode())
            channels[name] = mcap.register_channel(name, 'cdr', schemas[topic.msgtype], {
                'offered_qos_profiles': qos_yaml(topic.qos),
                'topic_type_hash': store.hash_rihs01(topic.msgtype),
            })
            queue += [(int(log), order, name, raw) for log, raw in topic.messages]
        for log, _, name, raw in sorted(queue, key=lambda m: (m[0], m[1])):
            mcap.add_message(channels[name], log, raw, log)
        mcap.add_metadata('rosbag2', {'ROS_DISTRO': 'jazzy'})
        mcap.finish()
    logs = [m[0] for m in queue]
    (path / 'metadata.yaml').write_text(yaml.safe_dump(
        metadata(path, topics, store, min(logs), max(logs), custom_data),
        default_flow_style=False))


def qos_yaml(preset: str) -> str:
    """The offered QoS profile as rosbag2 stores it in the MCAP channel metadata."""
    return yaml.safe_dump(dump_qos_v9([QOS_PRESETS[preset]]), default_flow_style=False).strip()


def metadata(path: Path, topics: dict[str, Topic], store: Typestore, start: int, end: int,
             custom_data: dict[str, str]) -> dict[str, object]:
    """metadata.yaml, version 9, as Jazzy's rosbag2 writes it for an MCAP bag."""
    count = sum(len(t.messages) for t in topics.values())
    file_name = f'{path.name}.mcap'
    return {'rosbag2_bagfile_information': {
        'version': 9,
        'storage_identifier': 'mcap',
        'relative_file_paths': [file_name],
        'duration': {'nanoseconds': end - start},
        'starting_time': {'nanoseconds_since_epoch': start},
        'message_count': count,
        'topics_with_message_count': [{
            'topic_metadata': {
                'name': name,
                'type': topic.msgtype,
                'serialization_format': 'cdr',
                'offered_qos_profiles': dump_qos_v9([QOS_PRESETS[topic.qos]]),
                'type_description_hash': store.hash_rihs01(topic.msgtype),
            },
            'message_count': len(topic.messages),
        } for name, topic in topics.items()],
        'compression_format': '',
        'compression_mode': '',
        'files': [{
            'path': file_name,
            'starting_time': {'nanoseconds_since_epoch': start},
            'duration': {'nanoseconds': end - start},
            'message_count': count,
        }],
        'custom_data': custom_data,
        'ros_distro': 'jazzy',
    }}


def control_msgs_store() -> Typestore:
    """A Jazzy typestore that also knows the control_msgs types this script writes."""
    store = get_typestore(Stores.ROS2_JAZZY)
    for name, text in CONTROL_MSGS.items():
        store.register(get_types_from_msg(text, name))
    return store


# --- the 6-DOF arm -------------------------------------------------------------------------

ARM_JOINTS = ['shoulder_pan_joint', 'shoulder_lift_joint', 'elbow_joint',
              'wrist_1_joint', 'wrist_2_joint', 'wrist_3_joint']
ARM = {  # joint: (start rad, moves (t0 s, duration s, target rad))
    'shoulder_pan_joint': (0.0, [(1.0, 2.0, 1.2), (5.0, 2.5, -0.6), (10.0, 3.0, 0.8),
                                 (15.5, 2.0, 0.0)]),
    'shoulder_lift_joint': (-1.57, [(1.5, 2.0, -1.0), (6.0, 2.0, -1.8), (11.0, 2.5, -1.2),
                                    (16.0, 2.0, -1.57)]),
    'elbow_joint': (1.57, [(1.5, 2.0, 1.0), (6.0, 2.0, 2.2), (11.5, 2.0, 1.4),
                           (16.0, 2.5, 1.57)]),
    'wrist_1_joint': (-1.57, [(2.0, 1.5, -1.2), (7.0, 1.0, -2.0), (12.0, 1.5, -1.0),
                              (17.0, 1.5, -1.57)]),
    'wrist_2_joint': (-1.57, [(3.0, 1.0, -1.0), (8.0, 1.2, -2.2), (13.0, 1.0, -1.57)]),
    'wrist_3_joint': (0.0, [(4.0, 1.5, 1.5), (9.0, 2.0, -1.0), (14.0, 2.0, 0.0)]),
}
ARM_SINE = ('wrist_3_joint', 0.3, 0.1)  # joint, amplitude (rad), frequency (Hz)
ARM_INERTIA = np.array([3.0, 3.5, 1.2, 0.15, 0.12, 0.1])  # kg m^2
ARM_VISCOUS = np.array([2.0, 2.0, 1.5, 0.5, 0.5, 0.3])  # N m s / rad
ARM_COULOMB = np.array([3.0, 3.0, 2.0, 0.8, 0.8, 0.5])  # N m
ARM_EFFORT_NOISE = np.array([0.3, 0.3, 0.2, 0.05, 0.05, 0.05])  # N m
ARM_COUNTS = 2**16  # per revolution
ARM_NOISE_COUNTS = 0.5  # sigma of the reading before quantization, in counts
ARM_LINKS = [  # (parent, child, translation m, rotation axis) per joint of ARM_JOINTS
    ('base_link', 'shoulder_link', (0.0, 0.0, 0.1625), 2),
    ('shoulder_link', 'upper_arm_link', (0.0, 0.138, 0.0), 1),
    ('upper_arm_link', 'forearm_link', (-0.425, 0.0, 0.0), 1),
    ('forearm_link', 'wrist_1_link', (-0.3922, 0.0, 0.0), 1),
    ('wrist_1_link', 'wrist_2_link', (0.0, 0.127, 0.0), 2),
    ('wrist_2_link', 'wrist_3_link', (0.0, 0.0, 0.0997), 1),
]


def arm_truth(t: np.ndarray) -> Motion:
    """The arm's true motion, (samples, joints) per field."""
    per_joint = [moves(t, *ARM[name]) for name in ARM_JOINTS]
    truth = Motion(*(np.stack(f, axis=1) for f in zip(*per_joint, strict=True)))
    joint, amplitude, hz = ARM_SINE
    j, w = ARM_JOINTS.index(joint), 2 * np.pi * hz
    truth.position[:, j] += amplitude * fixed_math.sin(w * t)
    truth.velocity[:, j] += amplitude * w * fixed_math.cos(w * t)
    truth.acceleration[:, j] -= amplitude * (w * w) * fixed_math.sin(w * t)
    return truth


def arm_effort(rng: np.random.Generator, truth: Motion) -> np.ndarray:
    """Joint torque (N m): inertia, viscous and Coulomb friction, gravity, current-sensor noise."""
    q, qd = truth.position, truth.velocity
    gravity = np.zeros_like(q)
    cos = fixed_math.cos
    gravity[:, 1] = -30.0 * cos(q[:, 1]) - 10.0 * cos(q[:, 1] + q[:, 2])
    gravity[:, 2] = -10.0 * cos(q[:, 1] + q[:, 2])
    gravity[:, 3] = -1.2 * cos(q[:, 1] + q[:, 2] + q[:, 3])
    friction = ARM_VISCOUS * qd + ARM_COULOMB * fixed_math.tanh(qd / 0.02)
    noise = rng.normal(0.0, 1.0, q.shape) * ARM_EFFORT_NOISE
    return ARM_INERTIA * truth.acceleration + friction + gravity + noise


def name_orders(rng: np.random.Generator, t: np.ndarray) -> list[np.ndarray]:
    """Per sample, the order its joints are listed in (indices into ARM_JOINTS).

    Alphabetical (as joint_state_broadcaster lists them) for the first stretch, then a new
    permutation every 2.5 to 5 s, the URDF order among them.
    """
    alphabetical = np.argsort(ARM_JOINTS)
    orders, starts = [alphabetical], [0.0]
    while starts[-1] < t[-1]:
        starts.append(starts[-1] + rng.uniform(2.5, 5.0))
        order = np.arange(6) if len(orders) == 2 else rng.permutation(6)
        while np.array_equal(order, orders[-1]):
            order = rng.permutation(6)
        orders.append(order)
    segment = np.searchsorted(starts, t, side='right') - 1
    return [orders[s] for s in segment]


def quaternion(angle: np.ndarray, axis: int) -> np.ndarray:
    """Unit quaternions (x, y, z, w) of rotations by ``angle`` (rad) about x, y or z."""
    q = np.zeros((angle.size, 4))
    q[:, axis] = fixed_math.sin(angle / 2)
    q[:, 3] = fixed_math.cos(angle / 2)
    return q


def tf_message(stamp_ns: int, position: np.ndarray) -> bytes:
    """CDR of the TFMessage robot_state_publisher sends for the arm's measured positions."""
    vec, quat = msg_class('geometry_msgs/msg/Vector3'), msg_class('geometry_msgs/msg/Quaternion')
    transforms = []
    for (parent, child, xyz, axis), angle in zip(ARM_LINKS, position, strict=True):
        rotation = quat(*quaternion(np.array([angle]), axis)[0])
        transforms.append(msg_class('geometry_msgs/msg/TransformStamped')(
            header(stamp_ns, parent), child,
            msg_class('geometry_msgs/msg/Transform')(vec(*xyz), rotation)))
    msg = msg_class('tf2_msgs/msg/TFMessage')(transforms)
    return bytes(TYPESTORE.serialize_cdr(msg, 'tf2_msgs/msg/TFMessage'))


def dynamic_joint_state(store: Typestore, stamp_ns: int, names: list[str],
                        values: np.ndarray) -> bytes:
    """CDR of a control_msgs/DynamicJointState: position, velocity, effort per joint."""
    interface = store.types['control_msgs/msg/InterfaceValue']
    msg = store.types[DYNAMIC_JOINT_STATE](
        header(stamp_ns), names,
        [interface(['position', 'velocity', 'effort'], v.astype(np.float64)) for v in values])
    return bytes(store.serialize_cdr(msg, DYNAMIC_JOINT_STATE))


def arm_bag(seed: int = 6) -> dict[str, Topic]:
    """The 6-DOF arm, 20 s at a nominal 500 Hz, as a ros2_control robot publishes it."""
    rng = np.random.default_rng(seed)
    t = sample_times(rng, 500.0, 20.0, jitter=0.15)
    stamps = stamps_ns(t)
    truth = arm_truth(t)
    position = encoder(rng, truth.position, ARM_COUNTS, ARM_NOISE_COUNTS)
    velocity = driver_velocity(position, t)
    effort = arm_effort(rng, truth)
    topics = {
        '/joint_states': Topic(JOINT_STATE),
        '/joint_states_true': Topic(JOINT_STATE),
        '/dynamic_joint_states': Topic(DYNAMIC_JOINT_STATE, definition=False),
        '/tf': Topic('tf2_msgs/msg/TFMessage'),
    }
    logs = arrivals(rng, stamps, 1e-4, 1.5e-4, 6e-4)
    for i, order in enumerate(name_orders(rng, t)):
        topics['/joint_states'].messages.append((logs[i], joint_state(
            stamps[i], [ARM_JOINTS[j] for j in order],
            position[i, order], velocity[i, order], effort[i, order])))
    logs = arrivals(rng, stamps, 1e-4, 1.5e-4, 6e-4)
    for i in range(t.size):
        topics['/joint_states_true'].messages.append((logs[i], joint_state(
            stamps[i], ARM_JOINTS, truth.position[i], truth.velocity[i])))
    store = control_msgs_store()
    alphabetical = sorted(ARM_JOINTS)
    columns = [ARM_JOINTS.index(n) for n in alphabetical]
    every = np.arange(0, t.size, 10)  # 50 Hz
    logs = arrivals(rng, stamps[every], 2e-4, 2e-4, 1e-3)
    for log, i in zip(logs, every, strict=True):
        values = np.stack([position[i], velocity[i], effort[i]], axis=1)[columns]
        topics['/dynamic_joint_states'].messages.append(
            (log, dynamic_joint_state(store, stamps[i], alphabetical, values)))
    every = np.arange(0, t.size, 5)  # 100 Hz
    logs = arrivals(rng, stamps[every], 3e-4, 3e-4, 1.5e-3)
    for log, i in zip(logs, every, strict=True):
        topics['/tf'].messages.append((log, tf_message(stamps[i], position[i])))
    return topics


# --- the wheel base ------------------------------------------------------------------------

WHEELS = ['left_wheel_joint', 'right_wheel_joint']
WHEEL_RADIUS = 0.1  # m
WHEEL_TRACK = 0.5  # m, between the wheels
WHEEL_COUNTS = 4096  # per wheel revolution
WHEEL_NOISE_COUNTS = 0.2
BASE_SPEED = [(2.0, 3.0, 0.8), (15.0, 2.0, 0.4), (25.0, 2.0, 0.8), (37.0, 3.0, 0.0),
              (46.0, 1.5, -0.3), (50.0, 1.5, 0.0)]  # (t0 s, duration s, target m/s)
BASE_TURN = [(15.0, 2.0, 0.6), (25.0, 2.0, 0.0), (42.0, 1.0, 1.2), (44.0, 1.0, 0.0)]  # rad/s


def wheel_truth(t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The wheels' true angle (rad) and rate (rad/s) from the base's speed v and turn rate w.

    Differential drive: wheel rate = (v -+ w track / 2) / radius, left and right.
    """
    speed, turn = moves(t, 0.0, BASE_SPEED), moves(t, 0.0, BASE_TURN)
    side = np.array([-1.0, 1.0]) * WHEEL_TRACK / 2

    def wheels(v: np.ndarray, w: np.ndarray) -> np.ndarray:
        return (v[:, None] + w[:, None] * side) / WHEEL_RADIUS

    return wheels(speed.integral, turn.integral), wheels(speed.position, turn.position)


def wheel_bag(seed: int = 2) -> dict[str, Topic]:
    """The 2-wheel base, 60 s at 50 Hz, from a servo driver that reports positions only."""
    rng = np.random.default_rng(seed)
    t = sample_times(rng, 50.0, 60.0, jitter=0.2)
    stamps = stamps_ns(t)
    angle, rate = wheel_truth(t)
    position = encoder(rng, angle, WHEEL_COUNTS, WHEEL_NOISE_COUNTS)
    return with_truth(rng, stamps, WHEELS, [position], angle, rate, (5e-4, 1e-3, 5e-3))


def with_truth(rng: np.random.Generator, stamps: np.ndarray, names: list[str],
               columns: list[np.ndarray], position: np.ndarray, velocity: np.ndarray,
               delay: tuple[float, float, float], *, clock: np.ndarray | None = None,
               truth_names: list[str] | None = None) -> dict[str, Topic]:
    """``/joint_states`` and ``/joint_states_true`` at ``stamps``.

    ``columns``: position[, velocity[, effort]], (samples, joints) in ``names`` order; the
    truth: ``position``, ``velocity`` in ``truth_names`` order (default ``names``). Log
    times: ``clock`` (ns, default the stamps) plus the transport delay (base, mean, cap s)
    of :func:`arrivals`, drawn per topic.
    """
    clock = stamps if clock is None else clock
    topics = {'/joint_states': Topic(JOINT_STATE), '/joint_states_true': Topic(JOINT_STATE)}
    logs = arrivals(rng, clock, *delay)
    for i in range(stamps.size):
        topics['/joint_states'].messages.append((logs[i], joint_state(
            stamps[i], names, *(c[i] for c in columns))))
    logs = arrivals(rng, clock, *delay)
    for i in range(stamps.size):
        topics['/joint_states_true'].messages.append((logs[i], joint_state(
            stamps[i], names if truth_names is None else truth_names, position[i],
            velocity[i])))
    return topics


def per_joint(t: np.ndarray, plan: list[tuple[float, list[tuple[float, float, float]]]]
              ) -> Motion:
    """(samples, joints) Motion of point-to-point moves, one (start, moves) per joint."""
    each = [moves(t, start, steps) for start, steps in plan]
    return Motion(*(np.stack(f, axis=1) for f in zip(*each, strict=True)))


# --- a differential-drive robot at 30 Hz: constant speed, turns, stops ---------------------

DIFF_WHEELS = ['wheel_left_joint', 'wheel_right_joint']  # TurtleBot3's names
DIFF_RATES = [  # per wheel: (t0 s, duration s, target wheel rate rad/s)
    [(2.0, 1.0, 1.3), (40.0, 1.0, 0.8), (55.0, 1.0, 1.3), (80.0, 0.5, 0.0), (85.0, 0.5, -1.0),
     (92.0, 0.5, 0.0), (95.0, 1.0, 1.3), (115.0, 1.0, 0.0)],
    [(2.0, 1.0, 1.3), (40.0, 1.0, 1.8), (55.0, 1.0, 1.3), (80.0, 0.5, 0.0), (85.0, 0.5, 1.0),
     (92.0, 0.5, 0.0), (95.0, 1.0, 1.3), (115.0, 1.0, 0.0)],
]
DIFF_COUNTS = 4096  # per revolution (a Dynamixel XL430)
DIFF_NOISE_COUNTS = 0.1  # below the quantization (step / sqrt(12) = 0.29 counts)
DIFF_VELOCITY_UNIT = 0.229 * 2 * np.pi / 60  # rad/s: the Dynamixel's velocity register, 0.229 rpm


def diff_drive_bag(seed: int = 30) -> dict[str, Topic]:
    """Two wheels, 120 s at 30 Hz: 1.3 rad/s for long stretches, a turn, stops, a spin."""
    rng = np.random.default_rng(seed)
    t = sample_times(rng, 30.0, 120.0, jitter=0.1)
    stamps = stamps_ns(t)
    wheels = [moves(t, 0.0, steps) for steps in DIFF_RATES]  # the rate is the moved quantity
    angle = np.stack([w.integral for w in wheels], axis=1)
    rate = np.stack([w.position for w in wheels], axis=1)
    position = encoder(rng, angle, DIFF_COUNTS, DIFF_NOISE_COUNTS)
    velocity = reading(rng, rate, 0.5 * DIFF_VELOCITY_UNIT, np.zeros(2)) / DIFF_VELOCITY_UNIT
    velocity = np.round(velocity) * DIFF_VELOCITY_UNIT
    return with_truth(rng, stamps, DIFF_WHEELS, [position, velocity], angle, rate,
                      (1e-3, 2e-3, 1e-2))


# --- a joint that moves and stops, with long still periods, 100 Hz ------------------------

STILL_JOINTS = ['lift_joint', 'pan_joint']
STILL_PLAN = [
    (0.0, [(5.0, 1.5, 0.8), (25.0, 2.0, 0.2), (45.0, 1.0, 0.9), (70.0, 2.5, 0.0)]),
    (0.0, [(8.0, 1.0, -0.5), (20.0, 1.5, 0.6), (50.0, 2.0, -0.3), (60.0, 1.0, 0.4),
           (80.0, 1.5, 0.0)]),
]
STILL_COUNTS = np.array([2**14, 2**12])  # an incremental encoder, a potentiometer's 12-bit ADC
STILL_NOISE_COUNTS = np.array([0.1, 1.5])  # below, above the quantization (0.29 counts)


def moves_and_stops_bag(seed: int = 100) -> dict[str, Topic]:
    """Two joints, 90 s at 100 Hz: a few moves of 1 to 2.5 s, still for 5 to 20 s between."""
    rng = np.random.default_rng(seed)
    t = sample_times(rng, 100.0, 90.0, jitter=0.05)
    stamps = stamps_ns(t)
    truth = per_joint(t, STILL_PLAN)
    position = reading(rng, truth.position, STILL_NOISE_COUNTS * (2 * np.pi / STILL_COUNTS),
                       STILL_COUNTS)
    return with_truth(rng, stamps, STILL_JOINTS, [position], truth.position, truth.velocity,
                      (2e-4, 5e-4, 3e-3))


# --- held samples: a servo read at 3.8 Hz, republished at 25 Hz, names empty --------------

SERVO_PLAN = [
    (0.0, [(3.0, 2.0, 0.8), (12.0, 1.5, -0.4), (25.0, 2.0, 0.5), (40.0, 1.5, 0.0),
           (50.0, 2.0, 0.6)]),
    (0.2, [(5.0, 1.5, -0.5), (18.0, 2.0, 0.4), (30.0, 1.0, -0.2), (45.0, 2.0, 0.3)]),
    (-0.3, [(4.0, 1.0, 0.3), (15.0, 2.5, -0.6), (35.0, 1.5, 0.2), (52.0, 2.0, -0.3)]),
]
SERVO_COUNTS = 4096  # per revolution
SERVO_NOISE_COUNTS = 0.15  # below the quantization
SERVO_READ_HZ = 3.8  # the servo bus is polled this often ...
SERVO_TOPIC_HZ = 25.0  # ... and the last reading republished this often
SERVO_LATENCY = 0.01  # s from a read to its value being published
SERVO_GLITCH = (1, 1.43274, 16)  # joint, the wrong value a bad packet reads, how many times


def servo_bag(seed: int = 25) -> dict[str, Topic]:
    """Three servos, 60 s: each published value the last 3.8 Hz reading, held 6 or 7 samples."""
    rng = np.random.default_rng(seed)
    t = sample_times(rng, SERVO_TOPIC_HZ, 60.0, jitter=0.1)
    reads = sample_times(rng, SERVO_READ_HZ, 61.0, jitter=0.05) - 0.5 / SERVO_READ_HZ
    measured = encoder(rng, per_joint(reads, SERVO_PLAN).position, SERVO_COUNTS,
                       SERVO_NOISE_COUNTS)
    last = np.searchsorted(reads + SERVO_LATENCY, t, side='right') - 1
    position = measured[np.maximum(last, 0)]
    joint, value, count = SERVO_GLITCH
    bad = np.sort(rng.choice(np.arange(round(2 * SERVO_TOPIC_HZ), t.size), count, replace=False))
    position[bad, joint] = value
    truth = per_joint(t, SERVO_PLAN)
    return with_truth(rng, stamps_ns(t), [], [position], truth.position, truth.velocity,
                      (2e-3, 3e-3, 2e-2))


# --- ros2_control in Gazebo: 14 joints, NaN effort, mixed order, sim-time stamps from 8 s --

HUSKY_WHEELS = ['front_left_wheel_joint', 'front_right_wheel_joint', 'rear_left_wheel_joint',
                'rear_right_wheel_joint']
UR_JOINTS = [f'ur_{n}' for n in ARM_JOINTS]
GRIPPER = ['robotiq_85_left_knuckle_joint', 'robotiq_85_right_knuckle_joint',
           'robotiq_85_left_inner_knuckle_joint', 'robotiq_85_right_inner_knuckle_joint']
MANIPULATOR_JOINTS = HUSKY_WHEELS + UR_JOINTS + GRIPPER
#: the broadcaster's order: its interfaces' order as the hardware exported them, not sorted
MANIPULATOR_ORDER = [12, 4, 0, 7, 10, 2, 5, 13, 9, 1, 6, 11, 3, 8]
HUSKY_RADIUS, HUSKY_TRACK = 0.1651, 0.555  # m
HUSKY_SPEED = [(5.0, 2.0, 0.5), (20.0, 2.0, 0.0), (40.0, 1.5, -0.3), (48.0, 1.5, 0.0),
               (60.0, 2.0, 0.8), (72.0, 2.0, 0.0)]  # (t0 s, duration s, target m/s)
HUSKY_TURN = [(12.0, 1.0, 0.5), (17.0, 1.0, 0.0), (62.0, 1.0, -0.4), (68.0, 1.0, 0.0)]  # rad/s
UR_PLAN = [
    (0.0, [(22.0, 3.0, 1.0), (50.0, 3.0, 0.0)]),
    (-1.57, [(23.0, 2.5, -1.1), (45.0, 2.0, -1.57)]),
    (1.57, [(23.0, 2.5, 1.9), (45.0, 2.0, 1.57)]),
    (-1.57, [(25.0, 2.0, -2.0), (46.0, 2.0, -1.57)]),
    (-1.57, [(26.0, 1.5, -1.2), (47.0, 1.5, -1.57)]),
    (0.0, [(27.0, 2.0, 1.5), (48.0, 2.0, 0.0)]),
]
GRIPPER_CLOSE = [(30.0, 1.0, 0.7), (42.0, 1.0, 0.0)]  # (t0 s, duration s, knuckle rad)
GRIPPER_MIMIC = np.array([1.0, -1.0, 1.0, -1.0])  # the mimic joints' multipliers
MANIPULATOR_NOISE = np.array([2e-4] * 4 + [5e-5] * 6 + [1e-3] * 4)  # rad: the physics' jitter
SIM_START_NS = 8 * NS_PER_S  # sim time when the broadcaster's first message is stamped
REAL_TIME_FACTOR = 0.97


def manipulator_truth(t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The 14 joints' true angle (rad) and rate (rad/s), in MANIPULATOR_JOINTS order.

    Skid-steer wheels, the arm's moves, the gripper's knuckles mimicking one another.
    """
    speed, turn = moves(t, 0.0, HUSKY_SPEED), moves(t, 0.0, HUSKY_TURN)
    side = np.array([-1.0, 1.0, -1.0, 1.0]) * HUSKY_TRACK / 2

    def wheels(v: np.ndarray, w: np.ndarray) -> np.ndarray:
        return (v[:, None] + w[:, None] * side) / HUSKY_RADIUS

    arm = per_joint(t, UR_PLAN)
    grip = moves(t, 0.0, GRIPPER_CLOSE)
    return (np.concatenate([wheels(speed.integral, turn.integral), arm.position,
                            grip.position[:, None] * GRIPPER_MIMIC], axis=1),
            np.concatenate([wheels(speed.position, turn.position), arm.velocity,
                            grip.velocity[:, None] * GRIPPER_MIMIC], axis=1))


def manipulator_bag(seed: int = 14) -> dict[str, Topic]:
    """A Husky with a UR arm and a gripper in Gazebo, 80 s of sim time at 10 Hz."""
    rng = np.random.default_rng(seed)
    # the controller manager's 10 Hz on the simulator's 1 ms steps: stamps on the ms grid
    t = np.round(sample_times(rng, 10.0, 80.0, jitter=0.02) * 1000.0) / 1000.0
    stamps = stamps_ns(t, SIM_START_NS)
    wall = stamps_ns(t / REAL_TIME_FACTOR)  # recorded without use_sim_time: log time is wall time
    angle, rate = manipulator_truth(t)
    position = reading(rng, angle, MANIPULATOR_NOISE, np.zeros(14))
    velocity = rate + rng.normal(0.0, 1e-3, rate.shape)  # the physics' joint velocity
    effort = np.full(angle.shape, np.nan)  # no effort interface on any joint
    order = MANIPULATOR_ORDER
    return with_truth(rng, stamps, [MANIPULATOR_JOINTS[j] for j in order],
                      [position[:, order], velocity[:, order], effort], angle, rate,
                      (1e-3, 2e-3, 1e-2), clock=wall, truth_names=MANIPULATOR_JOINTS)


#: bag: (builder, seed, the joints whose encoder noise is above the quantization, sigma >
#: step / sqrt(12), or that have no quantization: test/test_robot_bags.py's bound is 0.5x there)
BAGS = {
    'arm_6dof_500hz': (arm_bag, 6, ARM_JOINTS),  # 0.5 counts
    'wheel_base_50hz': (wheel_bag, 2, []),  # 0.2 counts
    'diff_drive_30hz': (diff_drive_bag, 30, []),  # 0.1 counts
    'moves_and_stops_100hz': (moves_and_stops_bag, 100, ['pan_joint']),  # 1.5 counts; 0.1
    'servo_held_25hz': (servo_bag, 25, []),  # 0.15 counts
    'ros2_control_sim_10hz': (manipulator_bag, 14, MANIPULATOR_JOINTS),  # no quantization
}


def make_bags(out: Path, *, force: bool = False) -> list[Path]:
    """Write every bag of BAGS into ``out``; refuses an existing bag unless ``force``."""
    paths = []
    for name, (build, seed, above) in BAGS.items():
        path = out / name
        if path.exists():
            if not force:
                msg = f'{path} exists already, not overwriting (use --force)'
                raise FileExistsError(msg)
            remove_bag(path)
        write_bag(path, build(seed), {'generator': 'scripts/make_robot_bags.py',
                                      'seed': str(seed),
                                      'noise_above_quantization': ','.join(above)})
        paths.append(path)
    return paths


def main(argv: list[str] | None = None) -> int:
    """Write the bags; print each one's size and message counts."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--out', type=Path, default=Path('bags'), metavar='DIR',
                        help='the folder the bags go into (default bags)')
    parser.add_argument('--force', action='store_true', help='replace existing bags')
    args = parser.parse_args(argv)
    try:
        paths = make_bags(args.out, force=args.force)
    except FileExistsError as err:
        print(f'error: {err}', file=sys.stderr)
        return 1
    for path in paths:
        info = yaml.safe_load((path / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
        size = (path / f'{path.name}.mcap').stat().st_size
        print(f'{path}: {size / 2**20:.2f} MiB, {info["message_count"]} messages')
        for entry in info['topics_with_message_count']:
            print(f'  {entry["topic_metadata"]["name"]:<24} {entry["message_count"]:6d}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
