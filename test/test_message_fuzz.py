"""
A seeded differential fuzz of the raw readers against ``rclpy.serialization``.

For any bytes, :class:`ImuReader` and :class:`CommandReader` return exactly the fields that
``deserialize_message`` gives (the frame id, the stamp, every float bit for bit, NaN payloads
included), or raise :class:`UndecodableMessage` where rclpy cannot deserialise the bytes.  The
messages are built here from random fields (frame ids of every length 0..300 and some up to
10 kB, of ASCII, other UTF-8 and invalid UTF-8; NaN, infinities, denormals; random stamps and
padding), some by rclpy's own serializer, then mutated: truncated, bit-flipped, re-headed, the
frame id's length changed, a NUL put in or taken out, garbage or the DDS zero padding appended.
The serialisers (:class:`SerializedCommand`, :class:`SerializedImu`) are checked the same way:
their bytes deserialise to the message they stand for, or their construction refuses it.

The fuzz's size is set by what it must cover, not by a count: what a reader does depends on the
encapsulation, the frame id's length field against the bytes there are, where its NUL is, the
padding before the float64 (the length modulo 8), where the payload ends and whether the frame
id is the one the reader kept from the last message.  So every frame-id length 0..300 is built
from each kind of text, here and by rclpy, and each such message is put through every kind of
mutation (the mutations keep its frame id, the next message brings a new one); a message of
each padding (lengths 0..15) is cut at every byte, which ends it inside or at the boundary of
every field; then random messages and mutations for the combinations.  The million-message
run of the same generator is a benchmark (``benchmarks/bench_message_fuzz.py``,
docs/BENCHMARKS.md).
"""

import gc
import random
import struct
import tracemalloc

import pytest

rclpy = pytest.importorskip('rclpy')

from builtin_interfaces.msg import Time  # noqa: E402, I100
from flexbalance.nodes import messages  # noqa: E402
from flexbalance.nodes.messages import (  # noqa: E402
    CommandReader,
    ImuReader,
    SerializedCommand,
    SerializedImu,
    UndecodableMessage,
)
from geometry_msgs.msg import WrenchStamped  # noqa: E402
from rclpy.serialization import deserialize_message, serialize_message  # noqa: E402
from sensor_msgs.msg import Imu  # noqa: E402

RANDOM_CASES = 10_000  # per reader, after the systematic cases: for the combinations
FRAME_ID_LENGTHS = range(301)  # every one is built, from each text kind, and mutated each way
PADDINGS = range(16)  # frame-id lengths of every padding before the float64, twice
MUTATIONS = range(10)  # the kinds of mutate()
IMU_DOUBLES = 4 + 9 + 3 + 9 + 3 + 9  # sensor_msgs/Imu after its header
WRENCH_DOUBLES = 6

SPECIAL_DOUBLES = [
    struct.unpack('<d', struct.pack('<Q', bits))[0]
    for bits in (
        0x7FF8_0000_0000_0000,  # quiet NaN
        0xFFF8_0000_0000_0000,  # negative quiet NaN
        0x7FF0_0000_0000_0001,  # signalling NaN
        0x7FF4_DEAD_BEEF_0001,  # signalling NaN with a payload
        0xFFFF_FFFF_FFFF_FFFF,  # NaN, every bit set
        0x7FF0_0000_0000_0000,  # +inf
        0xFFF0_0000_0000_0000,  # -inf
        0x0000_0000_0000_0001,  # smallest denormal
        0x000F_FFFF_FFFF_FFFF,  # largest denormal
        0x8000_0000_0000_0001,  # negative denormal
        0x8000_0000_0000_0000,  # -0.0
        0x7FEF_FFFF_FFFF_FFFF,  # largest finite
    )
] + [0.0, 1.0, -120.0, 9.81, 1e-300]
# the first bytes of a payload: rclpy's kinds of encapsulation and some it refuses
ENCAPSULATIONS = [bytes([0, kind]) for kind in range(12)] + [b'\x01\x01', b'\xff\xff', b'\x00\x11']


