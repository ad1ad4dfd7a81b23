"""The fast codecs against their references, in the same run: pymavlink against
:mod:`drivers.mavlink.fastcodec` for the HIL frame the pilot decodes each period and the
HIL_ACTUATOR_CONTROLS it answers with, ``dronecan`` against :mod:`drivers.can.fast_dronecan`
for RawCommand ×8 and esc.Status. Each pair's fast row gives the speed-up in its note
(reference median / fast median, timed call by call in turn); both sides produce the
same bytes or values, as the tests hold."""

from __future__ import annotations

import dataclasses
import gc
import time

import numpy as np

from benchmarks.harness import Measurement, summarise

CALLS = 5000


def _pair(stage: str, reference, fast, *, calls: int = CALLS, warmup: int = 200, what: str = "") -> list[Measurement]:
    """Both timed call by call in turn, so that a busy machine slows them alike."""
    for _ in range(warmup):
        reference()
        fast()
    times: tuple[list[float], list[float]] = ([], [])
    clock = time.perf_counter_ns
    enabled = gc.isenabled()
    gc.disable()
    try:
        for _ in range(calls):
            for fn, out in ((reference, times[0]), (fast, times[1])):
                start = clock()
                fn()
                out.append((clock() - start) / 1e3)
    finally:
        if enabled:
            gc.enable()
    slow = summarise(f"{stage}: reference", "µs", times[0], None, what)
    quick = summarise(f"{stage}: fast", "µs", times[1], None, "")
    note = f"{slow.median / quick.median:.1f}x faster than the reference" + (f"; {what}" if what else "")
    return [slow, Measurement(quick.stage, quick.unit, quick.median, quick.p99, quick.goal, quick.calls, note)]


def _period_datagrams(n: int = 300) -> tuple[list[bytes], dict, object]:
    """The datagrams the simulator sends, one per 100 Hz period, as in the lockstep SITL."""
    from benchmarks.sitl_mavlink import _frames, _scenario

    scenario = _scenario(0.01, 5.0)
    vehicle, encoder, mav = _frames(scenario, "computed-torque")
    datagrams = []
    for _ in range(n):
        samples = vehicle.sense()
        datagrams.append(b"".join(m.pack(mav) for m in encoder.encode(vehicle.t, samples, vehicle.eta_ned, vehicle.nu_body)))
        vehicle.advance(np.zeros(6) if vehicle.bank is None else vehicle.actuate(pwm_wire_us=np.full(vehicle.layout.n, 1500.0)))
    names = {"pressure": "pressure", "gyro": "gyro", "imu": "imu", "ahrs": "ahrs", "dvl": "dvl", "usbl": "usbl", "gps": "gps"}
    return datagrams, names, scenario


def hil_frame_decode() -> list[Measurement]:
    """One period's datagram → messages → samples: the pilot's parser and frame decoder,
    pymavlink's parser against the fast one (the same FrameDecoder after both)."""
    from drivers.mavlink.fastcodec import warm_up
    from drivers.mavlink.frames import FrameDecoder, FrameLane
    from drivers.mavlink.hil import Origin
    from drivers.mavlink.parser import DatagramParser
    from drivers.mavlink.protocol import dialect

    warm_up()
    datagrams, names, scenario = _period_datagrams()
    per_frame = sum(len(DatagramParser(fast=False).parse(d)) for d in datagrams) / len(datagrams)

    def decoding(parser):
        decoder = FrameDecoder(Origin(*scenario.origin), names, {})
        index = [0]

        def run():
            index[0] = (index[0] + 1) % len(datagrams)
            if index[0] == 0:
                decoder.last_tick_usec = -1  # the frames start over: their clock too
            for msg in parser.parse(datagrams[index[0]]):
                decoder.decode(msg)

        return run

    def parsing(parser):
        index = [0]

        def run():
            index[0] = (index[0] + 1) % len(datagrams)
            parser.parse(datagrams[index[0]])

        return run

    def by_lane():
        """The pilot's way: its frame lane's rows where it takes the frame, else the messages."""
        parser = DatagramParser()
        decoder = FrameDecoder(Origin(*scenario.origin), names, {})
        lane = FrameLane(decoder, parser, {name: slot for slot, name in enumerate(names.values())})
        index = [0]
        runs = [0]

        def run():
            runs[0] += 1
            index[0] = (index[0] + 1) % len(datagrams)
            if index[0] == 0:
                decoder.last_tick_usec = -1
            datagram = datagrams[index[0]]
            frame = lane.take(datagram)
            if frame is None:
                for msg in parser.parse(datagram):
                    decoder.decode(msg)
            elif decoder.accept_tick(frame.sensor_time_usec):
                lane.sensor_rows(frame)

        return run, lane, runs

    crc = "pymavlink's CRC in C (fastcrc)" if dialect.mcrf4xx is not None else "pymavlink's CRC in Python"
    lane_run, lane, runs = by_lane()
    rows = [
        *_pair("HIL frame parse", parsing(DatagramParser(fast=False)), parsing(DatagramParser()), what=f"{per_frame:.2f} messages per frame; {crc}"),
        *_pair("HIL frame decode (parse + FrameDecoder)", decoding(DatagramParser(fast=False)), decoding(DatagramParser()),
               what="the same FrameDecoder after both"),
    ]
    pair = _pair("HIL frame to samples: messages / the frame lane", decoding(DatagramParser()), lane_run, what="the fast parse + FrameDecoder, against the lane")
    share = lane.frames / runs[0]
    return rows + [pair[0], dataclasses.replace(pair[1], note=f"{pair[1].note}; the lane took {share:.0%} of the frames (the rest: DVL, USBL reports)")]


