"""The plant or the pilot killed with kill -9 in a real-time SITL: the other side stops the
thrusters within its timeout and says so."""

from __future__ import annotations

import signal
import subprocess
import sys
import time

from drivers.mavlink.protocol import dialect
from drivers.run import ScriptedGcs, free_udp_port

CLI = [sys.executable, "-m", "drivers.cli"]


def start(gcs: ScriptedGcs, hil: int):
    pilot = subprocess.Popen(CLI + ["pilot", "seed-path1-t200", "--hil", f"udpin:127.0.0.1:{hil}", "--gcs", f"udpout:127.0.0.1:{gcs.port}"],
                             stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    sim = subprocess.Popen(CLI + ["sim", "seed-path1-t200", "--realtime", "--duration", "60", "--hil", f"udpout:127.0.0.1:{hil}"],
                           stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    gcs.wait_for("HEARTBEAT", 60.0)
    gcs.wait_for("LOCAL_POSITION_NED", 30.0)  # frames flow
    assert gcs.set_mode(3) == dialect.MAV_RESULT_ACCEPTED and gcs.arm(True) == dialect.MAV_RESULT_ACCEPTED
    gcs.pump(1.0)
    return pilot, sim


def stop(*procs):
    for p in procs:
        if p.poll() is None:
            p.kill()
        p.wait()


def test_the_plant_killed_the_pilot_says_so_within_its_timeout():
    gcs = ScriptedGcs()
    pilot, sim = start(gcs, free_udp_port())
    try:
        sim.send_signal(signal.SIGKILL)
        killed = time.monotonic()
        msg = gcs.wait_for("STATUSTEXT", 5.0, lambda m: "HIL link silent" in m.text)
        said = time.monotonic() - killed
        assert msg.severity == dialect.MAV_SEVERITY_CRITICAL
        assert 1.0 <= said <= 1.0 + 0.3  # its 1 s, plus its housekeeping period and the link
    finally:
        stop(sim, pilot)
        gcs.close()


def test_the_pilot_killed_the_plant_stops_the_thrusters_within_its_timeout():
    gcs = ScriptedGcs()
    pilot, sim = start(gcs, free_udp_port())
    try:
        pilot.send_signal(signal.SIGKILL)
        time.sleep(1.5)
        sim.send_signal(signal.SIGTERM)
        out, _ = sim.communicate(timeout=20)
    finally:
        stop(sim, pilot)
        gcs.close()
    line = next((l for l in out.splitlines() if "no actuator commands for 0.5 s" in l), None)
    assert line is not None, out[-500:]


def test_a_stalled_control_loop_is_caught_by_the_watchdog(tmp_path):
    """The loop stands still for 2 s while armed: the watchdog sends neutral commands itself
    (within its 0.5 s and one period), and when the loop turns again it disarms, latches and
    says so."""
    from drivers.pilot import Pilot
    from drivers.replay import OfflineLink
    from autopilot.loop import Mode
    from sitl.scenario import load_scenario

    hil = OfflineLink()
    pilot = Pilot(load_scenario("seed-path1-t200"), "computed-torque", hil=None, gcs=None, hil_link=hil, gcs_link=OfflineLink(), log=lambda *_: None)
    pilot.autopilot.set_mode(Mode.MANUAL)
    assert pilot.autopilot.arm()[0]
    pilot.alive()
    stalled_at = time.monotonic()
    pilot.watchdog.start()
    try:
        deadline = stalled_at + 3.0
        while not hil.sent and time.monotonic() < deadline:  # the loop "stalls": nobody calls alive()
            time.sleep(0.01)
        first_neutral = time.monotonic() - stalled_at
        time.sleep(max(0.0, 2.0 - (time.monotonic() - stalled_at)))
        pilot.alive()  # the loop turns again
    finally:
        pilot.watchdog.stop()
    assert hil.sent, "the watchdog sent nothing"
    assert 0.5 <= first_neutral <= 0.5 + 0.05 + 0.05  # its timeout, its period, and the scheduler
    msg = dialect.MAVLink(None).parse_char(hil.sent[0])
    assert msg.get_type() == "HIL_ACTUATOR_CONTROLS" and not msg.mode & dialect.MAV_MODE_FLAG_SAFETY_ARMED and max(map(abs, msg.controls)) == 0.0
    assert len(hil.sent) >= 25  # it kept the thrusters neutral through the stall (every 50 ms)
    assert not pilot.autopilot.armed and pilot.autopilot.failsafe_active() == ["watchdog"]
    assert any("Failsafe watchdog: control loop stalled" in e.text for e in pilot.autopilot.events)