class Pools:
    """Text for frame ids, cut from long pre-made strings (fast: a slice per case)."""

    def __init__(self, rng):
        printable = bytes(range(0x21, 0x7F))
        self.ascii = bytes(rng.choice(printable) for _ in range(12_000))
        chars = 'abcxyz_/ü€λ😀\u2028\ufffd'  # 1- to 4-byte UTF-8
        self.utf8 = ''.join(rng.choice(chars) for _ in range(12_000)).encode()
        self.binary = bytes(rng.choice(range(1, 256)) for _ in range(12_000))  # no NUL

    def text(self, rng, n=None, pool=None) -> bytes:
        """
        Return the text of a frame id, no NUL, of ``n`` bytes from ``pool`` (random if None).

        Random lengths are mostly 0..300 bytes, some up to 10 kB.
        """
        if n is None:
            n = rng.randrange(301) if rng.random() < 0.98 else rng.randrange(301, 10_001)
        pool = pool or rng.choice((self.ascii, self.ascii, self.utf8, self.binary))
        at = rng.randrange(len(pool) - n)
        return pool[at:at + n]


def random_doubles(rng, n) -> bytearray:
    """Return ``n`` float64 of random bits, some replaced by NaN, ±inf, denormals, ±0."""
    body = bytearray(rng.randbytes(8 * n))
    for _ in range(rng.choice((0, 0, 1, 3, n))):
        struct.pack_into('<d', body, 8 * rng.randrange(n), rng.choice(SPECIAL_DOUBLES))
    return body


def valid_message(rng, pools, n_doubles, msg_type, text=None, by_rclpy=None) -> bytes:
    """
    Return a well-formed serialised message with random fields (built here or by rclpy).

    ``text`` is the frame id's (random if None); ``by_rclpy`` says who serialises it (if None,
    rclpy does for one in twenty whose text it can take).
    """
    text = pools.text(rng) if text is None else text
    sec, nanosec = rng.getrandbits(32) - 2**31, rng.getrandbits(32)
    body = random_doubles(rng, n_doubles)
    if by_rclpy is None:
        by_rclpy = rng.random() < 0.05 and b'\xff' not in text and len(text) < 2000
    if by_rclpy:
        msg = msg_type()  # rclpy's own serialisation: its padding bytes are its own
        msg.header.stamp = Time(sec=sec, nanosec=nanosec % 1_000_000_000)
        msg.header.frame_id = text.decode('utf-8', 'replace').replace('\ufffd', '?')
        values = struct.unpack(f'<{n_doubles}d', body)
        if msg_type is Imu:
            o, w, a = msg.orientation, msg.angular_velocity, msg.linear_acceleration
            (o.x, o.y, o.z, o.w), (w.x, w.y, w.z), (a.x, a.y, a.z) = (
                values[0:4], values[13:16], values[25:28]
            )
            msg.orientation_covariance = values[4:13]
            msg.angular_velocity_covariance = values[16:25]
            msg.linear_acceleration_covariance = values[28:37]
        else:
            force, torque = msg.wrench.force, msg.wrench.torque
            force.x, force.y, force.z, torque.x, torque.y, torque.z = values
        return serialize_message(msg)
    head = bytes(ENCAPSULATIONS[1]) + (rng.randbytes(2) if rng.random() < 0.2 else bytes(2))
    if text or rng.random() < 0.7:
        string = struct.pack('<I', len(text) + 1) + text + b'\0'
    else:
        string = struct.pack('<I', 0)  # an empty string without its NUL: CDR allows it
    end = 4 + 8 + len(string)
    pad_length = (4 - end) % 8  # float64 aligned to 8 after the encapsulation header
    pad = rng.randbytes(pad_length) if rng.random() < 0.5 else bytes(pad_length)
    data = head + struct.pack('<iI', sec, nanosec) + string + pad + body
    if rng.random() < 0.3:
        data += bytes(-len(data) % 4)  # DDS pads a payload to a multiple of 4
    return data


