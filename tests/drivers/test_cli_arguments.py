"""Every subcommand fed bad arguments: one line on stderr naming the argument, exit 2, never a
traceback, and no process started. In-process through ``drivers.cli.main``; one case as a
user runs it, in a subprocess, to hold the entry point to the same."""

from __future__ import annotations

import argparse
import os
import shutil
import struct
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from drivers.cli import build_parser, main
from drivers.recorder import FILES

ROOT = Path(__file__).resolve().parents[2]
REAL_POPEN = subprocess.Popen
GOLDEN = ROOT / "tests" / "golden"


@pytest.fixture(scope="module")
def files(tmp_path_factory) -> dict[str, str]:
    """Bad inputs on disk, by the name the table gives them in braces."""
    d = tmp_path_factory.mktemp("bad")
    rng = np.random.default_rng(17)
    (d / "empty").write_bytes(b"")
    (d / "junk.npz").write_bytes(rng.bytes(300))
    np.save(d / "array.npy", np.zeros(3))
    np.savez(d / "no-t.npz", tau=np.zeros((2, 6)))
    (d / "folder").mkdir()
    (d / "not-toml.toml").write_text("[tolerances\n")
    (d / "tolerances.toml").write_text("[tolerances]\nwarp = 1.0\n")
    (d / "bad-key").write_bytes(b"\xff\xfe" * 20)  # neither 32 bytes, nor hex, nor UTF-8 text
    (d / "links.toml").write_text("[thrusters]\nlink = \"pigeon\"\n")
    (d / "no-meta").mkdir()
    (d / "no-meta" / FILES["hil"]).write_bytes(b"")
    return {name: str(d / name) for name in ("empty", "junk.npz", "array.npy", "no-t.npz", "folder", "not-toml.toml", "tolerances.toml",
                                              "bad-key", "links.toml", "no-meta")} | {"missing": str(d / "missing"), "nowhere": str(d / "no" / "x.npz")}


@pytest.fixture(autouse=True)
def no_process(monkeypatch):
    """A bad argument is refused before anything starts: no pilot, no plant."""

    def refuse(*args, **kwargs):
        raise AssertionError(f"a process was started: {args[0] if args else kwargs}")

    monkeypatch.setattr(subprocess, "Popen", refuse)


