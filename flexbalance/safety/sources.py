"""
One trusted publisher per input: which writer's samples are used, the others dropped and named.

A node's input (the controller's IMU, the plant's commands) may have several writers on the
domain: a forgotten plant, a bag replay, a second commander, a flood.  Per sample the node
passes the writer's GID (16 bytes, from rcl) to :meth:`TrustedSource.admit`:

* the trusted writer's samples pass (one comparison);
* the trusted writer is the one named (``source``: a GID in hex, or a node name) or, with
  ``source`` empty, the first one seen;
* any other writer's samples are dropped and counted; each new one is named (the node's graph
  lookup, ``describe``) and reported at once (``report``);
* another writer is trusted only once the trusted one has sent nothing for ``timeout`` s (and
  only one the name allows); the switch is logged and ``on_switch`` called (the controller
  restarts its per-stream state: stamp checks, scheme).

Pure: no ROS; the node takes, the policy decides.  The status methods may be called from another
thread than :meth:`admit` (they read snapshots of ``foreign``).  docs/RELIABILITY.md "Trust model".
"""

from __future__ import annotations

from typing import Callable, Optional

from ..units import param

GID_BYTES = 16
# s the trusted writer must be silent before another is trusted: longer than any pause of a live
# writer (a loaded host's, a held lockstep loop's), short beside a restart (a new GID)
SWITCH_TIMEOUT_S = 1.0
SWITCH_TIMEOUT_RANGE_S = (0.01, 60.0)
MAX_NAMED_SOURCES = 16  # foreign writers tracked by name; more are counted together
LOOKUP_RETRY_NS = 50_000_000  # a writer the graph does not know yet is looked up again after


def trusted_source_param(publisher: str, messages: str):
    """Return the setting that names the trusted ``publisher`` (``messages`` of others dropped)."""
    return param(
        '', '', f'the trusted {publisher}: its node (name or /ns/name) or writer GID (32 hex '
        f'digits); empty = the first one seen. {messages} of any other are dropped and named'
    )


def source_switch_param(publisher: str):
    """Return the setting of how long the trusted ``publisher`` is silent before a switch, s."""
    return param(
        SWITCH_TIMEOUT_S, 's', f'another {publisher} is trusted only once the trusted one has '
        'sent nothing for this long', *SWITCH_TIMEOUT_RANGE_S
    )


def parse_gid(text: str) -> Optional[bytes]:
    """Return the GID bytes of ``text`` (32 hex digits, ``.``/``:``/space separators allowed)."""
    digits = ''.join(c for c in text if c not in '.: ')
    if len(digits) != 2 * GID_BYTES:
        return None
    try:
        return bytes.fromhex(digits)
    except ValueError:
        return None


def node_matches(wanted: str, node_name: str) -> bool:
    """Whether ``node_name`` (fully qualified, ``/ns/name``) is the node ``wanted`` names."""
    if not node_name:
        return False
    if wanted.startswith('/'):
        return node_name == wanted
    return node_name.rsplit('/', 1)[-1] == wanted