def mutate(rng, data: bytes, kind=None) -> bytes:
    """Return ``data`` changed in one of the ways a hostile or broken publisher would."""
    data = bytearray(data)
    kind = rng.randrange(len(MUTATIONS)) if kind is None else kind
    if kind == 0 and data:  # truncated
        del data[rng.randrange(len(data)):]
    elif kind == 1 and data:  # bits flipped, mostly in the header
        for _ in range(rng.randint(1, 4)):
            at = rng.randrange(min(len(data), 32) if rng.random() < 0.7 else len(data))
            data[at] ^= 1 << rng.randrange(8)
    elif kind == 2:  # re-headed
        data[:4] = rng.choice(ENCAPSULATIONS) + rng.choice((bytes(2), rng.randbytes(2)))
    elif kind == 3 and len(data) >= 16:  # the frame id's length changed
        (length,) = struct.unpack_from('<I', data, 12)
        length = rng.choice((
            length + rng.randint(-9, 9), rng.getrandbits(32), 0, 1, 0xFFFF_FFFF, len(data),
            len(data) - 16 + rng.randint(-9, 9),
        )) % 2**32
        struct.pack_into('<I', data, 12, length)
    elif kind == 4 and len(data) >= 18:  # a NUL inside the frame id
        (length,) = struct.unpack_from('<I', data, 12)
        data[16 + rng.randrange(max(1, min(length, len(data) - 16)))] = 0
    elif kind == 5 and len(data) >= 17:  # the NUL taken out
        (length,) = struct.unpack_from('<I', data, 12)
        if 0 < length <= len(data) - 16:
            data[16 + length - 1] = rng.randrange(1, 256)
    elif kind == 6:  # garbage appended
        data += rng.randbytes(rng.randint(1, 64))
    elif kind == 7:  # zero padding to a multiple of 4
        data += bytes(-len(data) % 4 or 4)
    elif kind == 8:  # anything at all, behind a good header or not
        head = rng.choice((b'', b'\x00\x01\x00\x00'))
        data = bytearray(head + rng.randbytes(rng.randrange(120)))
    else:  # several of the above
        for _ in range(rng.randint(2, 3)):
            data = bytearray(mutate(rng, bytes(data)))
    return bytes(data)


def _bits(values) -> bytes:
    """Return float64 values as their bytes: equality that tells NaNs and ±0 apart."""
    return struct.pack(f'<{len(values)}d', *values)


def imu_expected(msg) -> tuple:
    """Return what ImuReader.sample must give for rclpy's ``msg``."""
    o, w, a = msg.orientation, msg.angular_velocity, msg.linear_acceleration
    return (msg.header.stamp.sec, msg.header.stamp.nanosec, msg.header.frame_id,
            (o.w, o.x, o.y, o.z), (w.x, w.y, w.z), (a.x, a.y, a.z),
            msg.orientation_covariance[0], msg.angular_velocity_covariance[0])


def imu_same(expected, got) -> bool:
    """Return True if a sample equals rclpy's, frame id and stamp equal, floats bit for bit."""
    if type(got) is not tuple or len(got) != 8 or got[:3] != expected[:3]:
        return False
    if type(got[2]) is not str or any(type(v) is not int for v in got[:2]):
        return False
    floats = [*got[3], *got[4], *got[5], *got[6:]]
    return (all(type(v) is float for v in floats)
            and _bits(floats) == _bits([*expected[3], *expected[4], *expected[5], *expected[6:]]))


def command_expected(msg, axis) -> tuple:
    """Return what CommandReader.read must give for rclpy's ``msg``."""
    return (msg.header.stamp.sec, msg.header.stamp.nanosec, msg.header.frame_id,
            getattr(msg.wrench.torque, axis))


def command_same(expected, got) -> bool:
    """Return True if a command equals rclpy's, frame id and stamp equal, torque bit for bit."""
    return (type(got) is tuple and len(got) == 4 and got[:3] == expected[:3]
            and type(got[2]) is str and all(type(v) is int for v in got[:2])
            and type(got[3]) is float and _bits(got[3:]) == _bits(expected[3:]))


class Fuzz:
    """Run cases against rclpy, count them, the differences and the paths the readers took."""

    def __init__(self, monkeypatch):
        self.cases = self.reads = self.differences = self.undecodable = self.deferred = 0
        self.examples = []
        deserialize = messages.deserialize

        def counted(data, msg_type):
            self.deferred += 1
            return deserialize(data, msg_type)

        monkeypatch.setattr(messages, 'deserialize', counted)

    def check(self, data, msg_type, readers):
        """Compare each ``(read, expected, same)`` of ``readers`` with rclpy on ``data``."""
        self.cases += 1
        try:
            msg = deserialize_message(data, msg_type)
        except Exception:
            msg = None
            self.undecodable += 1
        for read, expected, same in readers:
            self.reads += 1
            try:
                got = read(data)
            except UndecodableMessage as exc:
                got = exc
            except Exception as exc:  # a difference: only UndecodableMessage may escape
                got = exc
            if msg is None:
                ok = type(got) is UndecodableMessage
            else:
                ok = not isinstance(got, Exception) and same(expected(msg), got)
            if not ok:
                self.differences += 1
                if len(self.examples) < 5:
                    self.examples.append((data.hex()[:160], msg and expected(msg), got))

    def report(self, name):
        fast = self.reads - self.deferred
        print(f'\n{name}: {self.cases} cases, {self.differences} differences '
              f'({self.undecodable} undecodable by rclpy; of {self.reads} reads {fast} from the '
              f'bytes, {self.deferred} deferred to rclpy)')
        assert self.differences == 0, self.examples
        # the fuzz reaches both paths and both outcomes
        assert min(self.undecodable, fast, self.cases - self.undecodable) > self.cases // 20


