"""Install joint_observer with setuptools, as ament_python does under colcon."""

from __future__ import annotations

from glob import glob
from pathlib import Path

from setuptools import find_packages, setup

PACKAGE = 'joint_observer'


def bag_data_files() -> list[tuple[str, list[str]]]:
    """Install every recorded bag under share/joint_observer/bags/<name>/."""
    entries = []
    for bag in sorted(Path('bags').glob('*/metadata.yaml')):
        files = sorted(str(f) for f in bag.parent.iterdir() if f.is_file())
        entries.append((f'share/{PACKAGE}/bags/{bag.parent.name}', files))
    return entries


setup(
    name=PACKAGE,
    version='0.1.0',
    packages=find_packages(exclude=['test', 'test.*', 'bench', 'bench.*']),
    data_files=[
        ('share/ament_index/resource_index/packages', [f'resource/{PACKAGE}']),
        (f'share/{PACKAGE}', ['package.xml']),
        (f'share/{PACKAGE}/config', glob('config/*.yaml')),
        (f'share/{PACKAGE}/config/scenarios', glob('config/scenarios/*.yaml')),
        (f'share/{PACKAGE}/launch', sorted(glob('launch/*.launch.py'))),
        *bag_data_files(),
    ],
    # package.xml's exec_depends that pip can install, by their pip names (the ROS packages
    # come with the ROS install or the ros-jazzy-* wheels of requirements.txt); checked by
    # test/test_packaging.py
    install_requires=['numpy', 'scipy', 'PyYAML', 'matplotlib', 'numba', 'rosbags', 'mcap',
                      'mcap-ros2-support'],
    # a fleet of bags on a dask cluster (package.xml names them in a comment: no rosdep key)
    extras_require={'fleet': ['dask', 'distributed']},
    zip_safe=True,
    maintainer='joint_observer developers',
    maintainer_email='joint-observer@example.org',
    description='Joint position and velocity estimation from noisy encoders, and '
                'observer-based state feedback, for ROS 2 Jazzy.',
    license='Apache-2.0',
    tests_require=['pytest'],
    entry_points={
        'console_scripts': [
            'sim_joint = joint_observer.nodes.sim_joint:main',
            'observer = joint_observer.nodes.observer:main',
            'controller = joint_observer.nodes.controller:main',
            'loop = joint_observer.nodes.loop:main',
            'velocity_filler = joint_observer.nodes.velocity_filler:main',
            'joint-observer = joint_observer.cli:main',
        ],
    },
)
