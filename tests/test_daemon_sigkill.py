"""SIGKILL of the daemon while it drives: the wheel nodes live in ANOTHER process (``intentbot
sim`` on python-can udp_multicast, inside a private network namespace whose only interface is lo:
harness/netns.py), so nothing of the daemon survives to stop them; their axis watchdog must. The
probe (harness/sigkill.py) starts the daemon on a real-robot style config, drives by teleop,
kills it and listens on the bus. The MCAP recording the daemon was writing must still open."""
import json
from pathlib import Path

import pytest

from harness import netns
from harness.sigkill import HEARTBEAT_S, WATCHDOG_S, probe_command, robot_config, sim_command
from harness.zenoh import free_port

ROOT = Path(__file__).resolve().parent.parent


@pytest.mark.netns
@pytest.mark.timeout(60)
def test_sigkill_while_driving_the_nodes_watchdog_stops_the_wheels(tmp_path):
    reason = netns.unavailable_reason()
    if reason:
        pytest.skip(reason)
    cfg = robot_config(tmp_path)
    rec = tmp_path / "killed.mcap"
    sim_res, probe_res = netns.run_in_netns([sim_command(), probe_command(cfg, free_port(), rec)],
                                            delays=[0.0, 1.0], timeout=55, cwd=str(ROOT))
    assert probe_res.stdout.strip(), probe_res.stderr[-3000:]
    out = json.loads(probe_res.stdout.strip().splitlines()[-1])
    assert out["ok"], (out, probe_res.stderr[-3000:])
    assert out["daemon_returncode"] == -9  # it really was killed, nothing ran its stop
    assert all(abs(v) > 0.3 for v in out["turning_rev_s"].values())  # the wheels were turning
    # the firmware's behaviour: disarmed after the watchdog timeout, seen within one heartbeat
    assert out["kill_to_all_idle_s"] <= WATCHDOG_S + HEARTBEAT_S + 0.1, out  # 0.1 s: scheduling on 2 loaded cores
    assert out["kill_to_all_zero_s"] <= WATCHDOG_S + HEARTBEAT_S + 0.1, out
    # it was the watchdog, not a stop command: zero a watchdog timeout after the last setpoint
    # (0.02 s: the encoder estimates come every 10 ms)
    assert out["last_feed_to_all_zero_s"] >= WATCHDOG_S - 0.02, out
    assert sim_res.returncode == 0, sim_res.stderr[-2000:]
    sim = json.loads(sim_res.stdout.strip().splitlines()[-1])
    assert all(n["velocity"] == 0.0 and n["axis_state"] == 1 for n in sim["nodes"].values()), sim["nodes"]
    # the recording of a killed daemon: no footer, but it reads, up to at most the last second
    from intentbot.recorder import has_footer, read_recording

    msgs = list(read_recording(rec))
    assert not has_footer(rec) and msgs
    lost_s = out["kill_wall"] - msgs[-1].log_time / 1e9
    assert lost_s <= 1.0, lost_s
    keys = {m.key.split("/", 2)[2] for m in msgs}
    assert {"base/state", "health", "cmd/twist"} <= keys, keys
    print(f"\nSIGKILL -> all wheels at zero {out['kill_to_all_zero_s']:.3f} s "
          f"({out['last_feed_to_all_zero_s']:.3f} s after the last setpoint), all axes IDLE (heartbeat) "
          f"{out['kill_to_all_idle_s']:.3f} s (watchdog {WATCHDOG_S} s + heartbeat {HEARTBEAT_S} s); "
          f"recording lost {lost_s:.3f} s")
