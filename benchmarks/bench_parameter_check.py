"""
Cost of the stability check a parameter change runs (goal: well within a parameter service).

* the check alone (:func:`flexbalance.tuning.stability.stability_margins`) on every preset of
  every scheme: median and worst, ms;
* ``/controller/set_parameters`` round trips over DDS (in-process nodes), side by side in one
  run: a gain change (design, state bound and check), the same with the check left out (the
  check's share), and a ``timeout`` change (no scheme built), ms.

    PYTHONPATH=. .venv/bin/python benchmarks/bench_parameter_check.py --calls 40
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import time

from flexbalance.model.parameters import nominal_parameters
from flexbalance.schemes.registry import scheme_class, scheme_names
from flexbalance.tuning.stability import stability_margins
from tools.ros_domain import lease_domain


def check_times(repeats=3):
    plant = nominal_parameters()
    times = []
    for name in scheme_names():
        cls = scheme_class(name)
        for preset in cls.presets:
            scheme = cls(plant, cls.preset_parameters(preset))
            for _ in range(repeats):
                start = time.perf_counter()
                stability_margins(scheme)
                times.append((time.perf_counter() - start) * 1e3)
    return times


def service_times(calls):
    from flexbalance.nodes import controller_settings
    from flexbalance.nodes.inprocess import InProcessLoop
    from rclpy.parameter import Parameter

    checked = controller_settings.check_stable_with_margin
    out = {'gain': [], 'gain_unchecked': [], 'timeout': []}
    with InProcessLoop('pd_plus', n_samples=100) as loop:  # lockstep: the loop waits
        loop.set_parameters([Parameter('timeout', value=0.1)])  # the service ready, warm
        for k in range(calls):
            for kind, param in (
                ('gain', Parameter('pd_plus.k_p', value=1250.0 + (k % 2))),
                ('gain_unchecked', Parameter('pd_plus.k_p', value=1250.0 + (k % 2))),
                ('timeout', Parameter('timeout', value=0.1 + 0.001 * (k % 2))),
            ):
                controller_settings.check_stable_with_margin = (
                    (lambda scheme: None) if kind == 'gain_unchecked' else checked
                )
                start = time.perf_counter()
                (result,) = loop.set_parameters([param])
                out[kind].append((time.perf_counter() - start) * 1e3)
                assert result.successful, result.reason
    controller_settings.check_stable_with_margin = checked
    return out


def summary(values):
    return {'median_ms': round(statistics.median(values), 2), 'max_ms': round(max(values), 2)}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--calls', type=int, default=40)
    args = parser.parse_args(argv)
    report = {'check_alone': summary(check_times())}
    with lease_domain() as lease:
        os.environ['ROS_DOMAIN_ID'] = str(lease.domain_id)
        report.update({k: summary(v) for k, v in service_times(args.calls).items()})
    report['load'] = os.getloadavg()
    print(json.dumps(report, indent=1))
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
