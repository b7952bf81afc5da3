"""The warning rate limiter (pure): each kind at most once per period, nothing silently lost."""

from flexbalance.runtime.log_limiter import LogLimiter, message_kind


class FakeClock:
    def __init__(self):
        self.t = 0.0

    def __call__(self):
        return self.t


def test_messages_differing_only_in_numbers_are_one_kind():
    assert message_kind('IMU rate 480.2 Hz below 50% of nominal 1000 Hz') == message_kind(
        'IMU rate 12 Hz below 50% of nominal 1000 Hz'
    )
    assert message_kind('IMU rate 480.2 Hz below 50%') != message_kind('IMU rate back to 990 Hz')


def test_a_flapping_pair_is_logged_once_per_period_with_the_count():
    clock = FakeClock()
    limit = LogLimiter(10.0, clock)
    logged = []
    for i in range(30):  # 30 below/back pairs in 3 s: dozens a minute without the limiter
        clock.t = 0.1 * i
        for text in (f'IMU rate {400 + i} Hz below 50%', f'IMU rate back to {900 + i} Hz'):
            line = limit(text)
            if line is not None:
                logged.append(line)
    assert logged == ['IMU rate 400 Hz below 50%', 'IMU rate back to 900 Hz']
    assert limit.suppressed == 58
    assert limit.flush() == []  # the period is not over yet
    clock.t = 10.0
    report = limit.flush()
    # each kind once, its latest text and how many were held back, in the order they last came
    assert report == [
        'IMU rate 429 Hz below 50% (latest of 29 like it suppressed in the last 10 s)',
        'IMU rate back to 929 Hz (latest of 29 like it suppressed in the last 10 s)',
    ]
    assert limit.suppressed == 0 and limit.flush() == []


def test_after_the_period_a_message_passes_with_the_count_of_those_held_back():
    clock = FakeClock()
    limit = LogLimiter(5.0, clock)
    assert limit('rejected IMU sample (1 so far): stamp 3 ns is older') is not None
    for k in range(2, 6):
        clock.t = 0.5 * k
        assert limit(f'rejected IMU sample ({k} so far): stamp {k} ns is older') is None
    clock.t = 5.0
    line = limit('rejected IMU sample (6 so far): stamp 9 ns is older')
    assert line.endswith('(4 more like it suppressed in the last 5 s)')
    assert limit('IMU timeout: no valid sample for 0.1 s') is not None  # another kind passes
