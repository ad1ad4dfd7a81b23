"""The CAN link on real python-can buses (``virtual`` in process, ``udp_multicast`` on
loopback, SocketCAN ``vcan0`` when the machine has one): frames go across unchanged, and
what goes wrong on a bus (error frames, 11-bit frames, a full transmit queue, a failing
send or receive) is counted while the caller goes on."""

from __future__ import annotations

import errno
import os
import socket
from pathlib import Path

import can
import pytest

from autopilot.errors import AuvbridgeError, ConfigError
from drivers.can.bus import CanConfig, CanFrame, CanLink, CanLinkError, can_config_from_table
from drivers.can.dronecan_codec import RAW_COMMAND, DroneCanNode, raw_command

UDP_GROUP = "239.74.163.2"


def _enobufs() -> can.CanOperationError:
    # what python-can's SocketCAN driver raises when the kernel's transmit queue is full
    return can.CanOperationError(f"Failed to transmit: {os.strerror(errno.ENOBUFS)}", errno.ENOBUFS)


class FlakySend:
    """Wraps a real bus's ``send``: raises the scheduled errors first, then sends."""

    def __init__(self, real_send, errors):
        self.real_send = real_send
        self.errors = list(errors)
        self.calls = 0

    def __call__(self, msg, timeout=None):
        self.calls += 1
        if self.errors:
            exc = self.errors.pop(0)
            if exc is not None:
                raise exc
        return self.real_send(msg, timeout=timeout)


class AlwaysFails:
    def __init__(self, make_error):
        self.make_error = make_error
        self.calls = 0

    def __call__(self, *args, **kwargs):
        self.calls += 1
        raise self.make_error()


@pytest.fixture
def channel(request) -> str:
    # python-can's virtual channels are process-global: one per test
    return f"auvbridge-test-{request.node.nodeid}"


@pytest.fixture
def link(channel):
    lk = CanLink(CanConfig(interface="virtual", channel=channel, node_id=10, retry_wait_s=0.0))
    yield lk
    lk.close()


@pytest.fixture
def peer(channel):
    bus = can.Bus(interface="virtual", channel=channel)
    yield bus
    bus.shutdown()


def recv_all(link: CanLink, want: int, *, polls: int = 40, poll_s: float = 0.05) -> list[CanFrame]:
    out: list[CanFrame] = []
    for _ in range(polls):
        out += link.recv(poll_s)
        if len(out) >= want:
            break
    return out


def peer_recv_all(bus, want: int, *, polls: int = 40, poll_s: float = 0.05) -> list[can.Message]:
    out = []
    for _ in range(polls):
        msg = bus.recv(poll_s)
        if msg is not None:
            out.append(msg)
        if len(out) >= want:
            break
    return out


def good_frames(values=(100, -200, 300)) -> list[CanFrame]:
    return DroneCanNode(20).encode(raw_command(list(values)))


# --------------------------------------------------------------------------------------
# config


def test_config_defaults_follow_the_interface():
    assert can_config_from_table({}) == CanConfig()
    udp = can_config_from_table({"interface": "udp_multicast", "port": 43113})
    assert (udp.channel, udp.port, udp.hop_limit) == (UDP_GROUP, 43113, 0)
    assert can_config_from_table({"interface": "socketcan"}).channel == "can0"


@pytest.mark.parametrize(
    "raw, key",
    [({"node_id": 0}, "can.node_id"), ({"node_id": 128}, "can.node_id"), ({"port": 0}, "can.port"),
     ({"send_retries": -1}, "can.send_retries"), ({"hop_limit": 256}, "can.hop_limit")],
)
def test_config_out_of_range_names_file_and_key(raw, key):
    with pytest.raises(ConfigError) as err:
        can_config_from_table(raw, source="links/x.toml")
    assert err.value.key == key
    assert "links/x.toml" in str(err.value)


def test_config_rejects_a_misspelt_key():
    with pytest.raises(ConfigError, match="nodeid"):
        can_config_from_table({"nodeid": 3})


