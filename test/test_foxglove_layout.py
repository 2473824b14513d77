"""docs/foxglove/joint_observer.json: every topic and field its plots name is in its bags.

The layout is for three kinds of bag (docs/foxglove/README.md): a run of the live graph
recorded with the covariance topic (every plot); a bag of the demo's topics (``joint-observer
demo``, the graph's bags in bags/: every plot but the innovation, whose topic the demo does
not record); a robot's bag opened with its replay's output (``joint-observer replay BAG -o
OUT``: every plot but the torques and the innovation, which such a bag cannot have). Each
path is parsed as Foxglove's message-path syntax ``/topic.field[i]`` with an optional
``.@derivative``, and read from the first messages of its topic: it must give a finite number.
"""

from __future__ import annotations

import json
import math
import re
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from joint_observer.bags import bag_topics, read_messages

REPO_ROOT = Path(__file__).resolve().parent.parent
LAYOUT = REPO_ROOT / 'docs' / 'foxglove' / 'joint_observer.json'
PATH = re.compile(r'^(?P<topic>/[A-Za-z0-9_/]+)\.(?P<field>[a-z_]+)\[(?P<index>\d+)\]'
                  r'(?:\.@(?P<modifier>[a-z]+))?$')
MODIFIERS = {'derivative'}  # Foxglove's Plot: change per second
INNOVATION = '/joint_states_estimated/covariance'  # not among the demo's recorded topics
TIMEOUT = 30.0


def _layout() -> dict[str, Any]:
    return json.loads(LAYOUT.read_text(encoding='utf-8'))


def _paths() -> list[re.Match[str]]:
    found = []
    for panel_id, config in _layout()['configById'].items():
        assert panel_id.startswith('Plot!'), f'{panel_id}: only Plot panels are checked here'
        for entry in config['paths']:
            match = PATH.match(entry['value'])
            assert match, f'{panel_id}: {entry["value"]!r} is no path this test can check'
            assert match['modifier'] in (None, *MODIFIERS), entry['value']
            assert entry['timestampMethod'] in ('receiveTime', 'headerStamp'), entry
            found.append(match)
    return found


def _first_messages(bag: Path, topics: set[str], per_topic: int = 5) -> dict[str, list[Any]]:
    got: dict[str, list[Any]] = {}
    present = sorted(topics & set(bag_topics(bag)))
    for m in read_messages(bag, present) if present else ():
        if len(got.setdefault(m.topic, [])) < per_topic:
            got[m.topic].append(m.msg)
        if len(got) == len(present) and all(len(v) >= per_topic for v in got.values()):
            break
    return got


def _missing(bag: Path, prefix: str = '', extra: Path | None = None) -> set[str]:
    """The layout's paths that give no finite number in ``bag`` (and ``extra``, opened with it).

    ``prefix``: the namespace the bag's topics were recorded in.
    """
    paths = _paths()
    topics = {prefix + p['topic'] for p in paths}
    messages = _first_messages(bag, topics)
    if extra is not None:
        messages.update(_first_messages(extra, topics))
    missing = set()
    for p in paths:
        values = []
        for msg in messages.get(prefix + p['topic'], []):
            field = getattr(msg, p['field'], None)
            if field is not None and int(p['index']) < len(field):
                values.append(float(field[int(p['index'])]))
        if not values or not all(math.isfinite(v) for v in values):
            missing.add(p.group(0))
    return missing


def test_layout_places_every_panel_once() -> None:
    layout = _layout()
    placed: list[str] = []

    def walk(node: object) -> None:
        if isinstance(node, str):
            placed.append(node)
        else:
            assert isinstance(node, dict), node
            assert node['direction'] in ('row', 'column'), node
            walk(node['first'])
            walk(node['second'])

    walk(layout['layout'])
    assert sorted(placed) == sorted(layout['configById'])


#: the bags of bags/ recorded from the live graph (the demo's topics), and one from a robot
GRAPH_BAGS = sorted(p.parent.name for p in (REPO_ROOT / 'bags').glob('*/metadata.yaml')
                    if '/joint_states_estimated' in p.read_text(encoding='utf-8'))
ROBOT_BAG = REPO_ROOT / 'bags' / 'wheel_base_50hz'  # joint_states (positions) and the truth


def _of(*topics: str) -> set[str]:
    return {p.group(0) for p in _paths() if p['topic'] in topics}


@pytest.mark.parametrize('bag', GRAPH_BAGS)
def test_demo_topics_bag_has_every_plot_but_the_innovation(bag: str) -> None:
    assert _missing(REPO_ROOT / 'bags' / bag) == _of(INNOVATION)


def test_replayed_bag_with_its_source_has_every_plot_a_robot_bag_can_have(
        tmp_path: Path) -> None:
    out = tmp_path / 'replayed'
    result = subprocess.run(
        [sys.executable, '-m', 'joint_observer.cli', 'replay', str(ROBOT_BAG), '-o', str(out)],
        cwd=REPO_ROOT, capture_output=True, text=True, timeout=300, check=False)
    assert result.returncode == 0, result.stdout + result.stderr
    no_torque = _of('/effort_commands', INNOVATION) | {'/joint_states.effort[0]'}
    assert _missing(ROBOT_BAG) == no_torque | _of('/joint_states_estimated')
    assert _missing(ROBOT_BAG, extra=out) == no_torque


@pytest.mark.ros
def test_live_run_recorded_with_the_covariance_has_every_plot(ros, tmp_path: Path) -> None:
    from ros_fixtures import wait_for

    from joint_observer.bags import BagWriter
    from joint_observer.live.recorder import Recorder
    from joint_observer.nodes.controller import ControllerNode
    from joint_observer.nodes.observer import ObserverNode
    from joint_observer.nodes.sim_joint import SimJointNode

    rate = {'rate': 100.0}
    topics = {
        '/joint_states': 'sensor_msgs/msg/JointState',
        '/joint_states_true': 'sensor_msgs/msg/JointState',
        '/joint_states_estimated': 'sensor_msgs/msg/JointState',
        INNOVATION: 'std_msgs/msg/Float64MultiArray',
        '/effort_commands': 'std_msgs/msg/Float64MultiArray',
    }
    assert {p['topic'] for p in _paths()} == set(topics)
    bag = tmp_path / 'run'
    with BagWriter(bag) as writer:
        recorder = Recorder(writer, context=ros.context, node_name='layout_recorder')
        for topic, msgtype in topics.items():
            recorder.record(ros.namespace + topic, msgtype)
        ros.nodes.append(recorder)
        ros.executor.add_node(recorder)
        ros.start(SimJointNode, {**rate, 'encoder_noise': [0.001]})
        ros.start(ObserverNode, {**rate, 'estimator': 'kalman'})
        ros.start(ControllerNode, {**rate, 'estimate_timeout': 0.5})
        wait_for(lambda: all(recorder.counts[ros.namespace + t] >= 20 for t in topics),
                 TIMEOUT, f'20 messages on each of {sorted(topics)}')
        with ros.paused():
            recorder.finish()
    assert _missing(bag, prefix=ros.namespace) == set()
