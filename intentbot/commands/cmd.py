"""``intentbot cmd``: an operator's commands to one robot over zenoh, each confirmed by the robot.

* ``intentbot cmd estop --robot ID``: an emergency stop. It goes out at zenoh's real-time priority
  (``Priority.REAL_TIME``), with blocking congestion control (never dropped on a full queue) and
  express (not batched), and is repeated with a fresh stamp every ``--resend`` s until the robot
  confirms it: its ``intentbot/<id>/lifecycle`` says it is no longer active and its
  ``base/state`` says the motors are disarmed and every wheel commanded 0 rev/s, both received
  after the first estop went out. Exit status 0 when confirmed within
  ``--timeout`` s, 1 otherwise, with a message saying what was (not) seen.
* ``intentbot cmd activate|deactivate --robot ID``: a life-cycle request, confirmed by the
  robot's ``lifecycle`` reaching ``active`` / ``configured`` (exit 0), else exit 1.
* ``intentbot cmd twist --vx 0.2 --vy 0 --wz 0 --seconds 2``: a teleop velocity (robot frame:
  m/s, m/s, rad/s) published at ``--rate`` Hz, each message valid for ``--ttl`` s after it
  arrives; after ``--seconds`` a zero twist ends it. If this process dies (Ctrl-C sends a zero
  too), the robot stops by itself when the last message's time to live runs out.

Every command carries the robot's id and a wall-clock stamp: the robot refuses a command
addressed to another robot or stamped outside its ``[commands]`` window, so the operator's and the
robot's clocks must agree (chrony/NTP, docs/deploy.md). All sub-commands take ``--connect`` (the
robot's endpoint, default ``tcp/127.0.0.1:7447``) and ``--zenoh-config`` (the operator's JSON5:
credentials or mTLS certificates, deploy/zenoh/operator*.json5); the session is a zenoh client.
"""
from __future__ import annotations

import argparse
import json
import logging
import math
import signal
import sys
import threading
import time
from dataclasses import dataclass, field

log = logging.getLogger(__name__)

DEFAULT_ROBOT = "observer"
MATCH_TIMEOUT_S = 1.0  # how long to wait for the robot's command subscription before sending anyway
CLOCK_WARN_S = 0.5  # a clock offset to the robot beyond this makes it refuse commands (default max_future_s)


@dataclass
class Confirmation:
    """What the robot reported after a command: ``confirmed``, ``elapsed_s`` from the first put
    to the confirming message (s), the robot's last life-cycle ``state``, its last base state
    (``armed``, ``mode``, per-wheel commanded and measured rev/s), how many ``sent``, why not
    (``detail``) and when the first went out (``t_sent``, s, wall clock)."""

    confirmed: bool
    elapsed_s: float | None
    sent: int
    matched: bool
    state: str | None = None
    armed: bool | None = None
    mode: str | None = None
    commanded: list[float] = field(default_factory=list)
    measured: list[float | None] = field(default_factory=list)
    detail: str = ""
    t_sent: float | None = None  # wall clock (s, time.time()) of the first put

    def to_dict(self) -> dict:
        return {"confirmed": self.confirmed, "elapsed_s": None if self.elapsed_s is None else round(self.elapsed_s, 4),
                "sent": self.sent, "matched": self.matched, "state": self.state, "armed": self.armed,
                "mode": self.mode, "commanded_rev_s": self.commanded, "measured_rev_s": self.measured,
                "detail": self.detail}


def base_stopped(msg) -> bool:
    """A ``base/state`` message says the base is stopped: motors disarmed and every wheel
    commanded 0 rev/s."""
    return (not msg.armed) and all(w.commanded == 0.0 for w in msg.wheels)