def test_bus_kwargs_per_interface():
    udp = CanConfig(interface="udp_multicast", channel=UDP_GROUP, port=5000).bus_kwargs()
    assert udp == {"interface": "udp_multicast", "channel": UDP_GROUP, "hop_limit": 0, "port": 5000}
    assert CanConfig(interface="virtual").bus_kwargs()["receive_own_messages"] is False
    # SocketCAN's bitrate belongs to the kernel (ip link), not to the socket
    assert "bitrate" not in CanConfig(interface="socketcan", channel="can0").bus_kwargs()
    assert CanConfig(interface="pcan", channel="PCAN_USBBUS1", bitrate=500_000).bus_kwargs()["bitrate"] == 500_000


# --------------------------------------------------------------------------------------
# opening


def test_unknown_interface_is_wrapped_in_our_error():
    with pytest.raises(CanLinkError) as err:
        CanLink(CanConfig(interface="no_such_interface"))
    assert isinstance(err.value, ConnectionError) and isinstance(err.value, AuvbridgeError)
    assert isinstance(err.value.__cause__, can.CanError)
    assert "no_such_interface" in str(err.value)


def test_socketcan_without_that_interface_is_wrapped_in_our_error():
    name = "auvnone0"
    assert not Path(f"/sys/class/net/{name}").exists()
    with pytest.raises(CanLinkError, match=name):
        CanLink(CanConfig(interface="socketcan", channel=name))


# --------------------------------------------------------------------------------------
# virtual bus: frames across, faults counted


def test_frames_go_out_as_extended_messages_unchanged(link, peer):
    frames = good_frames((8191, -8191, 0, 1, -1, 4096, -4096, 1234))
    assert len(frames) == 3
    assert link.send(frames) == 3
    got = peer_recv_all(peer, 3)
    assert [(m.arbitration_id, bytes(m.data), m.is_extended_id) for m in got] == [(f.can_id, f.data, True) for f in frames]
    assert link.counters.sent == 3 and link.counters.send_failed == 0


def test_frames_come_in_with_their_timestamps(link, peer):
    frames = good_frames()
    for f in frames:
        peer.send(can.Message(arbitration_id=f.can_id, data=f.data, is_extended_id=True))
    got = recv_all(link, len(frames))
    assert [(g.can_id, g.data) for g in got] == [(f.can_id, f.data) for f in frames]
    assert all(g.timestamp_s > 0 for g in got)
    assert link.counters.received == len(frames)


def test_recv_with_nothing_there_returns_empty(link):
    assert link.recv(0.0) == []
    assert link.recv(0.01) == []


def test_error_frames_and_standard_ids_are_counted_and_skipped(link, peer):
    peer.send(can.Message(is_error_frame=True))
    peer.send(can.Message(arbitration_id=0x123, data=b"\x01\x02", is_extended_id=False))
    peer.send(can.Message(is_error_frame=True))
    peer.send(can.Message(arbitration_id=0x7FF, data=b"", is_extended_id=False))
    peer.send(can.Message(arbitration_id=0x0804060A, is_extended_id=True, is_remote_frame=True, dlc=0))
    frames = good_frames()
    for f in frames:
        peer.send(can.Message(arbitration_id=f.can_id, data=f.data, is_extended_id=True))
    got = recv_all(link, len(frames))
    assert [g.data for g in got] == [f.data for f in frames]
    c = link.counters
    assert c.error_frames == 2
    assert c.standard_id >= 2  # the two 11-bit frames (a remote frame is skipped too)
    assert c.received == 5 + len(frames)
    # the good transfer still decodes after them
    node = DroneCanNode(10)
    decoded = [r for r in (node.decode(g) for g in got) if r is not None]
    assert [list(r.payload.cmd) for r in decoded] == [[100, -200, 300]]


def test_a_failing_receive_is_counted_and_what_follows_still_arrives(link, peer, monkeypatch):
    real_recv = link.bus.recv
    failures = [can.CanOperationError("bus error"), OSError(errno.ENETDOWN, "down")]

    def flaky_recv(timeout=None):
        if failures:
            raise failures.pop(0)
        return real_recv(timeout)

    monkeypatch.setattr(link.bus, "recv", flaky_recv)
    frames = good_frames()
    for f in frames:
        peer.send(can.Message(arbitration_id=f.can_id, data=f.data, is_extended_id=True))
    got = recv_all(link, len(frames))
    assert [g.data for g in got] == [f.data for f in frames]
    assert link.counters.receive_errors == 2