class TrustedSource:
    """
    The trust policy of one input topic.

    Parameters
    ----------
    topic : str
        For the messages.
    timeout : float
        s the trusted writer must be silent before another one may be trusted.
    source : str
        The trusted writer: a GID (32 hex digits), a node name (``name`` or ``/ns/name``), or
        '' (the first writer seen).
    describe : callable (bytes) -> str
        The node name of a writer's GID ('' if the graph does not know it yet).
    log, info : callable (str) -> None
        Warnings (a new foreign writer) and events (a writer trusted, a switch).
    report : callable () -> None
        Called when a new foreign writer is seen (the node publishes its status at once).
    on_switch : callable () -> None
        Called when a different writer becomes the trusted one.
    counts : dict, optional
        Where the counters go (the node's counters dict); a new dict by default.
    dropped_key : str
        The counter of dropped samples.

    Attributes
    ----------
    gid : bytes or None
        The trusted writer's GID (None until one is trusted).
    counts : dict
        ``dropped_key`` (samples dropped), ``source_switches``.
    foreign : dict
        GID → [node name, samples dropped] of the foreign writers seen (at most
        :data:`MAX_NAMED_SOURCES`; the rest under ``b''``).

    """

    def __init__(
        self,
        topic: str,
        timeout: float,
        source: str,
        describe: Callable[[bytes], str],
        log: Callable[[str], None],
        info: Callable[[str], None],
        report: Callable[[], None] = lambda: None,
        on_switch: Callable[[], None] = lambda: None,
        counts: Optional[dict] = None,
        dropped_key: str = 'foreign_samples',
    ):
        if timeout <= 0:
            raise ValueError(f'source timeout must be > 0 s, got {timeout!r}')
        self.topic, self.timeout_ns = topic, int(timeout * 1e9)
        self.source = source.strip()
        self.wanted_gid = parse_gid(self.source) if self.source else None
        self.describe, self.log, self.info = describe, log, info
        self.report, self.on_switch = report, on_switch
        self.gid: Optional[bytes] = None
        self.name = ''
        self.last_ns = 0
        self.counts = {} if counts is None else counts
        self.counts.update({dropped_key: 0, 'source_switches': 0})
        self._dropped = dropped_key
        self.foreign: dict = {}
        self._reported: dict = {}  # GID → samples dropped, at the last recent_foreign()
        self._names: dict = {}  # GID → node name, once the graph knows it
        self._next_lookup: dict = {}

    # ---- per sample (hot path) -----------------------------------------------------------------
    def admit(self, gid: bytes, now_ns: int) -> bool:
        """
        Return whether to use a sample of writer ``gid`` that arrived at ``now_ns``.

        ``now_ns``: the sample's reception time, ns, on one clock for every call (the nodes
        pass the DDS layer's reception stamp, on the system clock): a stall of the taking
        process does not make the trusted writer look silent.
        """
        if gid == self.gid:
            self.last_ns = now_ns
            return True
        return self._other(gid, now_ns)

    def _other(self, gid, now_ns):
        if (self.gid is None or now_ns - self.last_ns >= self.timeout_ns) and self._eligible(
            gid, now_ns
        ):
            self._trust(gid, now_ns)
            return True
        self.counts[self._dropped] += 1
        entry = self.foreign.get(gid)
        if entry is None:
            self._new_foreign(gid, now_ns)  # counted before it is reported
        else:
            entry[1] += 1
        return False

    def absorb(self, gid: bytes, dropped: int) -> None:
        """
        Count ``dropped`` samples of the known foreign writer ``gid``, dropped by a fast path.

        ``b''``: the writers beyond the named ones.  Only samples :meth:`admit` would have
        dropped alike, counted before its next call.
        """
        self.counts[self._dropped] += dropped
        self.foreign.setdefault(gid, ['(more writers)', 0])[1] += dropped

    # ---- the rare events -----------------------------------------------------------------------
    def _eligible(self, gid, now_ns):
        if not self.source:
            return True
        if self.wanted_gid is not None:
            return gid == self.wanted_gid
        return node_matches(self.source, self.name_of(gid, now_ns))

    def name_of(self, gid: bytes, now_ns: int) -> str:
        """Return the node name of ``gid`` ('' while unknown; the graph is asked again later)."""
        name = self._names.get(gid)
        if name is not None:
            return name
        if now_ns < self._next_lookup.get(gid, 0):
            return ''
        name = self.describe(gid)
        if name:
            if len(self._names) < 4 * MAX_NAMED_SOURCES:
                self._names[gid] = name
                self._next_lookup.pop(gid, None)
        elif len(self._next_lookup) < 4 * MAX_NAMED_SOURCES:
            self._next_lookup[gid] = now_ns + LOOKUP_RETRY_NS
        return name

    def _trust(self, gid, now_ns):
        previous, silent = self.name or gid_text(self.gid), (now_ns - self.last_ns) * 1e-9
        self.gid, self.last_ns = gid, now_ns
        self.name = self.name_of(gid, now_ns)
        self.foreign.pop(gid, None)
        who = f'{self.name or "?"} ({gid_text(gid)})'
        if previous:
            self.counts['source_switches'] += 1
            self.log(f'{self.topic}: trusting {who}: {previous} silent for {silent:.3f} s')
            self.on_switch()
        else:
            self.info(f'{self.topic}: trusting {who}')

    def _new_foreign(self, gid, now_ns):
        if len(self.foreign) >= MAX_NAMED_SOURCES:
            self.foreign.setdefault(b'', ['(more writers)', 0])[1] += 1
            return
        entry = self.foreign[gid] = [self.name_of(gid, now_ns), 1]
        self.log(
            f'{self.topic}: samples of {entry[0] or "?"} ({gid_text(gid)}) dropped: trusting '
            f'{self.name or "?"} ({gid_text(self.gid)})'
        )
        self.report()

    # ---- status (low rate) ---------------------------------------------------------------------
    def foreign_names(self, now_ns: int) -> list:
        """Return the foreign writers seen, as 'name (gid): n dropped' (names looked up again)."""
        out = []
        for gid, entry in list(self.foreign.items()):
            if gid and not entry[0]:
                entry[0] = self.name_of(gid, now_ns)
            out.append(f'{entry[0] or "?"} ({gid_text(gid) if gid else "…"}): {entry[1]} dropped')
        return out

    def recent_foreign(self, also=()) -> list:
        """Return ``also`` and the names of the writers dropped from since the last call."""
        names, foreign = list(also), list(self.foreign.items())
        for gid, (name, dropped) in foreign:
            if dropped > self._reported.get(gid, 0) and (name or gid.hex()) not in names:
                names.append(name or gid.hex())
        self._reported = {gid: entry[1] for gid, entry in foreign}
        return names

    def trusted_text(self) -> str:
        """Return the trusted writer as 'name (gid)', or 'none yet'."""
        if self.gid is None:
            return 'none yet'
        return f'{self.name or "?"} ({gid_text(self.gid)})'

    def others(self, writers) -> list:
        """Return the names of ``writers`` (GID, node name) other than the trusted one."""
        return [name or gid_text(gid) for gid, name in writers if gid != self.gid]


def gid_text(gid: Optional[bytes]) -> str:
    """Return a GID as hex ('' for None)."""
    return gid.hex() if gid else ''


__all__ = ['gid_text', 'node_matches', 'parse_gid', 'TrustedSource']