class OperatorLink:
    """An operator's view of one robot on an open zenoh ``session``: the newest ``lifecycle`` and
    ``base/state`` it published (with their receive times, s, ``time.time()``), and publishers for
    its commands (the estop one urgent: real-time priority, blocking, express). Close it."""

    def __init__(self, session, robot_id: str):
        from robot import zenoh_net

        self.robot_id = zenoh_net.check_robot_id(robot_id)
        self.session = session
        self._cond = threading.Condition()
        self.lifecycle = None  # newest Received on lifecycle
        self.base = None  # newest Received on base/state
        self._pubs: dict = {}
        self._subs = [zenoh_net.Subscriber(session, zenoh_net.key(robot_id, t), self._on_state)
                      for t in ("lifecycle", "base/state")]

    def _on_state(self, rec) -> None:
        with self._cond:
            if rec.key.endswith("/lifecycle"):
                self.lifecycle = rec
            else:
                self.base = rec
            self._cond.notify_all()

    def publisher(self, topic: str):
        from robot import zenoh_net

        pub = self._pubs.get(topic)
        if pub is None:
            # the estop overtakes everything; a life-cycle request must not be dropped; a twist may
            # be (the next one follows within a period, and the robot stops on its time to live)
            pub = self._pubs[topic] = zenoh_net.Publisher(self.session, self.robot_id, topic,
                                                          urgent=(topic == "cmd/estop"),
                                                          block=(topic == "cmd/lifecycle"))
        return pub

    def wait_until(self, pred, timeout: float) -> bool:
        """Wait up to ``timeout`` s until ``pred()`` (called under the lock on every new state
        message) holds."""
        deadline = time.monotonic() + timeout
        with self._cond:
            while not pred():
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self._cond.wait(left)
            return True

    def _snapshot(self, c: Confirmation) -> Confirmation:
        with self._cond:
            lc, base = self.lifecycle, self.base
        if lc is not None:
            c.state = lc.message.state.value
        if base is not None:
            m = base.message
            c.armed, c.mode = m.armed, m.mode
            c.commanded = [w.commanded for w in m.wheels]
            c.measured = [w.velocity for w in m.wheels]
        return c

    def send_estop(self, reason: str = "operator") -> float:
        """One estop, stamped now; returns the wall-clock time of the put (s)."""
        from robot import wire

        pub = self.publisher("cmd/estop")
        t = time.time()
        pub.put(wire.EstopCmd(reason, robot_id=self.robot_id), sent=t)
        return t

    def estop(self, reason: str = "operator", timeout: float = 2.0, resend_s: float = 0.2,
              match_timeout: float = MATCH_TIMEOUT_S) -> Confirmation:
        """Send an estop (again every ``resend_s`` s with a fresh stamp) until the robot confirms
        it (:func:`base_stopped` and life cycle not active, both received after the first put)
        or ``timeout`` s pass. Waits up to ``match_timeout`` s for the robot's subscription
        first, then sends anyway."""
        pub = self.publisher("cmd/estop")
        matched = pub.wait_matched(min(match_timeout, timeout / 2))
        t0 = self.send_estop(reason)
        m0 = time.monotonic()
        sent = 1
        got: dict = {}

        def confirmed() -> bool:
            lc, base = self.lifecycle, self.base
            if lc is not None and lc.received >= t0 and lc.message.state.value != "active" and "lc" not in got:
                got["lc"] = lc.received
            if base is not None and base.received >= t0 and base_stopped(base.message) and "base" not in got:
                got["base"] = base.received
            return "lc" in got and "base" in got

        while True:
            left = timeout - (time.monotonic() - m0)
            if self.wait_until(confirmed, max(0.0, min(resend_s, left))):
                c = Confirmation(True, max(got.values()) - t0, sent, matched or pub.matched, t_sent=t0)
                return self._snapshot(c)
            if time.monotonic() - m0 >= timeout:
                break
            self.send_estop(reason)
            sent += 1
        c = self._snapshot(Confirmation(False, None, sent, matched or pub.matched, t_sent=t0))
        c.detail = self._why_not(c, got, "stopped (disarmed, wheels at 0, life cycle not active)", timeout)
        return c

    def request(self, transition: str, timeout: float = 5.0, match_timeout: float = MATCH_TIMEOUT_S) -> Confirmation:
        """Ask for ``activate`` / ``deactivate`` and wait until the robot's life cycle reports
        ``active`` / ``configured`` (a message received after the put)."""
        from robot import wire

        want = {"activate": "active", "deactivate": "configured"}[transition]
        pub = self.publisher("cmd/lifecycle")
        matched = pub.wait_matched(min(match_timeout, timeout / 2))
        t0 = time.time()
        pub.put(wire.LifecycleCmd(transition, robot_id=self.robot_id), sent=t0)

        def reached() -> bool:
            lc = self.lifecycle
            return lc is not None and lc.received >= t0 and lc.message.state.value == want

        ok = self.wait_until(reached, timeout)
        c = self._snapshot(Confirmation(ok, (self.lifecycle.received - t0) if ok else None, 1, matched or pub.matched))
        if not ok:
            c.detail = self._why_not(c, {}, want, timeout)
        return c

    def twist(self, vx: float, vy: float, wz: float, ttl_s: float) -> None:
        """One teleop velocity (robot frame: m/s, m/s, rad/s) valid ``ttl_s`` s after arrival."""
        from robot import wire

        self.publisher("cmd/twist").put(wire.TwistCmd(vx, vy, wz, ttl_s, robot_id=self.robot_id))

    def clock_offset_s(self) -> float | None:
        """How far this machine's clock is ahead of the robot's (s), from the newest base/state:
        receive time minus its ``sent`` stamp (the one-way latency, ~1 ms on a LAN, included).
        None before any base/state."""
        base = self.base
        return None if base is None else base.latency_s

    def _why_not(self, c: Confirmation, got: dict, wanted: str, timeout: float) -> str:
        rid = self.robot_id
        offset = self.clock_offset_s()
        if offset is not None and abs(offset) > CLOCK_WARN_S:
            return (f"this machine's clock is {abs(offset):.2f} s {'ahead of' if offset > 0 else 'behind'} robot "
                    f"{rid!r}'s (from its base/state stamps): it refuses commands stamped outside its window "
                    "([commands] max_age_s / max_future_s); sync both clocks (chrony/NTP)")
        if not c.matched:
            return (f"no subscriber for intentbot/{rid}/cmd/** was seen: robot {rid!r} is not running, not reachable "
                    "at --connect, or this identity may not command it (access control)")
        if self.lifecycle is None and self.base is None:
            return (f"robot {rid!r} subscribes to commands but published no lifecycle or base/state within "
                    f"{timeout:g} s (may this identity read it?)")
        return (f"robot {rid!r} did not report {wanted} within {timeout:g} s (last: state {c.state}, "
                f"armed {c.armed}, mode {c.mode}, commanded {c.commanded}); it may have refused the command "
                "(see its health 'commands' counters: rejected_stale/rejected_future mean the clocks disagree)")

    def close(self) -> None:
        for s in self._subs:
            s.close()
        for p in self._pubs.values():
            p.close()


