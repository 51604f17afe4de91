"""SIGKILL of the daemon while it drives, with its ODrive nodes in ANOTHER process: the set-up the
test and the benchmark share, and the probe that measures it.

Inside a private network namespace (:mod:`harness.netns`) ``intentbot sim`` runs the simulated
nodes on python-can ``udp_multicast`` (:func:`sim_command`), and the probe (:func:`probe_command`,
this module's ``main``) starts the daemon (``intentbot run --config CFG``: a real-robot style
config, :func:`robot_config`, whose CAN is the same multicast group), drives the wheels by teleop
over zenoh until every wheel turns, SIGKILLs the daemon, and listens on the bus: the nodes'
encoder estimates (every 10 ms) and heartbeats (every 100 ms) say when every wheel's velocity is
zero and every axis IDLE. It prints one JSON line: seconds from the kill to those moments
(``time.monotonic`` of the probe, which sent the kill), from the last setpoint seen on the bus to
the wheels at zero (what the watchdog counts), and the last host frame seen after the kill.

``python -m harness.sigkill --group 239.74.163.21 --config robot.toml --port 7501 [--record F.mcap]``
"""
from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

IDLE, CLOSED_LOOP = 1, 8
WATCHDOG_S = 0.2  # the simulated nodes' axis watchdog timeout
HEARTBEAT_S = 0.1  # the nodes' heartbeat period
GROUP = "239.74.163.21"  # the multicast group of the simulated CAN bus


def robot_config(tmp_path: Path) -> Path:
    """The shipped real-robot config with CAN on the multicast group and the camera a folder of
    one PNG (real OpenCV decoding; the camera plays it and ends: the daemon goes on without it).
    Written into ``tmp_path``; returns the TOML file's path."""
    import cv2
    import numpy as np

    from robot.config import SAMPLE_REAL

    frames = tmp_path / "frames"
    frames.mkdir()
    cv2.imwrite(str(frames / "0000.png"), np.full((240, 320, 3), 90, np.uint8))
    text = SAMPLE_REAL.read_text()
    text = text.replace('interface = "socketcan"', 'interface = "udp_multicast"').replace('channel = "can0"', f'channel = "{GROUP}"')
    text = text.replace('device = "/dev/v4l/by-id/usb-046d_HD_Pro_Webcam_C920-video-index0"', f'device = "{frames}"')
    if GROUP not in text or str(frames) not in text:
        raise RuntimeError("the shipped real-robot config no longer has the CAN and camera lines this replaces")
    path = tmp_path / "robot.toml"
    path.write_text(text)
    return path


def sim_command(seconds: float = 18.0) -> list[str]:
    """``intentbot sim`` with the simulated nodes on the multicast group, watchdog ``WATCHDOG_S``."""
    return [sys.executable, "-m", "intentbot.cli", "sim", "--can-interface", "udp_multicast", "--can-channel", GROUP,
            "--camera", "none", "--performer", "still", "--watchdog", str(WATCHDOG_S), "--seconds", str(seconds),
            "--json"]


