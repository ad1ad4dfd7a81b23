"""``auvbridge replay``: a flight record fed back through the pilot, as fast as the CPU allows.

The record (:mod:`drivers.recorder`) holds every message and frame the pilot took, each at
the time it handled it. Replay builds the same pilot (scenario, law, links and parameters
from ``record.toml``) on links without sockets, merges the three files by time and hands
each input to the pilot's own handlers at its recorded time: the HIL link's messages to
``on_hil_message``, the ground station's to ``on_gcs_message``, CAN frames to
``on_can_frame``; what the pilot sent is skipped as input (CAN frames by the direction
the record keeps, python-can's ``is_rx``; MAVLink packets by their source). So mode changes, parameters and
arming take effect when they did live, and the per-cycle outputs (τ, thruster commands,
mode, arming, the estimate) come out identical, bit for bit: a deterministic function of
the record.

A record cut short (a ``kill -9``, a disk full) replays to the cut; which files were cut is
reported. Corrupt packets are counted, never fatal; but a record with no valid input at all
(files of random bytes, only the pilot's own messages) is a :class:`ReplayError` that says
what each file held.

:func:`compare` checks outputs against a golden file, field by field within tolerances
(zero by default), and names the first divergence: time, field, index, expected, got.
"""

from __future__ import annotations

import math
import time
import tomllib
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

import can
import numpy as np

from autopilot.errors import AuvbridgeError
from drivers.mavlink.parser import DatagramParser
from drivers.mavlink.protocol import dialect
from drivers.mavlink.tlog import TlogReader
from drivers.can.bus import CanFrame
from drivers.pilot.links import OfflineCanLink, OfflineLink
from drivers.recorder import FILES

#: the per-cycle outputs compared (the pilot's record, less the full covariance)
OUTPUT_FIELDS = ("t", "eta", "nu", "eta_d", "eta_dot_d", "tau", "tau_commanded", "forces", "pwm", "saturated", "health", "mode", "armed", "horizon_t", "horizon_x", "P_diag")


#: (system, component) of what the pilot sends: its own packets in a record are outputs
PILOT_SOURCE = (1, dialect.MAV_COMP_ID_AUTOPILOT1)


def _source(packet: bytes) -> tuple[int, int] | None:
    """(system, component) from a packet's header (MAVLink 2 or 1), None when it has none."""
    if len(packet) >= 7 and packet[0] == 0xFD:
        return packet[5], packet[6]
    if len(packet) >= 5 and packet[0] == 0xFE:
        return packet[3], packet[4]
    return None


class ReplayError(AuvbridgeError, ValueError):
    """A record that cannot be replayed (no record.toml, an unknown scenario, no valid input),
    or golden outputs that cannot be read."""


@dataclass
class Record:
    """A record's inputs and outputs in the order the pilot handled them."""

    folder: Path
    meta: dict
    items: list  # (t_s, link, payload: bytes | CanFrame | SentCanFrame)
    truncated: dict[str, bool] = field(default_factory=dict)

    @property
    def duration_s(self) -> float:
        return self.items[-1][0] - self.items[0][0] if self.items else 0.0


@dataclass(frozen=True)
class SentCanFrame:
    """A CAN frame the pilot sent (``T`` in the record): an output, never fed back."""

    frame: CanFrame


