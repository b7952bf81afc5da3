"""
Exclusive ROS 2 domain ids for the tests and benchmarks of one machine.

Two test suites on one machine (a developer's and CI's, or two CI runs) must never see each
other's nodes.  A domain id is leased by taking an exclusive ``flock`` on a file named after
it in a shared folder; the kernel drops the lock when the holder exits, however it exits, so a
crashed run leaks nothing.  Pure Python: no rclpy.
"""

import fcntl
import os
from pathlib import Path
import tempfile

LOCK_DIR = Path(tempfile.gettempdir()) / 'flexbalance-ros-domains'
# Fast DDS on Linux derives its UDP ports from the domain id; ids up to 101 keep every port
# below the ephemeral range (ROS 2 docs, "The ROS_DOMAIN_ID").  0 is every user's default.
DOMAIN_IDS = range(1, 102)


class DomainLease:
    """An exclusively held ROS 2 domain id; :meth:`release` (or exit) gives it back."""

    def __init__(self, domain_id: int, fd: int):
        self.domain_id = domain_id
        self._fd = fd

    def release(self) -> None:
        """Give the domain id back (idempotent)."""
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.release()


def lease_domain(avoid=()) -> DomainLease:
    """
    Lease the first ROS 2 domain id no other process (or lease of this one) holds.

    Parameters
    ----------
    avoid : collection of int
        Ids to take only when every other one is held (e.g. ids this run used before, whose
        late subprocesses may still be about).

    Raises
    ------
    RuntimeError
        If all of :data:`DOMAIN_IDS` are held.

    """
    LOCK_DIR.mkdir(mode=0o777, parents=True, exist_ok=True)
    preferred = [d for d in DOMAIN_IDS if d not in avoid] + [d for d in DOMAIN_IDS if d in avoid]
    for domain_id in preferred:
        fd = os.open(LOCK_DIR / f'{domain_id}.lock', os.O_RDWR | os.O_CREAT, 0o666)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            continue
        return DomainLease(domain_id, fd)
    raise RuntimeError(f'every ROS 2 domain id in {DOMAIN_IDS} is held by another process')
