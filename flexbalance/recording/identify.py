"""
``flexbalance identify BAG``: the plant model from a robot's (or the simulator's) recording.

The bag's ``imu`` is decoded with the controller's own decoder (mounting, NED options), the
``command`` (total commanded torque, excitation included) and, when recorded, the
``excitation`` are put on the IMU samples as the nodes apply them (:mod:`.run`); the
identification itself is :func:`flexbalance.analysis.plant_identification.identify_plant`.
Outputs: ``plant.yaml`` (the layout of config/plant.yaml), ``identify.json``, ``identify.png``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
import time

import numpy as np
import yaml

from .analyze import FALL_ANGLE_RAD
from .bag import BagError
from .run import align, load_run, TopicNames
from ..analysis.plant_identification import (
    IdentificationRefused,
    identify_plant,
    IdentifySettings,
)
from ..analysis.plant_intervals import not_identified_entries
from ..files import write_atomic, write_json_atomic
from ..imu.frames import ImuMounting
from ..topics import held

MISSING_MAX_FRACTION = 0.005  # IMU samples missing (gaps) beyond this fraction: refused


@dataclass(frozen=True)
class IdentifyOptions:
    """
    How to read the bag.

    Attributes
    ----------
    topics : TopicNames
        ``imu`` and ``command`` are required; ``excitation`` is used when present.
    plane : {'frontal', 'sagittal'}
    mounting : dict
        Extra :meth:`ImuMounting.for_plane` arguments (axis, sign, up_axis, remove_gravity).
    settings : IdentifySettings

    """

    topics: TopicNames = TopicNames(required=frozenset({'imu', 'command'}))
    plane: str = 'frontal'
    mounting: dict = field(default_factory=dict)
    settings: IdentifySettings = IdentifySettings(fall_angle_rad=FALL_ANGLE_RAD)


def recorded_series(path, options: IdentifyOptions, prior):
    """
    Return ``(y, u, excitation or None, dt, run)`` of the bag on its IMU samples.

    Raises
    ------
    BagError
        Unreadable bag, missing topic, wrong type.
    IdentificationRefused
        IMU samples missing beyond :data:`MISSING_MAX_FRACTION`, or no command answering them.

    """
    mounting = ImuMounting.for_plane(
        options.plane, length=prior.length, gravity=prior.gravity, **options.mounting
    )
    run = load_run(path, options.topics, mounting, options.plane)
    samples = align(run)
    n = len(samples.t)
    if n < 2:
        raise IdentificationRefused(f'{path}: too short: {n} IMU sample(s)')
    missing = sum(g['missing_samples'] for g in samples.gaps)
    if missing > MISSING_MAX_FRACTION * n:
        raise IdentificationRefused(
            f'{path}: {missing} IMU samples are missing in {len(samples.gaps)} gaps '
            f'(at most {100 * MISSING_MAX_FRACTION:g} %); record without dropped samples '
            f'(a quieter host, the recorder at lower priority)'
        )
    if not np.mean(samples.answered) > 0.99:
        raise IdentificationRefused(
            f'{path}: only {100 * np.mean(samples.answered):.1f} % of the IMU samples have a '
            f'command with their stamp; the command must carry the stamp of the sample it '
            f'answers (as the controller node publishes it)'
        )
    y, u = samples.y, samples.u
    if samples.gaps:  # few: put the record on a uniform grid
        grid = samples.stamp_ns[0] + np.arange(
            int(round((samples.stamp_ns[-1] - samples.stamp_ns[0]) * 1e-9 / samples.dt)) + 1
        ) * int(round(samples.dt * 1e9))
        y = np.column_stack([np.interp(grid, samples.stamp_ns, y[:, i]) for i in range(3)])
        u = held(grid, samples.stamp_ns, u[:, None], [0.0])[:, 0]
        stamps = grid
    else:
        stamps = samples.stamp_ns
    exc_stream = run.streams.get('excitation')
    excitation = None
    if exc_stream is not None and len(exc_stream.stamp_ns):
        excitation = held(stamps, exc_stream.stamp_ns, exc_stream.values, [0.0])[:, 0]
    return y, u, excitation, samples.dt, run


def identify_bag(path, out_dir, prior, options: IdentifyOptions = IdentifyOptions(),
                 figures: bool = True) -> dict:
    """
    Identify the plant from the bag at ``path`` and write the outputs to ``out_dir``.

    Parameters
    ----------
    path : path-like
        rosbag2 directory or a ``.mcap`` / ``.db3`` file.
    out_dir : path-like
        Receives ``plant.yaml``, ``identify.json`` and (``figures``) ``identify.png``.
    prior : PlantParameters
        The fit's start and the source of the fields the data do not determine.
    options : IdentifyOptions
        Topics, plane, IMU mounting, identification settings.
    figures : bool
        Also draw ``identify.png``.

    Returns
    -------
    dict
        The content of ``identify.json``.

    Raises
    ------
    BagError, IdentificationRefused
        With the reason (and, for a refusal, what to record instead).

    """
    started = time.perf_counter()
    y, u, excitation, dt, run = recorded_series(path, options, prior)
    result = identify_plant(y, u, dt, prior, excitation, options.settings)
    band = result.fit['excitation_band_hz']
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    missing = not_identified_entries(result.parameters)
    header = (
        f'# Identified by `flexbalance identify` from {path}.\n'
        f'# Fields taken from the prior, not the data: {", ".join(result.fixed)}.\n'
        f'# Not identified (the data do not determine them; identify.json warns): '
        f'{", ".join(missing) or "none"}.\n'
    )
    body = yaml.safe_dump({'plant': {'ros__parameters': result.plant.to_dict()}},
                          sort_keys=False, allow_unicode=True)
    write_atomic(out / 'plant.yaml', header + body)
    summary = result.as_dict()
    summary['wall_time_s'] = time.perf_counter() - started
    summary.update(bag=str(path), used_topics=run.used,
                   excitation_band_hz=list(band) if band else None)
    write_json_atomic(out / 'identify.json', summary)
    if figures:
        from .figures import plot_plant_identification  # matplotlib only when drawing

        plot_plant_identification(result, dt, out / 'identify.png')
    return summary


__all__ = ['BagError', 'IdentificationRefused', 'IdentifyOptions', 'identify_bag']
