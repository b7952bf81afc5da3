"""`flexbalance identify BAG` and `simulate --scenario identify --bag`: outputs and refusals."""

import json
import math

from flexbalance.cli import main
from flexbalance.imu.frames import encode_vectors, ImuMounting
from flexbalance.model import nominal_parameters, PlantParameters
from flexbalance.schemes import make_scheme
from flexbalance.simulation import simulate
from flexbalance.simulation.excitation import Excitation, ExcitationSettings, ExcitedScheme
import numpy as np
import pytest
from rosbags.rosbag2 import Writer
from rosbags.typesys import get_typestore, Stores

NOMINAL = nominal_parameters()
DT = NOMINAL.sample_period


def _write_with_rosbags_alone(path, y, u, excitation, start_ns=1_700_000_000_000_000_000):
    """Write a bag as any ROS 2 recorder does: rosbags' Writer and Jazzy types only."""
    store = get_typestore(Stores.ROS2_JAZZY)
    T = store.types
    mounting = ImuMounting.for_plane('frontal', length=NOMINAL.length, gravity=NOMINAL.gravity)
    dt_ns = int(round(DT * 1e9))

    def header(ns):
        return T['std_msgs/msg/Header'](
            stamp=T['builtin_interfaces/msg/Time'](sec=ns // 10**9, nanosec=ns % 10**9),
            frame_id='imu_link')

    def vec(v):
        return T['geometry_msgs/msg/Vector3'](x=float(v[0]), y=float(v[1]), z=float(v[2]))

    def wrench(ns, torque):  # frontal plane: torque about x
        return T['geometry_msgs/msg/WrenchStamped'](
            header=header(ns),
            wrench=T['geometry_msgs/msg/Wrench'](force=vec((0, 0, 0)), torque=vec((torque, 0, 0))))

    zeros = np.zeros(9)
    with Writer(path, version=9) as bag:
        imu = bag.add_connection('/imu', 'sensor_msgs/msg/Imu', typestore=store)
        cmd = bag.add_connection('/command', 'geometry_msgs/msg/WrenchStamped', typestore=store)
        exc = bag.add_connection('/excitation', 'geometry_msgs/msg/WrenchStamped',
                                 typestore=store)
        for k in range(len(u)):
            ns = start_ns + k * dt_ns
            q, w, f = encode_vectors(*y[k], mounting)
            msg = T['sensor_msgs/msg/Imu'](
                header=header(ns),
                orientation=T['geometry_msgs/msg/Quaternion'](w=q[0], x=q[1], y=q[2], z=q[3]),
                orientation_covariance=zeros, angular_velocity=vec(w),
                angular_velocity_covariance=zeros, linear_acceleration=vec(f),
                linear_acceleration_covariance=zeros)
            bag.write(imu, ns, store.serialize_cdr(msg, 'sensor_msgs/msg/Imu'))
            bag.write(cmd, ns + 200_000, store.serialize_cdr(
                wrench(ns, u[k]), 'geometry_msgs/msg/WrenchStamped'))
            bag.write(exc, ns + 200_000, store.serialize_cdr(
                wrench(ns, excitation[k]), 'geometry_msgs/msg/WrenchStamped'))


def _record(duration_s, rms_nm=3.0, seed=0):
    settings = ExcitationSettings(enabled=True, duration_s=duration_s, rms_nm=rms_nm)
    exc = Excitation(settings, NOMINAL.torque_max, DT)
    n = exc.n_samples + 200
    scheme = ExcitedScheme(make_scheme('pd_plus', NOMINAL), exc, NOMINAL.torque_max)
    res = simulate(NOMINAL, scheme, n_samples=n, seed=seed)
    return res.y, res.u, np.array([exc.at(k) for k in range(n)])


def test_a_bag_written_with_rosbags_alone_is_identified(tmp_path, capsys):
    y, u, e = _record(21.0)
    _write_with_rosbags_alone(tmp_path / 'bag', y, u, e)
    out = tmp_path / 'out'
    assert main(['identify', str(tmp_path / 'bag'), '--out', str(out), '--no-figures']) == 0
    summary = json.loads((out / 'identify.json').read_text())
    assert summary['fit']['method'] == 'indirect'
    assert set(summary['parameters']) >= {'resonance_freqs_hz', 'length', 'mass',
                                          'inertia_cog', 'actuator_time_constant'}
    assert 'gravity' in summary['fixed']
    plant = PlantParameters.from_yaml(out / 'plant.yaml')  # the format of config/plant.yaml
    # the nominal plant back from half the recommended recording, the first mode to 1 %
    assert plant.resonance_freqs_hz[0] == pytest.approx(NOMINAL.resonance_freqs_hz[0], rel=0.01)
    assert plant.length == pytest.approx(NOMINAL.length, rel=0.03)
    assert 'wrote' in capsys.readouterr().out


def test_a_bag_without_excitation_is_refused_with_what_to_record(tmp_path, capsys):
    y, u, e = _record(21.0, rms_nm=1e-9)
    _write_with_rosbags_alone(tmp_path / 'bag', y, u, np.zeros_like(e))
    assert main(['identify', str(tmp_path / 'bag'), '--out', str(tmp_path / 'out')]) == 2
    err = capsys.readouterr().err
    assert 'too little excitation' in err and 'excitation.enabled: true' in err
    assert not (tmp_path / 'out' / 'plant.yaml').exists()


@pytest.mark.slow
def test_simulate_identify_bag_then_identify_round_trip(tmp_path):
    bag, out = tmp_path / 'bag', tmp_path / 'out'
    # a little over the shortest excitation identify accepts: the 3 % below needs no more
    assert main(['simulate', '--scenario', 'identify', '--bag', str(bag), '--quiet',
                 '--excitation-duration-s', '22']) == 0
    assert main(['identify', str(bag), '--out', str(out)]) == 0
    assert (out / 'identify.png').stat().st_size > 0
    summary = json.loads((out / 'identify.json').read_text())
    assert summary['wall_time_s'] > 0  # reported; its goal is a benchmark's (docs/BENCHMARKS.md)
    plant = PlantParameters.from_yaml(out / 'plant.yaml')
    for got, want in zip(plant.resonance_freqs_hz, NOMINAL.resonance_freqs_hz):
        assert got == pytest.approx(want, rel=0.03)
    assert math.isfinite(summary['fit']['vaf_pct']['a_m'])