def test_a_receive_that_always_fails_returns_within_its_bound(link, monkeypatch):
    broken = AlwaysFails(lambda: can.CanOperationError("bus off"))
    monkeypatch.setattr(link.bus, "recv", broken)
    assert link.recv(0.01, max_frames=50) == []
    assert broken.calls == 50 and link.counters.receive_errors == 50


@pytest.mark.parametrize(
    "transient",
    [_enobufs(),
     can.CanOperationError(f"Failed to transmit: {os.strerror(errno.EAGAIN)}", errno.EAGAIN),
     can.CanOperationError("Transmit buffer full")],  # SocketCAN's message when select() times out
    ids=["ENOBUFS", "EAGAIN", "buffer-full"],
)
def test_a_full_transmit_queue_is_retried_then_the_frame_goes(link, peer, monkeypatch, transient):
    flaky = FlakySend(link.bus.send, [transient, transient])
    monkeypatch.setattr(link.bus, "send", flaky)
    frames = good_frames((5,))
    assert link.send(frames) == 1
    assert (link.counters.sent, link.counters.send_retries, link.counters.send_failed) == (1, 2, 0)
    assert flaky.calls == 3
    assert [bytes(m.data) for m in peer_recv_all(peer, 1)] == [frames[0].data]


def test_a_queue_that_stays_full_drops_after_the_configured_retries(channel, peer, monkeypatch):
    lk = CanLink(CanConfig(interface="virtual", channel=channel, send_retries=3, retry_wait_s=0.0))
    broken = AlwaysFails(_enobufs)
    monkeypatch.setattr(lk.bus, "send", broken)
    frames = good_frames((8191, -8191, 0, 1, -1, 4096, -4096, 1234))
    assert lk.send(frames) == 0  # no raise
    assert broken.calls == 3 * (3 + 1)  # each frame: one try and three retries, no more
    assert (lk.counters.sent, lk.counters.send_retries, lk.counters.send_failed) == (0, 9, 3)
    # the queue drains: the next send goes through
    monkeypatch.undo()
    assert lk.send(frames) == 3
    assert len(peer_recv_all(peer, 3)) == 3
    lk.close()


def test_no_retries_when_configured_so(channel, monkeypatch):
    lk = CanLink(CanConfig(interface="virtual", channel=channel, send_retries=0))
    broken = AlwaysFails(_enobufs)
    monkeypatch.setattr(lk.bus, "send", broken)
    assert lk.send(good_frames((1,))) == 0
    assert broken.calls == 1 and lk.counters.send_retries == 0 and lk.counters.send_failed == 1
    lk.close()


@pytest.mark.parametrize(
    "error",
    [lambda: can.CanOperationError(f"Failed to transmit: {os.strerror(errno.ENETDOWN)}", errno.ENETDOWN),
     lambda: can.CanOperationError("Could not send message to one or more recipients"),
     lambda: can.CanTimeoutError("timed out")],
    ids=["ENETDOWN", "virtual-recipient", "timeout"],
)
def test_other_send_errors_are_counted_without_retry(link, peer, monkeypatch, error):
    broken = AlwaysFails(error)
    monkeypatch.setattr(link.bus, "send", broken)
    assert link.send(good_frames((1, 2))) == 0
    assert broken.calls == 1 and link.counters.send_retries == 0 and link.counters.send_failed == 1
    monkeypatch.undo()
    assert link.send(good_frames((3,))) == 1
    assert len(peer_recv_all(peer, 1)) == 1


def test_sending_on_a_closed_bus_is_counted_not_raised(link):
    link.bus.shutdown()
    assert link.send(good_frames((1,))) == 0
    assert link.counters.send_failed == 1 and link.counters.send_retries == 0
    link.close()  # a second close is harmless


# --------------------------------------------------------------------------------------
# udp_multicast: two links in this process, on loopback only


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def udp_pair():
    port = free_udp_port()
    links = []
    try:
        for node_id in (10, 20):
            cfg = CanConfig(interface="udp_multicast", channel=UDP_GROUP, port=port, hop_limit=0, node_id=node_id)
            links.append(CanLink(cfg))
    except CanLinkError as exc:
        for lk in links:
            lk.close()
        pytest.skip(f"cannot open python-can udp_multicast on {UDP_GROUP}:{port} here: {exc}")
    yield links[0], links[1], port
    for lk in links:
        lk.close()


