"""
The IMU in the package's terms (pure math, no ROS).

:mod:`.frames` — REP-145 message geometry: encode/decode ``(φ_m, φ̇_m, a_m)`` for a mounting;
:mod:`.decoder` — what real drivers publish (field availability, NED frames, mounting
rotation) decoded into an :class:`~.decoder.ImuSample`; :mod:`.tilt` — the tilt estimator for an
IMU that publishes no orientation.
"""