# (argv, the words the one line must hold: the argument, the value given or what is wrong)
BAD = [
    (["frobnicate"], ["COMMAND", "frobnicate"]),
    # compare
    (["compare"], ["scenario", "required"]),
    (["compare", "nosuch"], ["scenario", "nosuch", "seed-path1"]),
    (["compare", "{missing}.toml"], ["scenario", "{missing}.toml", "no such file"]),
    (["compare", "{folder}/"], ["scenario", "{folder}", "a folder"]),
    (["compare", "seed-path1", "--laws", "lqr"], ["--laws", "lqr", "computed-torque"]),
    (["compare", "seed-path1", "--actuators", "magic"], ["--actuators", "magic"]),
    (["compare", "seed-path1", "--estimation", "guess"], ["--estimation", "guess"]),
    (["compare", "seed-path1", "--out", "{empty}"], ["--out", "{empty}", "not a folder"]),
    # consistency
    (["consistency", "seed-path1", "--runs", "0"], ["--runs", "'0'", ">= 1"]),
    (["consistency", "seed-path1", "--runs", "2.5"], ["--runs", "'2.5'"]),
    (["consistency", "seed-path1", "--duration", "nan"], ["--duration", "'nan'"]),
    (["consistency", "seed-path1", "--times", "4", "20"], ["--times", "20 s", "--duration 12"]),
    (["consistency", "seed-path1", "--accel-psd", "0.02", "0.02", "0.02", "0", "0", "-1"], ["--accel-psd", "'-1'", ">= 0"]),
    (["consistency", "seed-path1", "--accel-psd", "0.02"], ["--accel-psd", "6"]),
    (["consistency", "seed-path1", "--law", "foo"], ["--law", "foo", "pd"]),
    # sim
    (["sim", "seed-path1-t200", "--duration", "nan"], ["--duration", "'nan'", "> 0"]),
    (["sim", "seed-path1-t200", "--duration", "-5"], ["--duration", "'-5'"]),
    (["sim", "seed-path1-t200", "--duration", "1e999"], ["--duration", "'1e999'", "finite"]),
    (["sim", "seed-path1-t200", "--realtime", "--speed", "-1"], ["--speed", "'-1'", "> 0"]),
    (["sim", "seed-path1-t200", "--realtime", "--speed", "0"], ["--speed", "'0'"]),
    (["sim", "seed-path1-t200", "--speed", "2"], ["--speed", "--realtime"]),
    (["sim", "seed-path1-t200", "--truth-rate", "0"], ["--truth-rate", "'0'"]),
    (["sim", "seed-path1-t200", "--reply-timeout", "soon"], ["--reply-timeout", "'soon'"]),
    (["sim", "seed-path1-t200", "--hil", "tcp:127.0.0.1:5760"], ["--hil", "tcp:127.0.0.1:5760", "udpout:HOST:PORT"]),
    (["sim", "seed-path1-t200", "--hil", "udpout:127.0.0.1:0"], ["--hil", "udpout:127.0.0.1:0", "port must be in 1..65535"]),
    (["sim", "seed-path1-t200", "--hil", "udpout:127.0.0.1:x"], ["--hil", "port"]),
    (["sim", "seed-path1-t200", "--links", "nosuch"], ["--links", "nosuch", "sitl-can"]),
    (["sim", "seed-path1-t200", "--links", "{links.toml}"], ["--links", "{links.toml}", "pigeon"]),
    (["sim", "seed-path1-t200", "--truth", "{nowhere}"], ["--truth", "{nowhere}", "no folder"]),
    (["sim", "seed-path1-t200", "--tlog", "{folder}"], ["--tlog", "{folder}", "a folder"]),
    (["sim", "seed-path1"], ["ideal actuators", "seed-path1-t200"]),  # past parsing: the scenario's own check
    # pilot
    (["pilot"], ["--autopilot", "scenario"]),
    (["pilot", "seed-path1-t200", "--autopilot", "bluerov2-heavy"], ["--autopilot", "not both"]),
    (["pilot", "--autopilot", "nosuch"], ["--autopilot", "nosuch", "bluerov2-heavy"]),
    (["pilot", "seed-path1-t200", "--law", "foo"], ["--law", "foo", "computed-torque"]),
    (["pilot", "seed-path1-t200", "--gcs-sysid", "300"], ["--gcs-sysid", "'300'", "1..255"]),
    (["pilot", "seed-path1-t200", "--gcs-sysid", "255", "0"], ["--gcs-sysid", "'0'", "1..255"]),
    (["pilot", "seed-path1-t200", "--signing-key", "{missing}"], ["--signing-key", "{missing}", "no such file"]),
    (["pilot", "seed-path1-t200", "--signing-key", "{empty}"], ["--signing-key", "{empty}", "empty"]),
    (["pilot", "seed-path1-t200", "--signing-key", "{folder}"], ["--signing-key", "{folder}", "a folder"]),
    (["pilot", "seed-path1-t200", "--signing-key", "{bad-key}"], ["--signing-key", "{bad-key}", "not a signing key"]),
    (["pilot", "seed-path1-t200", "--signing-link-id", "256"], ["--signing-link-id", "'256'", "0..255"]),
    (["pilot", "seed-path1-t200", "--signing-link-id", "3"], ["--signing-link-id", "--signing-key"]),
    (["pilot", "seed-path1-t200", "--allow-unsigned"], ["--allow-unsigned", "--signing-key"]),
    (["pilot", "seed-path1-t200", "--gcs", "udpout:127.0.0.1:99999"], ["--gcs", "99999", "65535"]),
    (["pilot", "seed-path1-t200", "--hil", "udpin::14560"], ["--hil", "udpin::14560", "no host"]),
    (["pilot", "seed-path1-t200", "--duration", "0"], ["--duration", "'0'", "> 0"]),
    (["pilot", "seed-path1-t200", "--links", "nosuch"], ["--links", "nosuch"]),
    (["pilot", "seed-path1-t200", "--params", "{folder}"], ["--params", "{folder}", "a folder"]),
    (["pilot", "seed-path1-t200", "--record", "{nowhere}"], ["--record", "{nowhere}", "no folder"]),
    (["pilot", "seed-path1-t200", "--hil-tlog", "{nowhere}"], ["--hil-tlog", "{nowhere}", "no folder"]),
    (["pilot", "seed-path1-t200", "--record-dir", "{empty}"], ["--record-dir", "{empty}", "not a folder"]),
    # run: every law checked before a process starts (the autouse fixture holds that)
    (["run", "seed-path1-t200", "--law", "foo"], ["--law", "foo", "known:", "computed-torque"]),
    (["run", "seed-path1-t200", "--laws", "pd", "foo"], ["--laws", "foo"]),
    (["run", "seed-path1-t200", "--law", "pd", "--laws", "pd"], ["--law", "--laws", "not both"]),
    (["run", "nosuch"], ["scenario", "nosuch", "seed-path1-t200"]),
    (["run", "seed-path1-t200", "--links", "nosuch"], ["--links", "nosuch"]),
    (["run", "seed-path1-t200", "--out", "{empty}"], ["--out", "{empty}", "not a folder"]),
    (["run", "seed-path1", "--out", "{folder}/run"], ["seed-path1", "ideal actuators", "auvbridge compare seed-path1"]),
    (["run", "seed-path1-t200", "--gcs-client", "udpout:127.0.0.1:14550"], ["--gcs-client", "only for a swarm"]),
    (["run", "swarm-triangle", "--gcs-client", "udpin:127.0.0.1:14550"], ["--gcs-client", "udpout:HOST:PORT"]),
    (["run", "swarm-triangle", "--gcs-client", "udpout:127.0.0.1:0"], ["--gcs-client", "port must be in 1..65535"]),
    (["run", "swarm-triangle", "--laws", "pd", "computed-torque"], ["one law on every vehicle", "--law"]),
    (["compare", "swarm-triangle"], ["a swarm, not one vehicle", "auvbridge run swarm-triangle"]),
    (["campaign", "swarm-triangle-comms", "--resume"], ["--resume", "runs whole"]),
    # replay
    (["replay"], ["record", "required"]),
    (["replay", "{missing}"], ["record", "{missing}", "no such file or folder"]),
    (["replay", "{no-meta}"], ["{no-meta}", "record.toml"]),  # past parsing: not a flight record
    (["replay", str(GOLDEN / "path1-pd"), "--golden", "{missing}.npz"], ["--golden", "{missing}.npz", "no such file", "--update-golden"]),
    (["replay", str(GOLDEN / "path1-pd"), "--golden", "{empty}"], ["--golden", "{empty}", "empty file"]),
    (["replay", str(GOLDEN / "path1-pd"), "--golden", "{junk.npz}"], ["--golden", "{junk.npz}", "not an .npz"]),
    (["replay", str(GOLDEN / "path1-pd"), "--golden", "{array.npy}"], ["--golden", "{array.npy}", "one array"]),
    (["replay", str(GOLDEN / "path1-pd"), "--golden", "{no-t.npz}"], ["--golden", "{no-t.npz}", "no field t"]),
    (["replay", str(GOLDEN / "path1-pd"), "--golden", "{folder}"], ["--golden", "{folder}", "a folder"]),
    (["replay", str(GOLDEN / "path1-pd"), "--update-golden"], ["--update-golden", "--golden"]),
    (["replay", str(GOLDEN / "path1-pd"), "--tolerances", "{missing}"], ["--tolerances", "{missing}", "no such file"]),
    (["replay", str(GOLDEN / "path1-pd"), "--tolerances", "{not-toml.toml}"], ["--tolerances", "{not-toml.toml}", "TOML"]),
    (["replay", str(GOLDEN / "path1-pd"), "--tolerances", "{tolerances.toml}"], ["--tolerances", "{tolerances.toml}", "warp"]),
    (["replay", str(GOLDEN / "path1-pd"), "--out", "{nowhere}"], ["--out", "{nowhere}", "no folder"]),
    # ardusub-log
    (["ardusub-log", "{missing}.tlog"], ["log", "{missing}.tlog", "no such file"]),
    (["ardusub-log", "{folder}"], ["log", "{folder}", "a folder"]),
    (["ardusub-log", "{empty}", "--out", "{empty}"], ["--out", "{empty}", "not a folder"]),
    # campaign
    (["campaign", "nosuch"], ["campaign", "nosuch", "seed-path1-model-error"]),
    (["campaign", "seed-path1-model-error", "--workers", "0"], ["--workers", "'0'", ">= 1"]),
    (["campaign", "seed-path1-model-error", "--out", "{empty}"], ["--out", "{empty}", "not a folder"]),
    # show-vehicle
    (["show-vehicle", "nosuch"], ["vehicle", "nosuch", "bluerov2-heavy"]),
    (["show-vehicle", "seed-auv", "--fidelity", "best"], ["--fidelity", "best"]),
]


