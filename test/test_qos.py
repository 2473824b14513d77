"""The topics' QoS, named once in joint_observer.qos: what nodes, recorder, player, bags use."""

from __future__ import annotations

import pytest

from joint_observer import qos
from joint_observer.bags import QOS_PRESETS, RELIABLE_QOS, SENSOR_DATA_QOS


@pytest.mark.parametrize(('topic', 'sensor'), [
    ('/joint_states', True), ('joint_states_true', True), ('/arm/joint_states_estimated', True),
    ('/joint_states/', True), ('/effort_commands', False), ('/diagnostics', False),
    ('/my_joint_states', False), ('/joint_states_x/covariance', False),
])
def test_sensor_topics_are_the_joint_states_ones(topic: str, sensor: bool) -> None:
    assert qos.is_sensor_topic(topic) is sensor


def test_a_topic_gets_sensor_data_or_reliable_with_the_depth_asked() -> None:
    assert qos.for_topic('/joint_states', 100) == qos.Profile('best_effort', 'volatile',
                                                              'keep_last', 100)
    assert qos.for_topic('/effort_commands', 7) == qos.Profile('reliable', 'volatile',
                                                               'keep_last', 7)
    assert qos.for_topic('/joint_states', 3, reliable=True) == qos.RELIABLE.with_depth(3)


def test_the_bag_presets_are_rclpy_defaults_as_jazzy_records_them() -> None:
    from rosbags.interfaces import QosDurability, QosHistory, QosLiveliness, QosReliability

    assert set(QOS_PRESETS) == {'reliable', 'sensor_data'}
    for preset, depth, reliability in ((RELIABLE_QOS, 10, QosReliability.RELIABLE),
                                       (SENSOR_DATA_QOS, 5, QosReliability.BEST_EFFORT)):
        assert (preset.history, preset.depth, preset.reliability, preset.durability) == (
            QosHistory.KEEP_LAST, depth, reliability, QosDurability.VOLATILE)
        assert preset.liveliness == QosLiveliness.AUTOMATIC
        assert not preset.avoid_ros_namespace_conventions


def test_rclpy_profiles_match_rclpy_own() -> None:
    rclpy_qos = pytest.importorskip('rclpy.qos')
    from joint_observer.live.rclpy_types import qos_profile

    assert qos_profile(qos.SENSOR_DATA) == rclpy_qos.qos_profile_sensor_data
    assert qos_profile(qos.RELIABLE) == rclpy_qos.QoSProfile(depth=10)
    clock = rclpy_qos.QoSProfile(history=rclpy_qos.HistoryPolicy.KEEP_LAST, depth=1,
                                 reliability=rclpy_qos.ReliabilityPolicy.BEST_EFFORT)
    assert qos_profile(qos.CLOCK) == clock


def test_the_observer_queues_one_second_of_samples_within_its_bounds() -> None:
    pytest.importorskip('rclpy')
    from joint_observer.live.rclpy_types import qos_profile

    depths = {rate: qos_profile(qos.encoder_qos(rate)).depth
              for rate in (10.0, 100.0, 1000.0, 2500.5, 1e6)}
    assert depths == {10.0: 100, 100.0: 100, 1000.0: 1000, 2500.5: 2501, 1e6: 10_000}
    assert qos_profile(qos.encoder_qos(1000.0)).reliability == pytest.importorskip(
        'rclpy.qos').ReliabilityPolicy.BEST_EFFORT


def test_a_publishers_offered_profile_goes_into_the_bag_field_for_field() -> None:
    rclpy_qos = pytest.importorskip('rclpy.qos')
    from rclpy.duration import Duration
    from rosbags.interfaces import QosDurability, QosLiveliness, QosTime

    from joint_observer.live.recorder import bag_qos

    offered = rclpy_qos.QoSProfile(
        depth=3, durability=rclpy_qos.DurabilityPolicy.TRANSIENT_LOCAL,
        deadline=Duration(seconds=1, nanoseconds=5), lifespan=Duration(nanoseconds=2_500_000_000),
        liveliness=rclpy_qos.LivelinessPolicy.MANUAL_BY_TOPIC,
        liveliness_lease_duration=Duration(nanoseconds=2**63 - 1),
        avoid_ros_namespace_conventions=True)
    stored = bag_qos(offered)
    assert stored.depth == 3
    assert stored.durability == QosDurability.TRANSIENT_LOCAL
    assert (stored.deadline, stored.lifespan) == (QosTime(1, 5), QosTime(2, 500_000_000))
    assert stored.liveliness == QosLiveliness.MANUAL_BY_TOPIC
    assert stored.liveliness_lease_duration == RELIABLE_QOS.deadline  # infinite, as Jazzy's
    assert stored.avoid_ros_namespace_conventions is True