def systematic_messages(rng, pools, n_doubles, msg_type):
    """
    Yield the cases the fuzz must cover (the module's docstring): every frame-id length.

    Each length from each kind of text (ASCII by rclpy and built here, other UTF-8, invalid
    UTF-8), unchanged and through every mutation; a message of each padding cut at every byte.
    """
    kinds = ((pools.ascii, True), (pools.ascii, False), (pools.utf8, False),
             (pools.binary, False))
    for length in FRAME_ID_LENGTHS:
        for pool, by_rclpy in kinds:
            text = pools.text(rng, length, pool)
            data = valid_message(rng, pools, n_doubles, msg_type, text, by_rclpy)
            yield data
            for kind in MUTATIONS:
                yield mutate(rng, data, kind)
    for length in PADDINGS:
        data = valid_message(rng, pools, n_doubles, msg_type, pools.text(rng, length))
        for end in range(len(data)):
            yield data[:end]


def random_messages(rng, pools, n_doubles, msg_type, cases):
    """Yield at least ``cases`` random messages, each followed by 0..3 mutations of it."""
    produced = 0
    while produced < cases:
        data = valid_message(rng, pools, n_doubles, msg_type)
        yield data
        produced += 1
        for _ in range(rng.randint(0, 3)):  # drawn after the caller's draws for ``data``
            yield mutate(rng, data)
            produced += 1


def run_imu(seed, random_cases, monkeypatch, systematic=True):
    """Fuzz ImuReader: the systematic cases (if asked), then ``random_cases`` random ones."""
    rng = random.Random(seed)
    pools = Pools(rng)
    fuzz = Fuzz(monkeypatch)
    reader = ImuReader()
    readers = [(reader.sample, imu_expected, imu_same)]
    if systematic:
        for data in systematic_messages(rng, pools, IMU_DOUBLES, Imu):
            fuzz.check(data, Imu, readers)
    for data in random_messages(rng, pools, IMU_DOUBLES, Imu, random_cases):
        fuzz.check(data, Imu, readers)
    fuzz.report(f'ImuReader, seed {seed}')
    return fuzz


def run_command(seed, random_cases, monkeypatch, systematic=True):
    """Fuzz CommandReader of both planes: systematic cases on both, random ones on either."""
    rng = random.Random(seed)
    pools = Pools(rng)
    fuzz = Fuzz(monkeypatch)
    readers = []
    for plane, axis in (('frontal', 'x'), ('sagittal', 'y')):
        readers.append((CommandReader(plane).read,
                        lambda msg, axis=axis: command_expected(msg, axis), command_same))
    if systematic:
        for data in systematic_messages(rng, pools, WRENCH_DOUBLES, WrenchStamped):
            fuzz.check(data, WrenchStamped, readers)
    for data in random_messages(rng, pools, WRENCH_DOUBLES, WrenchStamped, random_cases):
        fuzz.check(data, WrenchStamped, [rng.choice(readers)])
    fuzz.report(f'CommandReader (either plane), seed {seed}')
    return fuzz


def test_imu_reader_equals_rclpy_on_fuzzed_bytes(monkeypatch):
    run_imu(24, RANDOM_CASES, monkeypatch)


def test_command_reader_equals_rclpy_on_fuzzed_bytes(monkeypatch):
    run_command(24, RANDOM_CASES, monkeypatch)


def test_known_hostile_payloads_read_as_rclpy_reads_them():
    """The cases seen: a short payload, a frame id without its NUL, a NUL inside, bad UTF-8."""
    def command(text, length=None):
        length = len(text) if length is None else length
        head = b'\x00\x01\x00\x00' + struct.pack('<iII', 7, 8, length) + text
        return head + bytes((4 - len(head)) % 8) + struct.pack('<6d', 0, 0, 0, -3.5, 2.5, 0)

    reader = CommandReader('frontal')
    with pytest.raises(UndecodableMessage):
        reader.read(bytes.fromhex('00010000000000000000000009000000'))
    for data in (command(b'imu_linkX'), command(b'imu_link\0_ned\0'), command(b'imu_\xff\xc0\0'),
                 command(b'', 0), command(b'imu_link\0') + bytes(3)):
        msg = deserialize_message(data, WrenchStamped)
        assert reader.read(data) == (7, 8, msg.header.frame_id, -3.5)
    assert reader.read(command(b'imu_linkX'))[2] == 'imu_linkX'  # rclpy keeps the last byte
    assert reader.read(command(b'imu_link\0_ned\0'))[2] == 'imu_link'  # and cuts at a NUL