def _filled(words: list[str], files: dict[str, str]) -> list[str]:
    out = []
    for word in words:
        for name, path in files.items():
            word = word.replace("{" + name + "}", path)
        out.append(word)
    return out


def _one_line(capsys) -> str:
    err = capsys.readouterr().err
    assert "Traceback" not in err
    lines = err.strip("\n").splitlines()
    assert len(lines) == 1, err
    return lines[0]


@pytest.mark.parametrize(("argv", "words"), BAD, ids=[" ".join(argv) for argv, _ in BAD])
def test_a_bad_argument_is_answered_in_one_line_and_exit_2(argv, words, files, capsys):
    status = main(_filled(argv, files))
    line = _one_line(capsys)
    assert status == 2, line
    assert line.startswith("auvbridge")
    for word in _filled(words, files):
        assert word in line, f"{word!r} not in {line!r}"


def test_every_subcommand_is_in_the_table():
    sub = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    fed = {argv[0] for argv, _ in BAD}
    assert set(sub.choices) - {"list"} <= fed  # list takes no arguments


@pytest.fixture(scope="module")
def random_record(tmp_path_factory) -> Path:
    """The record of path1-pd with its tlogs replaced: HIL by random bytes, GCS by whole tlog
    records whose packets are random (a framing that reads, contents that do not), no CAN log."""
    folder = tmp_path_factory.mktemp("random") / "record"
    shutil.copytree(GOLDEN / "path1-pd", folder)
    meta = folder / FILES["meta"]
    meta.write_text(meta.read_text().replace('scenario = "../scenarios/', f'scenario = "{GOLDEN}/scenarios/'))
    rng = np.random.default_rng(5)
    (folder / FILES["hil"]).write_bytes(bytes(9) + rng.bytes(20_000))  # a time, then no packet start: no tlog record
    heartbeat = b"\xfd" + bytes([9]) + b"\x00" + rng.bytes(4) + bytes(3)  # message id 0, 9 bytes of payload
    framed = [heartbeat + rng.bytes(9 + 2) for _ in range(25)]  # a wrong checksum
    framed += [b"\xfd" + bytes([20]) + b"\x00" + rng.bytes(9 + 20) for _ in range(25)]  # a random message id
    (folder / FILES["gcs"]).write_bytes(b"".join(struct.pack(">Q", 1_000_000 + 10_000 * i) + packet for i, packet in enumerate(framed)))
    (folder / FILES["can"]).unlink()
    return folder