def test_udp_multicast_carries_a_raw_command_between_links(udp_pair):
    pilot_link, esc_link, _ = udp_pair
    pilot, esc = DroneCanNode(10), DroneCanNode(20)
    cmd = [100, -200, 300, -400, 500, -600, 700, -800]
    frames = pilot.encode(raw_command(cmd))
    assert pilot_link.send(frames) == len(frames) == 3
    got = recv_all(esc_link, len(frames))
    decoded = [r for r in (esc.decode(g) for g in got) if r is not None]
    assert len(decoded) == 1
    assert (decoded[0].source_node_id, decoded[0].type_name, list(decoded[0].payload.cmd)) == (10, RAW_COMMAND, cmd)
    # udp_multicast loops our own frames back: they are recognised as ours
    echoes = recv_all(pilot_link, len(frames))
    assert all(pilot.decode(e) is None for e in echoes)
    assert pilot.counters.own == len(echoes) == len(frames)


def test_udp_multicast_garbage_datagram_is_counted_and_survived(udp_pair):
    pilot_link, esc_link, port = udp_pair
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL, 0)
        s.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_LOOP, 1)
        s.sendto(b"\xc1 not msgpack", (UDP_GROUP, port))  # 0xc1 is never valid msgpack
    errors = 0
    for _ in range(40):
        esc_link.recv(0.05)
        errors = esc_link.counters.receive_errors
        if errors:
            break
    assert errors == 1
    frames = DroneCanNode(10).encode(raw_command([7]))
    assert pilot_link.send(frames) == 1
    got = recv_all(esc_link, 1)
    assert [g.data for g in got] == [frames[0].data]


class _SocketWithFullBuffer:
    """Stands in for a udp_multicast bus's socket: ``sendto`` fails with ENOBUFS the first
    ``failures`` times, as a full socket buffer does, then sends."""

    def __init__(self, sock, failures: int):
        self._sock = sock
        self.failures = failures

    def sendto(self, data, address):
        if self.failures > 0:
            self.failures -= 1
            raise OSError(errno.ENOBUFS, os.strerror(errno.ENOBUFS))
        return self._sock.sendto(data, address)

    def __getattr__(self, name):
        return getattr(self._sock, name)


def test_udp_multicast_full_socket_buffer_is_retried(udp_pair):
    pilot_link, esc_link, _ = udp_pair
    multicast = pilot_link.bus._multicast
    real_socket = multicast._socket
    multicast._socket = _SocketWithFullBuffer(real_socket, failures=1)
    try:
        frames = DroneCanNode(10).encode(raw_command([42]))
        sent = pilot_link.send(frames)
    finally:
        multicast._socket = real_socket
    assert (sent, pilot_link.counters.send_retries, pilot_link.counters.send_failed) == (1, 1, 0)


# --------------------------------------------------------------------------------------
# SocketCAN


def test_socketcan_vcan0_carries_a_raw_command():
    if not Path("/sys/class/net/vcan0").exists():
        pytest.skip("no vcan0 on this machine: sudo modprobe vcan && sudo ip link add dev vcan0 type vcan "
                    "&& sudo ip link set up vcan0")
    try:
        sender = CanLink(CanConfig(interface="socketcan", channel="vcan0", node_id=10))
    except CanLinkError as exc:
        pytest.skip(f"vcan0 exists but cannot be opened: {exc}")
    receiver = CanLink(CanConfig(interface="socketcan", channel="vcan0", node_id=20))
    try:
        cmd = [8191, -8191, 0, 1, -1, 4096, -4096, 1234]
        frames = DroneCanNode(10).encode(raw_command(cmd))
        assert sender.send(frames) == len(frames)
        node = DroneCanNode(20)
        got = recv_all(receiver, len(frames))
        decoded = [r for r in (node.decode(g) for g in got) if r is not None]
        assert [list(r.payload.cmd) for r in decoded] == [cmd]
    finally:
        sender.close()
        receiver.close()