def read_record(path: str | Path) -> Record:
    """A record folder (or any file in one)."""
    folder = Path(path)
    if folder.is_file():
        folder = folder.parent
    meta_path = folder / FILES["meta"]
    if not meta_path.is_file():
        raise ReplayError(f"{folder}: no {FILES['meta']} (not a flight record of auvbridge pilot)")
    try:
        meta = tomllib.loads(meta_path.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise ReplayError(f"{meta_path}: {exc}") from exc
    items = []
    truncated = {}
    for link in ("hil", "gcs"):
        p = folder / FILES[link]
        if p.is_file():
            reader = TlogReader(p)
            items.extend((stamp / 1e6, link, packet) for stamp, packet in reader)
            truncated[link] = reader.truncated_tail
    p = folder / FILES["can"]
    if p.is_file():
        truncated["can"] = False
        frames = []
        reader = can.CanutilsLogReader(str(p))
        try:
            for msg in reader:
                frame = CanFrame(msg.arbitration_id, bytes(msg.data), msg.timestamp)
                frames.append((round(msg.timestamp * 1e6) / 1e6, "can", frame if msg.is_rx else SentCanFrame(frame)))
        except (ValueError, IndexError, TypeError):  # a line cut in the middle
            truncated["can"] = True
        finally:
            reader.stop()
        data = p.read_bytes()
        if data and not data.endswith(b"\n") and not truncated["can"]:
            # a last line cut inside its data still parses, as a shorter frame: not what was sent
            truncated["can"] = True
            if frames:
                frames.pop()
        items.extend(frames)
    items.sort(key=lambda item: item[0])  # stable: the recorder's times are unique
    return Record(folder, meta, items, truncated)


@dataclass
class ReplayResult:
    outputs: dict[str, np.ndarray]
    inputs: dict[str, int]
    skipped_outputs: int
    parser: dict[str, dict[str, int]]
    truncated: dict[str, bool]
    recorded_s: float
    wall_s: float
    events: list[str]
    sent: dict[str, int]

    @property
    def speed(self) -> float:
        """Recorded seconds per wall second."""
        return self.recorded_s / self.wall_s if self.wall_s > 0 else math.inf


def _config_path(value: str, folder: Path) -> str:
    """A config named in record.toml: a path relative to the record's folder when one is
    there, else as given (an absolute path, or a name in configs/)."""
    candidate = folder / value
    return str(candidate) if value and not Path(value).is_absolute() and candidate.is_file() else value


def _autopilot_of(meta: dict, folder: Path):
    """The autopilot a record was flown with, and where its filter started: a scenario's
    (the SITL) or an autopilot file's (a vehicle)."""
    if meta.get("scenario"):
        from sitl.scenario import load_scenario
        from sitl.vehicle_sim import initial_estimate

        scenario = load_scenario(_config_path(meta["scenario"], folder))
        return scenario.autopilot, initial_estimate(scenario)
    from autopilot.configuration import load_autopilot

    return load_autopilot(_config_path(meta["autopilot"], folder)), None


def replay(path: str | Path, *, params_override: dict[str, float] | None = None) -> ReplayResult:
    """Feed the record at ``path`` through the pilot it came from; ``params_override`` sets
    parameters on top of the recorded start-up ones (to see what a change would move)."""
    from drivers.can.links import load_links
    from drivers.pilot import Pilot, recorded_clock

    record = read_record(path)
    meta = record.meta
    try:
        config, x0 = _autopilot_of(meta, record.folder)
        links = load_links(_config_path(meta["links"], record.folder)) if meta.get("links") else None
        law = meta["law"]
    except KeyError as exc:
        raise ReplayError(f"{record.folder}: record.toml lacks {exc}") from exc
    now = [record.items[0][0] if record.items else 0.0]
    hil, gcs = OfflineLink(), OfflineLink()
    can_link = OfflineCanLink() if links is not None and links.uses_can else None
    events: list[str] = []
    pilot = Pilot(
        config, law, hil_link=hil, gcs_link=gcs, can_link=can_link, x0=x0, lockstep=bool(meta.get("lockstep", False)),
        params_text=meta.get("params", ""), clock=recorded_clock(lambda: now[0]), links=links, log=events.append,
        gcs_system_ids=tuple(meta.get("gcs_system_ids", [255])),
    )
    for name, value in (params_override or {}).items():
        pilot.autopilot.params.set(name, value)
    parsers = {"hil": DatagramParser(), "gcs": DatagramParser()}
    inputs = {"hil": 0, "gcs": 0, "can": 0}
    skipped = {"hil": 0, "gcs": 0, "can": 0}  # what the pilot sent, per link
    started = time.perf_counter()
    for t, link, payload in record.items:
        now[0] = t
        if link == "can":
            if isinstance(payload, SentCanFrame):  # by the direction the record keeps
                skipped["can"] += 1
                continue
            inputs["can"] += 1
            pilot.on_can_frame(payload, t)
            continue
        if _source(payload) == PILOT_SOURCE:
            skipped[link] += 1  # what the pilot sent, known by its header: not decoded
            continue
        msg = parsers[link].decode_packet(payload)  # each record is one whole packet
        if msg is not None:
            if msg.get_srcSystem() == 1 and msg.get_srcComponent() == dialect.MAV_COMP_ID_AUTOPILOT1:
                skipped[link] += 1  # what the pilot sent
            else:
                inputs[link] += 1
                if link == "hil":
                    pilot.on_hil_message(msg, t)
                else:
                    pilot.on_gcs_message(msg, t)
    wall = time.perf_counter() - started
    if not any(inputs.values()):
        raise ReplayError(f"{record.folder}: no valid input to replay: {_what_was_found(record, parsers, skipped)}")
    return ReplayResult(
        outputs=outputs_of(pilot),
        inputs=inputs,
        skipped_outputs=sum(skipped.values()),
        parser={k: p.counters.as_dict() for k, p in parsers.items()},
        truncated=record.truncated,
        recorded_s=record.duration_s,
        wall_s=wall,
        events=events,
        sent={"hil": len(hil.sent), "gcs": len(gcs.sent), "can": len(can_link.sent) if can_link is not None else 0},
    )


def _what_was_found(record: Record, parsers: dict[str, DatagramParser], skipped: dict[str, int]) -> str:
    """Per file of a record: its size, the records read from it and why none was an input."""
    found = []
    for link in ("hil", "gcs", "can"):
        name = FILES[link]
        path = record.folder / name
        if not path.is_file():
            found.append(f"{name}: absent")
            continue
        read = sum(1 for item in record.items if item[1] == link)
        why = {"the pilot's own": skipped[link]}
        if link in parsers:
            c = parsers[link].counters
            why = {"not MAVLink": c.bad, "unknown messages": c.unknown, **why}
        reasons = ", ".join(f"{n} {what}" for what, n in why.items() if n)
        text = f"{name}: {path.stat().st_size} bytes, {read} records" + (f" ({reasons})" if reasons else "")
        if record.truncated.get(link):
            text += ", unreadable from its first byte" if read == 0 else ", then unreadable"
        found.append(text)
    return "; ".join(found)


def outputs_of_record(path: str | Path) -> dict[str, np.ndarray]:
    """The outputs in a live pilot's ``--record`` file."""
    with np.load(path) as data:
        out = {k: data[k] for k in OUTPUT_FIELDS if k in data.files}
        out["P_diag"] = np.diagonal(data["P"], axis1=1, axis2=2).copy() if data["P"].size else np.zeros((0, 12))
    return out


def outputs_of(pilot) -> dict[str, np.ndarray]:
    rows = pilot.record.rows
    out = {k: np.array(rows[k]) for k in OUTPUT_FIELDS if k in rows}
    P = np.array(rows["P"])
    out["P_diag"] = np.diagonal(P, axis1=1, axis2=2).copy() if P.size else np.zeros((0, 12))
    return out


# --------------------------------------------------------------------------------------
# golden comparison


@dataclass(frozen=True)
class Divergence:
    t: float
    field: str
    index: tuple
    expected: float
    got: float

    def __str__(self) -> str:
        where = f"[{', '.join(map(str, self.index))}]" if self.index else ""
        return f"first divergence at t = {self.t:.6f} s: {self.field}{where}: expected {self.expected!r}, got {self.got!r}"


def load_tolerances(path: str | Path | None) -> dict[str, float]:
    """``[tolerances] FIELD = absolute tolerance`` (every field 0 unless given)."""
    if path is None:
        return {}
    from autopilot.config import Table

    raw = tomllib.loads(Path(path).read_text())
    table = Table(raw, source=str(path)).table("tolerances")
    out = {}
    for name in list(table.raw):
        if name not in OUTPUT_FIELDS:
            raise ReplayError(f"{path}: tolerances.{name}: not an output field ({', '.join(OUTPUT_FIELDS)})")
        out[name] = table.number(name, min=0.0)
    table.reject_unknown()
    return out


def compare(outputs: dict[str, np.ndarray], golden: dict[str, np.ndarray], tolerances: dict[str, float] | None = None) -> Divergence | None:
    """The first cycle and field where ``outputs`` leave ``golden`` by more than the field's
    tolerance (NaN equals NaN); None when they agree."""
    tolerances = tolerances or {}
    n_out, n_gold = len(outputs["t"]), len(golden["t"])
    n = min(n_out, n_gold)
    first: Divergence | None = None
    for name in OUTPUT_FIELDS:
        if name not in golden:
            continue
        a = np.asarray(outputs[name][:n], dtype=np.float64).reshape(n, -1)
        b = np.asarray(golden[name][:n], dtype=np.float64).reshape(n, -1)
        bad = ~((np.abs(a - b) <= tolerances.get(name, 0.0)) | (np.isnan(a) & np.isnan(b)))
        if bad.any():
            k, j = np.argwhere(bad)[0]
            shape = np.asarray(golden[name]).shape[1:]
            index = tuple(int(i) for i in np.unravel_index(j, shape)) if shape else ()
            found = Divergence(float(golden["t"][k]), name, index, float(b[k, j]), float(a[k, j]))
            if first is None or (found.t, OUTPUT_FIELDS.index(found.field)) < (first.t, OUTPUT_FIELDS.index(first.field)):
                first = found
    if first is None and n_out != n_gold:
        t = float((golden if n_gold > n_out else outputs)["t"][n])
        return Divergence(t, "t (length)", (), float(n_gold), float(n_out))
    return first


def movement_summary(outputs: dict[str, np.ndarray], golden: dict[str, np.ndarray]) -> list[str]:
    """What re-blessing changes: per field, the largest change and how many cycles moved."""
    lines = []
    n = min(len(outputs["t"]), len(golden["t"]))
    if len(outputs["t"]) != len(golden["t"]):
        lines.append(f"cycles: {len(golden['t'])} -> {len(outputs['t'])}")
    for name in OUTPUT_FIELDS:
        if name not in golden or name not in outputs:
            continue
        a = np.asarray(outputs[name][:n], dtype=np.float64).reshape(n, -1)
        b = np.asarray(golden[name][:n], dtype=np.float64).reshape(n, -1)
        diff = np.where(np.isnan(a) & np.isnan(b), 0.0, np.abs(a - b))
        moved = int(np.sum(np.any(diff > 0, axis=1)))
        if moved:
            lines.append(f"{name}: {moved} of {n} cycles moved, by at most {np.nanmax(diff):.3g}")
    return lines or ["nothing moved"]


def save_outputs(path: str | Path, outputs: dict[str, np.ndarray]) -> None:
    np.savez_compressed(path, **outputs)


def load_outputs(path: str | Path) -> dict[str, np.ndarray]:
    """Outputs saved by :func:`save_outputs` (a golden file); a :class:`ReplayError` naming
    the file when it is missing, empty or not such outputs."""
    path = Path(path)
    try:
        loaded = np.load(path)
    except FileNotFoundError:
        raise ReplayError(f"{path}: no such file") from None
    except EOFError:
        raise ReplayError(f"{path}: empty file, not the outputs of a replay (.npz)") from None
    except ValueError:  # pickled or random bytes
        raise ReplayError(f"{path}: not an .npz archive of a replay's outputs") from None
    except (OSError, zipfile.BadZipFile) as exc:  # a folder, an unreadable file, a damaged archive
        raise ReplayError(f"{path}: not the outputs of a replay (.npz): {exc}") from None
    if not isinstance(loaded, np.lib.npyio.NpzFile):
        raise ReplayError(f"{path}: one array, not the outputs of a replay (.npz)")
    try:
        with loaded as data:
            outputs = {k: data[k] for k in data.files}
    except (OSError, ValueError, zipfile.BadZipFile) as exc:  # an archive damaged inside
        raise ReplayError(f"{path}: not the outputs of a replay (.npz): {exc}") from None
    if "t" not in outputs:
        raise ReplayError(f"{path}: no field t: not the outputs of a replay (.npz has {', '.join(outputs) or 'nothing'})")
    return outputs
