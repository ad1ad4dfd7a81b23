"""The acoustic channel between the vehicles of a swarm: what an underwater modem network
does to the position reports the vehicles broadcast.

Each vehicle hands its modem its newest report (an opaque packet: the MAVLink bytes in the
process run, a report object in the in-process one; stamped with the time the report
describes). The modems share the water by time division: vehicle i (index 0..N-1)
transmits at ``t = (k + i / N) / rate_hz`` for k = 0, 1, ..., the newest report it holds
(nothing when it holds none, or none newer than its last transmission). Every other vehicle
hears a transmission unless

- the two are farther apart than ``range_m`` (true positions at the transmission),
- the transmitter is inside one of its ``outages`` (a modem switched off, a shadow zone),
- a seeded draw says the packet was lost (probability ``loss``, independent per receiver).

A packet heard arrives ``delay_s`` plus the travel time (distance / ``sound_speed_m_s``)
after it left. The channel never looks inside a packet; the receivers get it as it was sent.

Randomness is one ``numpy.random.Generator`` seeded from ``seed``, drawn in a fixed order
(transmitter, then receivers by index), so a swarm run is a deterministic function of its
configuration.
"""

from __future__ import annotations

import heapq
import math
from dataclasses import dataclass, field

import numpy as np

from autopilot.config import Table
from autopilot.counters import Counters


@dataclass(frozen=True)
class Outage:
    """Vehicle ``system_id`` transmits nothing over [start_s, end_s)."""

    system_id: int
    start_s: float
    end_s: float


@dataclass(frozen=True)
class ChannelSpec:
    rate_hz: float = 1.0
    delay_s: float = 0.2
    sound_speed_m_s: float = 1500.0
    loss: float = 0.0
    range_m: float = 500.0
    seed: int = 0
    outages: tuple[Outage, ...] = ()


def channel_from_table(table: Table, system_ids: tuple[int, ...]) -> ChannelSpec:
    """``[acoustic]`` of a swarm file, validated; ``system_ids`` the swarm's vehicles."""
    outages = []
    for t in table.tables("outage"):
        sid = t.integer("system_id", min=1, max=255)
        if sid not in system_ids:
            raise t.error("system_id", f"no vehicle {sid} in the swarm (its system ids: {', '.join(map(str, system_ids))})")
        start = t.number("start_s", min=0.0)
        end = t.number("end_s", min=0.0)
        if end <= start:
            raise t.error("end_s", f"must be after start_s ({start:g})")
        t.reject_unknown()
        outages.append(Outage(sid, start, end))
    spec = ChannelSpec(
        rate_hz=table.number("rate_hz", 1.0, min=0.0, min_exclusive=True, max=100.0),
        delay_s=table.number("delay_s", 0.2, min=0.0, max=60.0),
        sound_speed_m_s=table.number("sound_speed_m_s", 1500.0, min=1000.0, max=2000.0),
        loss=table.number("loss", 0.0, min=0.0, max=1.0),
        range_m=table.number("range_m", 500.0, min=0.0, min_exclusive=True, max=1e5),
        seed=table.integer("seed", 0, min=0),
        outages=tuple(outages),
    )
    table.reject_unknown()
    return spec


@dataclass
class ChannelCounters(Counters):
    transmissions: int = 0
    #: (transmission, receiver) pairs: every packet a receiver could have heard
    offered: int = 0
    delivered: int = 0
    lost: int = 0
    out_of_range: int = 0
    cut: int = 0  # offered while the transmitter was in an outage


@dataclass
class AcousticChannel:
    """The channel among ``system_ids`` (transmit order = their order)."""

    spec: ChannelSpec
    system_ids: tuple[int, ...]
    counters: ChannelCounters = field(default_factory=ChannelCounters)

    def __post_init__(self) -> None:
        n = len(self.system_ids)
        self._index = {sid: i for i, sid in enumerate(self.system_ids)}
        self._rng = np.random.default_rng(self.spec.seed)
        self._newest: list[tuple[float, object] | None] = [None] * n
        self._sent_stamp = [-math.inf] * n
        self._next_slot = [(i / n) / self.spec.rate_hz for i in range(n)]
        self._slot_k = [0] * n
        self._queue: list[tuple[float, int, int, int, object]] = []  # (arrival, seq, receiver index, sender id, packet)
        self._seq = 0
        #: per (sender id, receiver id): [offered, delivered]
        self.pairs: dict[tuple[int, int], list[int]] = {(a, b): [0, 0] for a in self.system_ids for b in self.system_ids if a != b}
        #: every delivery: (arrival time, sender id, receiver id, report stamp)
        self.deliveries: list[tuple[float, int, int, float]] = []

    def offer(self, system_id: int, stamp_s: float, packet) -> None:
        """Vehicle ``system_id`` hands its modem a report of time ``stamp_s`` (opaque: handed
        over as it is): kept if newest."""
        i = self._index[system_id]
        held = self._newest[i]
        if held is None or stamp_s > held[0]:
            self._newest[i] = (float(stamp_s), packet)

    def _in_outage(self, system_id: int, t: float) -> bool:
        return any(o.system_id == system_id and o.start_s <= t < o.end_s for o in self.spec.outages)

    def transmit_until(self, t: float, positions_ned: np.ndarray) -> None:
        """Every slot up to and including ``t``, with the vehicles' true positions
        ``positions_ned`` (N, 3) at ``t`` (the channel is stepped every plant step, so the
        positions are those of the slot's step)."""
        n = len(self.system_ids)
        spec = self.spec
        for i, sid in enumerate(self.system_ids):
            while self._next_slot[i] <= t + 1e-9:
                slot_t = self._next_slot[i]
                self._slot_k[i] += 1
                self._next_slot[i] = (self._slot_k[i] + i / n) / spec.rate_hz
                held = self._newest[i]
                if held is None or held[0] <= self._sent_stamp[i]:
                    continue
                self._sent_stamp[i] = held[0]
                self.counters.transmissions += 1
                cut = self._in_outage(sid, slot_t)
                for j, other in enumerate(self.system_ids):
                    if j == i:
                        continue
                    self.counters.offered += 1
                    self.pairs[(sid, other)][0] += 1
                    draw = self._rng.random()  # drawn for every pair, so a change in range or outages leaves the other draws alone
                    distance = float(np.linalg.norm(positions_ned[j] - positions_ned[i]))
                    if cut:
                        self.counters.cut += 1
                    elif distance > spec.range_m:
                        self.counters.out_of_range += 1
                    elif draw < spec.loss:
                        self.counters.lost += 1
                    else:
                        arrival = slot_t + spec.delay_s + distance / spec.sound_speed_m_s
                        heapq.heappush(self._queue, (arrival, self._seq, j, sid, held[1]))
                        self._seq += 1

    def arrived(self, t: float) -> list[list]:
        """The packets that have arrived by ``t``, per receiver index, in arrival order."""
        out: list[list] = [[] for _ in self.system_ids]
        while self._queue and self._queue[0][0] <= t + 1e-9:
            arrival, _, j, sid, packet = heapq.heappop(self._queue)
            out[j].append(packet)
            self.counters.delivered += 1
            self.pairs[(sid, self.system_ids[j])][1] += 1
            self.deliveries.append((arrival, sid, self.system_ids[j], t))
        return out

    @property
    def lost_share(self) -> float:
        """Of the packets offered to a receiver, the share that never reached it (lost, out
        of range, cut), counted on what has been delivered or dropped so far."""
        c = self.counters
        dropped = c.lost + c.out_of_range + c.cut
        done = dropped + c.delivered
        return dropped / done if done else 0.0