def probe_command(config: Path, port: int, record: Path | None = None) -> list[str]:
    """This probe on daemon config ``config``, the daemon listening on tcp/127.0.0.1:``port``."""
    argv = [sys.executable, "-m", "harness.sigkill", "--group", GROUP, "--config", str(config), "--port", str(port)]
    return argv + (["--record", str(record)] if record is not None else [])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--group", required=True)
    ap.add_argument("--config", required=True)
    ap.add_argument("--port", type=int, required=True)
    ap.add_argument("--record", default=None)
    ap.add_argument("--nodes", default="0,1,2")
    args = ap.parse_args(argv)

    from drivers.can_bus import open_bus
    from drivers.odrive import protocol as p
    from robot import wire, zenoh_net

    nodes = {int(n) for n in args.nodes.split(",")}
    bus = open_bus("udp_multicast", args.group)  # refuses to open outside a lo-only namespace
    out: dict = {"ok": False}
    proc = None
    try:
        # 1. the simulated nodes are up (their heartbeats arrive)
        seen: set[int] = set()
        deadline = time.monotonic() + 20.0
        while seen != nodes and time.monotonic() < deadline:
            m = bus.recv(0.1)
            if m is not None and (m.arbitration_id & 0x1F) == p.Cmd.HEARTBEAT:
                seen.add(m.arbitration_id >> 5)
        if seen != nodes:
            out["error"] = f"nodes not heard: {sorted(nodes - seen)}"
            return 1
        # 2. the daemon, driving by teleop until every wheel turns in closed loop
        argv_d = [sys.executable, "-m", "intentbot.cli", "run", "--config", args.config,
                  "--listen", f"tcp/127.0.0.1:{args.port}", "--inference", "external", "--activate"]
        if args.record:
            argv_d += ["--record", args.record]
        proc = subprocess.Popen(argv_d, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        started = json.loads(proc.stdout.readline() or "{}")
        if started.get("state") != "active":
            out["error"] = f"daemon did not start active: {started} {proc.stderr.read()[-2000:] if proc.poll() is not None else ''}"
            return 1
        vel: dict[int, float] = {}
        state: dict[int, int] = {}
        turning_since = None
        last_feed = None  # when the last Set_Input_Vel went by (monotonic s)
        with zenoh_net.open_session(connect=[f"tcp/127.0.0.1:{args.port}"]) as z:
            twist = zenoh_net.Publisher(z, started["robot_id"], "cmd/twist")
            next_cmd = 0.0
            deadline = time.monotonic() + 10.0
            while time.monotonic() < deadline:
                now = time.monotonic()
                if now >= next_cmd:
                    twist.put(wire.TwistCmd(wz=1.5, ttl_s=0.3))
                    next_cmd = now + 0.05
                m = bus.recv(0.01)
                if m is None:
                    continue
                node, cmd = m.arbitration_id >> 5, m.arbitration_id & 0x1F
                if cmd == p.Cmd.SET_INPUT_VEL:  # the daemon's setpoint: it feeds the node's watchdog
                    last_feed = time.monotonic()
                elif cmd == p.Cmd.GET_ENCODER_ESTIMATES and not m.is_remote_frame and len(m.data) == 8:
                    vel[node] = p.decode_telemetry(m).vel_rev_s
                elif cmd == p.Cmd.HEARTBEAT and len(m.data) == 8:
                    state[node] = p.decode_telemetry(m).axis_state
                turning = all(abs(vel.get(n, 0.0)) > 0.3 and state.get(n) == CLOSED_LOOP for n in nodes)
                if not turning:
                    turning_since = None
                elif turning_since is None:
                    turning_since = now
                elif now - turning_since > 0.5:
                    break
            else:
                out["error"] = f"wheels never turned: vel {vel} state {state}"
                return 1
            out["turning_rev_s"] = {str(n): round(v, 3) for n, v in vel.items()}
            # 3. SIGKILL while driving; stop commanding (the operator's link would go on, nothing reads it)
            t_kill, kill_wall = time.monotonic(), time.time()
            os.kill(proc.pid, signal.SIGKILL)
            last_nonzero = {n: t_kill for n in nodes}
            first_idle: dict[int, float] = {}
            last_host = None
            end = t_kill + 2.0
            while time.monotonic() < end:
                m = bus.recv(0.005)
                if m is None:
                    continue
                now = time.monotonic()
                node, cmd = m.arbitration_id >> 5, m.arbitration_id & 0x1F
                if node not in nodes:
                    continue
                if cmd == p.Cmd.GET_ENCODER_ESTIMATES and not m.is_remote_frame and len(m.data) == 8:
                    if p.decode_telemetry(m).vel_rev_s != 0.0:
                        last_nonzero[node] = now
                elif cmd == p.Cmd.HEARTBEAT and len(m.data) == 8:
                    if p.decode_telemetry(m).axis_state == IDLE and node not in first_idle:
                        first_idle[node] = now
                else:  # a host -> node frame still in flight
                    last_host = now
                    if cmd == p.Cmd.SET_INPUT_VEL:
                        last_feed = now
        proc.wait(5)
        out.update({
            "ok": len(first_idle) == len(nodes),
            "daemon_returncode": proc.returncode,
            "kill_to_all_zero_s": max(last_nonzero.values()) - t_kill,
            "kill_to_zero_by_node_s": {str(n): round(t - t_kill, 4) for n, t in last_nonzero.items()},
            "kill_to_all_idle_s": (max(first_idle.values()) - t_kill) if len(first_idle) == len(nodes) else None,
            "last_host_frame_after_kill_s": None if last_host is None else last_host - t_kill,
            # the watchdog counts from the last setpoint the nodes got, which a loaded daemon may
            # have sent a little before the kill
            "last_feed_to_all_zero_s": None if last_feed is None else max(last_nonzero.values()) - last_feed,
            "kill_wall": kill_wall,
        })
        return 0 if out["ok"] else 1
    finally:
        if proc is not None and proc.poll() is None:
            proc.kill()
        bus.shutdown()
        print(json.dumps(out), flush=True)


if __name__ == "__main__":
    sys.exit(main())
