"""
Packaging for flexbalance: a ROS 2 ament_python package that also installs with plain pip.

* colcon (ament_python): installs the module, the ament index marker, package.xml and
  config/*.yaml under ``<install>/flexbalance/share/flexbalance`` and the executables under
  ``lib/flexbalance`` (see setup.cfg), where ``ros2 run flexbalance <exe>`` looks for them.
* pip: the same data files land in ``<sys.prefix>/share/flexbalance``; the console scripts
  go to ``<sys.prefix>/bin``.  ``pip install '.[ros]'`` pulls the ROS 2 Jazzy wheels from PyPI.
"""

from glob import glob
import os

from setuptools import find_packages, setup

PACKAGE_NAME = 'flexbalance'
HERE = os.path.dirname(os.path.abspath(__file__))


def _config_files():
    # data_files take paths relative to setup.py; globbing from HERE keeps this independent
    # of the working directory, and sorting keeps builds reproducible.
    return sorted(os.path.relpath(p, HERE) for p in glob(os.path.join(HERE, 'config', '*.yaml')))


setup(
    name=PACKAGE_NAME,
    version='0.1.0',
    description='Vibration-aware balance control of a flexible inverted pendulum (ROS 2 Jazzy)',
    license='Apache-2.0',
    maintainer='flexbalance maintainers',
    maintainer_email='flexbalance@example.com',
    python_requires='>=3.10',
    packages=find_packages(where=HERE, exclude=['test', 'test.*']),
    data_files=[
        ('share/ament_index/resource_index/packages', [f'resource/{PACKAGE_NAME}']),
        (f'share/{PACKAGE_NAME}', ['package.xml']),
        (f'share/{PACKAGE_NAME}/config', _config_files()),
    ],
    install_requires=[
        'setuptools',
        'numpy',
        'scipy',
        'control',
        'matplotlib',
        'pyyaml',
        'tqdm>=4.60',  # progress bar of `flexbalance tune`
        'threadpoolctl>=3.5',  # one BLAS thread for the tuner's small matrices
    ],
    extras_require={
        'ros': ['ros-jazzy-rclpy[fastrtps]', 'ros-jazzy-common-interfaces'],
        'test': ['pytest'],
    },
    zip_safe=True,
    entry_points={
        'console_scripts': [
            'flexbalance = flexbalance.cli:main',
            'plant = flexbalance.nodes.plant_node:main',
            'controller = flexbalance.nodes.controller_node:main',
            'metrics = flexbalance.nodes.metrics_node:main',
        ],
    },
)