def open_link(args):
    """(session, :class:`OperatorLink`) from the common options (a zenoh client)."""
    from robot import zenoh_net

    session = zenoh_net.open_session(zenoh_net.config_from_args(args, mode="client"))
    try:
        return session, OperatorLink(session, args.robot)
    except BaseException:
        session.close()
        raise


def _report(args, what: str, c: Confirmation, ok_text: str) -> int:
    if args.json:
        print(json.dumps({"command": what, "robot_id": args.robot, **c.to_dict()}), flush=True)
    elif c.confirmed:
        print(f"{what}: {ok_text} by {args.robot} in {c.elapsed_s * 1e3:.0f} ms (state {c.state}, mode {c.mode}, "
              f"sent {c.sent})", flush=True)
    if not c.confirmed:
        print(f"intentbot cmd {what}: NOT confirmed: {c.detail}", file=sys.stderr, flush=True)
    return 0 if c.confirmed else 1


def cmd_estop(args) -> int:
    _positive(args.timeout, "--timeout")
    _positive(args.resend, "--resend")
    session, link = open_link(args)
    try:
        c = link.estop(args.reason, timeout=args.timeout, resend_s=args.resend)
    finally:
        link.close()
        session.close()
    return _report(args, "estop", c, "estop confirmed")


def cmd_lifecycle(args) -> int:
    _positive(args.timeout, "--timeout")
    session, link = open_link(args)
    try:
        c = link.request(args.transition, timeout=args.timeout)
    finally:
        link.close()
        session.close()
    return _report(args, args.transition, c, f"{c.state}")


def _positive(v: float, name: str) -> None:
    if not (math.isfinite(v) and v > 0):
        raise SystemExit(f"intentbot cmd: {name} must be a positive number, got {v}")


