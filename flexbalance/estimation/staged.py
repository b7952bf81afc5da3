"""Analysis split into stages: a generator job advanced one stage per call, between samples."""


class StagedWork:
    """
    Base of the trackers whose frame analysis runs one stage at a time.

    A subclass sets ``self._job`` to a generator (``None`` when idle); each ``yield`` ends a
    stage, so the sample loop bounds the work it does per sample.
    """

    _job = None

    def work(self) -> bool:
        """Run one stage of pending frame analysis; True if a stage ran."""
        job = self._job
        if job is None:
            return False
        try:
            next(job)
        except StopIteration:
            self._job = None
        return True