def test_a_record_of_random_bytes_exits_non_zero_saying_what_it_found(random_record, capsys):
    status = main(["replay", str(random_record)])
    line = _one_line(capsys)
    assert status == 2
    assert "no valid input" in line and str(random_record) in line
    assert f"{FILES['hil']}: 20009 bytes, 0 records, unreadable from its first byte" in line
    assert f"{FILES['gcs']}: {25 * (8 + 21) + 25 * (8 + 32)} bytes, 50 records (25 not MAVLink, 25 unknown messages)" in line
    assert f"{FILES['can']}: absent" in line


def test_a_good_replay_is_still_answered(capsys):
    case = GOLDEN / "path1-pd"
    assert main(["replay", str(case), "--golden", str(case / "golden.npz")]) == 0
    assert "outputs match" in capsys.readouterr().out


def test_the_help_says_where_run_writes_the_record_replay_reads(capsys):
    from drivers.cli import EPILOG

    assert "auvbridge replay out/run/record" in EPILOG and "out/run-SCENARIO-UTC" in EPILOG and "OUT/LAW/record" in EPILOG
    assert main(["run", "--help"]) == 0
    text = " ".join(capsys.readouterr().out.split())
    assert "flight record" in text and "auvbridge replay" in text and "OUT/LAW/record" in text
    consistency = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction)).choices["consistency"]
    helps = {action.dest: action.help for action in consistency._actions}
    assert "(default 30)" in helps["runs"] and "(default computed-torque)" in helps["law"]


def test_as_a_user_runs_it_no_traceback(monkeypatch):
    monkeypatch.setattr(subprocess, "Popen", REAL_POPEN)  # this one process is the point
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    proc = subprocess.run([sys.executable, "-m", "drivers.cli", "sim", "seed-path1-t200", "--duration", "nan"],
                          cwd=ROOT, env=env, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert proc.stderr.strip().splitlines() == ["auvbridge sim: error: argument --duration: expected a finite number of seconds > 0, got 'nan' "
                                                "(see auvbridge sim --help)"]