def cmd_twist(args) -> int:
    from intentbot.safety import MAX_TTL_S

    for name in ("vx", "vy", "wz"):
        if not math.isfinite(getattr(args, name)):
            raise SystemExit(f"intentbot cmd twist: --{name} must be finite")
    if not (math.isfinite(args.seconds) and args.seconds >= 0):
        raise SystemExit("intentbot cmd twist: --seconds must be >= 0")
    if not (0 < args.rate <= 200):
        raise SystemExit("intentbot cmd twist: --rate must be in (0, 200] Hz")
    period = 1.0 / args.rate
    if not (period < args.ttl <= MAX_TTL_S):
        raise SystemExit(f"intentbot cmd twist: --ttl must be longer than one period ({period:.3f} s) "
                         f"and at most {MAX_TTL_S} s")
    session, link = open_link(args)
    sent, modes, interrupted = 0, set(), False
    t0 = time.monotonic()
    try:
        if not link.publisher("cmd/twist").wait_matched(2.0):
            print(f"intentbot cmd twist: no subscriber for intentbot/{args.robot}/cmd/twist (robot not running, "
                  "not reachable, or not allowed)", file=sys.stderr)
            return 1
        t0 = time.monotonic()
        k = 0
        # Ctrl-C sets a flag the loop reads between commands, never an exception inside a zenoh
        # call (which could leave the session unable to send the zero below, or to close).
        stop = threading.Event()
        main = threading.current_thread() is threading.main_thread()  # only there can a handler be set
        previous = signal.signal(signal.SIGINT, lambda *_: stop.set()) if main else None
        try:
            while time.monotonic() - t0 < args.seconds and not stop.is_set():
                link.twist(args.vx, args.vy, args.wz, args.ttl)
                sent += 1
                if link.base is not None:
                    modes.add(link.base.message.mode)
                    offset = link.clock_offset_s()
                    if sent == 10 and offset is not None and abs(offset) > CLOCK_WARN_S:
                        print(f"intentbot cmd twist: WARNING: this machine's clock is {offset:+.2f} s off the robot's; "
                              "it will refuse these commands (sync the clocks: chrony/NTP)", file=sys.stderr)
                k += 1
                delay = t0 + k * period - time.monotonic()  # absolute deadlines: no drift
                if delay > 0:
                    stop.wait(delay)
        except KeyboardInterrupt:  # a SIGINT before the handler was in place
            interrupted = True
        finally:
            if main:
                signal.signal(signal.SIGINT, previous)
        interrupted = interrupted or stop.is_set()
        link.twist(0.0, 0.0, 0.0, args.ttl)  # stop now rather than after the time to live
    finally:
        link.close()
        session.close()
    summary = {"command": "twist", "robot_id": args.robot, "sent": sent + 1, "seconds": round(time.monotonic() - t0, 3),
               "rate_hz": args.rate, "ttl_s": args.ttl, "robot_modes_seen": sorted(modes), "interrupted": interrupted}
    print(json.dumps(summary) if args.json else
          f"twist: {sent} messages in {summary['seconds']} s, then zero (robot modes seen: {', '.join(sorted(modes)) or 'none'})",
          flush=True)
    return 130 if interrupted else 0


def add_common(p: argparse.ArgumentParser, json_option: bool = True) -> None:
    """``--robot``, ``--json`` and the zenoh options of every operator command."""
    from robot import zenoh_net

    p.add_argument("--robot", default=DEFAULT_ROBOT, metavar="ID", help=f"the robot's id (default {DEFAULT_ROBOT})")
    if json_option:
        p.add_argument("--json", action="store_true", help="print one JSON object with the outcome")
    zenoh_net.add_zenoh_args(p, default_listen=(), default_connect=(zenoh_net.TOOL_CONNECT,))


def register(subparsers) -> None:
    p = subparsers.add_parser("cmd", help="send a command to a robot (estop, activate, deactivate, twist), confirmed",
                              description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="cmd_command", metavar="COMMAND", required=True)

    e = sub.add_parser("estop", help="emergency stop, confirmed by the robot (exit 0) or not (exit 1)",
                       description="Send an estop at real-time priority (blocking congestion control, express), "
                                   "again every --resend s, until the robot's lifecycle and base/state say it "
                                   "stopped (exit 0) or --timeout passes (exit 1, with what was seen).")
    e.add_argument("--reason", default="operator", help="why (in the robot's log and life-cycle reason)")
    e.add_argument("--timeout", type=float, default=2.0, help="seconds to wait for the robot's confirmation (default 2)")
    e.add_argument("--resend", type=float, default=0.2, help="resend period until confirmed (s, default 0.2)")
    add_common(e)
    e.set_defaults(func=cmd_estop)

    for transition, state in (("activate", "active"), ("deactivate", "configured")):
        lp = sub.add_parser(transition, help=f"ask the robot to {transition}; confirmed when it reports {state}",
                            description=f"Publish cmd/lifecycle {transition} and wait until the robot's lifecycle "
                                        f"reports {state} (exit 0) or --timeout passes (exit 1).")
        lp.add_argument("--timeout", type=float, default=5.0, help="seconds to wait (default 5; arming takes up to 2)")
        add_common(lp)
        lp.set_defaults(func=cmd_lifecycle, transition=transition)

    t = sub.add_parser("twist", help="drive the robot at a velocity for some seconds (teleop, with a time to live)",
                       description="Publish a teleop twist (robot frame) at --rate Hz for --seconds, each message "
                                   "valid --ttl s after arrival, then a zero twist. If this process dies the robot "
                                   "stops by itself when the time to live runs out.")
    t.add_argument("--vx", type=float, default=0.0, help="forward speed (m/s)")
    t.add_argument("--vy", type=float, default=0.0, help="leftward speed (m/s)")
    t.add_argument("--wz", type=float, default=0.0, help="turn rate, counter-clockwise (rad/s)")
    t.add_argument("--seconds", type=float, default=1.0, help="how long to drive (s, default 1)")
    t.add_argument("--rate", type=float, default=20.0, help="messages per second (Hz, default 20)")
    t.add_argument("--ttl", type=float, default=0.3, help="each message's time to live after arrival (s, default 0.3)")
    add_common(t)
    t.set_defaults(func=cmd_twist)