def actuator_encode() -> list[Measurement]:
    """HIL_ACTUATOR_CONTROLS built and packed: pymavlink's class against the fast one."""
    from drivers.mavlink.fastcodec import BY_NAME, FAST_CLASSES, pack_fields, warm_up
    from drivers.mavlink.hil import ActuatorChannels
    from drivers.mavlink.protocol import dialect

    warm_up()
    mav = dialect.MAVLink(None, srcSystem=1, srcComponent=1)
    controls = [0.25, -0.5, 0.75, -1.0, 0.1, 0.0, 0.3, -0.3] + [0.0] * 8
    reference_class = dialect.MAVLink_hil_actuator_controls_message
    fast_class = FAST_CLASSES["HIL_ACTUATOR_CONTROLS"]
    assert reference_class(1_250_000, controls, 128, 1).pack(mav) == fast_class(1_250_000, controls, 128, 1).pack(mav)
    layout = BY_NAME["HIL_ACTUATOR_CONTROLS"]
    fields = (1_250_000, controls, 128, 1)
    assert pack_fields(mav, layout, fields) == reference_class(*fields).pack(mav)
    channels = ActuatorChannels(tuple(range(8)), np.full(8, 1500.0), np.full(8, 400.0))
    pwm = 1500.0 + 400.0 * np.array(controls[:8])
    assert channels.pack(mav, 1.25, pwm, armed=True) == reference_class(*channels.fields(1.25, pwm, armed=True)).pack(mav)
    return [
        *_pair("HIL_ACTUATOR_CONTROLS build + pack", lambda: reference_class(*fields).pack(mav), lambda: fast_class(*fields).pack(mav), what="8 thrusters"),
        *_pair("HIL_ACTUATOR_CONTROLS: build + pack / pack its fields", lambda: fast_class(*fields).pack(mav), lambda: pack_fields(mav, layout, fields),
               what="the fast class against packing the fields"),
        *_pair("the answer from the pulses: fields + pack / one compiled call", lambda: pack_fields(mav, layout, channels.fields(1.25, pwm, armed=True)),
               lambda: channels.pack(mav, 1.25, pwm, armed=True), what="8 thrusters' pulses to the packet (the pilot's answer: the compiled call)"),
    ]


def dronecan_raw_command() -> list[Measurement]:
    """RawCommand for 8 ESCs → the frames of its transfer: dronecan's DSDL objects and
    transport against the compiled codec."""
    from drivers.can import fast_dronecan
    from drivers.can.dronecan_codec import DroneCanNode, raw_command

    fast_dronecan.warm_up()
    raw = np.array([1200.0, -3400.0, 8191.0, -8191.0, 0.0, 17.0, -4000.0, 2500.5])
    reference_node, fast_node = DroneCanNode(10), DroneCanNode(10)
    assert reference_node.encode(raw_command(raw).to_dronecan()) == fast_node.encode(raw_command(raw))
    return _pair("DroneCAN RawCommand x8 build + encode", lambda: reference_node.encode(raw_command(raw).to_dronecan()),
                 lambda: fast_node.encode(raw_command(raw)), calls=2000, what="3 frames")


def dronecan_esc_status() -> list[Measurement]:
    """esc.Status's payload → its fields: dronecan's unpack against the compiled codec."""
    import dronecan
    from dronecan import transport

    from drivers.can import fast_dronecan
    from drivers.can.dronecan_codec import esc_status

    fast_dronecan.warm_up()
    payload = bytes(transport.bytes_from_bits(esc_status(3, rpm=2500, voltage_v=16.0, current_a=8.2, temperature_k=300.0, power_pct=40)._pack(True)))
    status_type = dronecan.TYPENAMES[fast_dronecan.ESC_STATUS]
    fields = fast_dronecan.ESC_STATUS_LAYOUT.fields

    def reference():
        value = status_type()
        value._unpack(transport.bits_from_bytes(bytearray(payload)), True)
        return {name: getattr(value, name) for name in fields}

    assert reference() == fast_dronecan.decode_esc_status(payload)
    return _pair("DroneCAN esc.Status decode", reference, lambda: fast_dronecan.decode_esc_status(payload), calls=2000,
                 what="payload → fields")


def dronecan_esc_status_node() -> list[Measurement]:
    """An ESC's esc.Status as the simulator's node sends it and the pilot's node receives it:
    dronecan's objects and transfers against the compiled codec, frames and fields alike."""
    from drivers.can import fast_dronecan
    from drivers.can.dronecan_codec import DroneCanNode, esc_status, esc_status_value

    args = dict(rpm=2512.6, voltage_v=16.0, current_a=8.2, temperature_k=300.0, power_pct=40)
    reference_tx, fast_tx = DroneCanNode(20), DroneCanNode(20)
    frames = fast_tx.encode(esc_status_value(3, **args))
    assert reference_tx.encode(esc_status(3, **args)) == frames
    rows = _pair("DroneCAN esc.Status x1 build + encode", lambda: reference_tx.encode(esc_status(3, **args)),
                 lambda: fast_tx.encode(esc_status_value(3, **args)), calls=2000, what=f"{len(frames)} frames")
    reference_rx, fast_rx = DroneCanNode(10, fast=False), DroneCanNode(10)

    def receive(node):
        def run():
            for f in frames:
                got = node.decode(f)
            return got
        return run

    fields = fast_dronecan.ESC_STATUS_LAYOUT.fields
    assert tuple(receive(fast_rx)().payload) == tuple(getattr(receive(reference_rx)().payload, n) for n in fields)
    return rows + _pair("DroneCAN esc.Status x1 reassemble + decode", receive(reference_rx), receive(fast_rx), calls=2000,
                        what=f"{len(frames)} frames → fields")


STAGES = [hil_frame_decode, actuator_encode, dronecan_raw_command, dronecan_esc_status, dronecan_esc_status_node]