def test_readers_keep_one_frame_id_whatever_the_stream():
    """A stream of every frame-id length (and unterminated ones) leaves no per-length state."""
    imu, command = ImuReader(), CommandReader('sagittal')

    def stream():
        for length in range(1, 4096):
            for text in (b'f' * (length - 1) + b'\0', b'g' * length):  # the second: no NUL
                head = b'\x00\x01\x00\x00' + struct.pack('<iII', 1, 2, length) + text
                yield head + bytes((4 - len(head)) % 8) + bytes(8 * IMU_DOUBLES)

    for data in stream():  # every length read as rclpy reads it
        frame_id = deserialize_message(data, Imu).header.frame_id  # a WrenchStamped's too
        assert imu.sample(data)[2] == frame_id and command.read(data)[2] == frame_id
    del data
    imu, command = ImuReader(), CommandReader('frontal')  # no state yet
    gc.collect()
    tracemalloc.start()
    try:
        before = tracemalloc.take_snapshot()
        for data in stream():
            imu.sample(data), command.read(data)
        del data
        gc.collect()
        after = tracemalloc.take_snapshot()
    finally:
        tracemalloc.stop()
    # what the readers' own code allocated and still holds (rclpy's allocations aside)
    own = [tracemalloc.Filter(True, messages.__file__)]
    kept = sum(stat.size_diff for stat in after.filter_traces(own).compare_to(
        before.filter_traces(own), 'filename'))
    # the last frame id (≈ 4 kB as bytes and as text) per reader, not 4095 layouts
    assert kept < 32_000, kept


@pytest.mark.parametrize('make', [
    lambda frame: SerializedCommand(frame, 'frontal'),
    lambda frame: SerializedCommand(frame, 'sagittal'),
    lambda frame: SerializedImu(_imu_template(frame)),
])
@pytest.mark.parametrize('frame_id', ['imu\0_ned', '\0', 'bad \ud800 surrogate'])
def test_serialisers_refuse_a_frame_id_rclpy_would_change(make, frame_id):
    with pytest.raises(ValueError, match='frame id'):
        make(frame_id)


def _imu_template(frame_id):
    template = Imu()
    template.header.frame_id = frame_id
    template.orientation_covariance[0] = -1.0
    template.linear_acceleration_covariance[8] = 0.25
    return template


def test_serialisers_round_trip_every_frame_id_length():
    """Offsets by the CDR rules: the bytes deserialise to the message for every length."""
    rng = random.Random(7)
    pools = Pools(rng)
    texts = [pools.ascii[:n] for n in range(300)] + [pools.utf8[:n] for n in range(0, 300, 7)]
    for raw in texts:
        frame_id = raw.decode('utf-8', 'ignore')
        sec, nanosec = rng.getrandbits(31), rng.randrange(10**9)
        torque, q, omega, f = (rng.choice(SPECIAL_DOUBLES[5:]),
                               *(tuple(rng.gauss(0, 1) for _ in range(n)) for n in (4, 3, 3)))
        plane, axis = rng.choice((('frontal', 'x'), ('sagittal', 'y')))
        encoded = SerializedCommand(frame_id, plane).encode(sec, nanosec, torque)
        command = deserialize_message(encoded, WrenchStamped)
        expected = WrenchStamped()
        expected.header.stamp = Time(sec=sec, nanosec=nanosec)
        expected.header.frame_id = frame_id
        setattr(expected.wrench.torque, axis, torque)
        assert command == expected
        template = _imu_template(frame_id)
        imu = deserialize_message(
            SerializedImu(template).encode(sec * 10**9 + nanosec, q, omega, f), Imu
        )
        template.header.stamp = Time(sec=sec, nanosec=nanosec)
        o, w, a = template.orientation, template.angular_velocity, template.linear_acceleration
        o.w, o.x, o.y, o.z = q
        w.x, w.y, w.z = omega
        a.x, a.y, a.z = f
        assert imu == template
