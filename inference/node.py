"""The intention inference node: the observer's tracks in over zenoh, its intentions out.

Subscribes ``intentbot/<robot_id>/perception/tracks`` (:class:`robot.wire.TracksMessage`), runs
the proposed method (:class:`inference.intention.IntentionEngine`, one reliability set per observed
performer track) and, if asked, the baseline (:class:`inference.baseline.TransitionBaseline`) on
the same frames, and publishes each step as :class:`robot.wire.IntentionMessage` on
``intentbot/<robot_id>/inference/intention`` (``method`` "value" or "transition"). So inference
can run in another process or on another machine than perception.

Bad input never stops the node: payloads that do not decode are dropped and counted by the
:class:`robot.zenoh_net.Subscriber`; decoded frames with garbage tracks are dropped and counted by
the engine (:attr:`IntentionNode.drops` merges both).
"""
from __future__ import annotations

import logging
import queue
import threading

from robot import wire, zenoh_net
from inference.intention import IntentionEstimate

log = logging.getLogger(__name__)


def intention_message(estimates: list[IntentionEstimate], seq: int, stamp: float, method: str, names) -> wire.IntentionMessage:
    """The wire message of one inference step (pure)."""
    observed = tuple(
        wire.ObservedIntention(e.track_id, "performer",
                               tuple(wire.ModuleEstimate(n, e.values.get(n), float(e.g.get(n, 0.0)),
                                                         e.probabilities.get(n)) for n in names),
                               tuple(e.candidates), e.intention)
        for e in estimates)
    return wire.IntentionMessage(observed, method, seq, stamp)


class IntentionNode:
    """Runs inference on every track frame that arrives (on a worker thread of its own, so
    zenoh's callback thread only queues). ``methods``: "value" and/or "transition"."""

    def __init__(self, session, robot_id: str, modules, *, mount=None, intr=None, beta: float = 0.1,
                 methods=("value", "transition"), queue_size: int = 8, memory_s: float = 10.0, stall_s: float = 1.0,
                 heading_mode: str = "module", landmark_memory_s: float | None = None):
        from inference.baseline import TransitionBaseline
        from inference.intention import IntentionEngine

        self.robot_id = zenoh_net.check_robot_id(robot_id)
        self.names = tuple(modules.names)
        self.engines = {}
        if "value" in methods:
            # The observer's own motion comes with each tracks frame (``frame.ego``, measured by
            # the robot that took it), so a replay of the recorded tracks sees the same input.
            self.engines["value"] = IntentionEngine(modules, beta=beta, mount=mount, intr=intr, memory_s=memory_s,
                                                   landmark_memory_s=landmark_memory_s, stall_s=stall_s,
                                                   heading_mode=heading_mode)
        if "transition" in methods:
            self.engines["transition"] = TransitionBaseline(modules, mount=mount, intr=intr)
        if not self.engines:
            raise ValueError(f"methods must include 'value' or 'transition', got {methods!r}")
        self.published = 0
        #: Called after each step of the proposed engine, on the node's thread (see :meth:`step`).
        self.on_step = None
        self.on_step_errors = 0
        self.last: dict[str, wire.IntentionMessage] = {}
        self._queue: queue.Queue = queue.Queue(queue_size)
        self._queue_drops = 0
        self._pub = zenoh_net.Publisher(session, robot_id, "inference/intention")
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name=f"intention-{robot_id}", daemon=True)
        self._thread.start()
        self._sub = zenoh_net.Subscriber(session, zenoh_net.key(robot_id, "perception/tracks"), self._on_tracks)

    def _on_tracks(self, rec) -> None:
        try:
            self._queue.put_nowait(rec.message)
        except queue.Full:  # inference fell behind: keep the loop live, count the frame
            self._queue_drops += 1

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                msg = self._queue.get(timeout=0.1)
            except queue.Empty:
                continue
            self.step(msg.frame)

    def step(self, frame) -> None:
        """Infer on one TrackFrame and publish one message per method. After the proposed
        engine's step, :attr:`on_step` (if set) is called with ``(engine, estimates, frame)`` on
        this node's thread (the engine is never touched by another thread); what it raises is
        logged and counted (``on_step_errors``), never raised."""
        for method, eng in self.engines.items():
            ests = eng.step(frame, getattr(frame, "ego", None)) if method == "value" else eng.step(frame)
            if method == "value" and self.on_step is not None:
                try:
                    self.on_step(eng, ests, frame)
                except Exception:
                    self.on_step_errors += 1
                    if self.on_step_errors == 1:
                        log.exception("the intention node's on_step hook raised (counted in on_step_errors)")
            seq = getattr(frame, "seq", 0) if isinstance(getattr(frame, "seq", 0), int) else 0
            stamp = getattr(frame, "stamp", 0.0)
            msg = intention_message(ests, max(seq, 0), float(stamp) if isinstance(stamp, (int, float)) else 0.0,
                                    method, self.names)
            try:
                self._pub.put(msg)
            except Exception:  # a message the schema refuses (it must not happen): log, count, go on
                log.exception("could not publish an intention message")
                continue
            self.last[method] = msg
            self.published += 1

    @property
    def drops(self) -> dict[str, int]:
        """Dropped inputs by reason: undecodable payloads, garbage tracks, queue overflow."""
        out: dict[str, int] = dict(self._sub.drops_by_reason())
        for method, eng in self.engines.items():
            for reason, n in eng.dropped.items():
                if n:
                    out[f"{method}:{reason}"] = out.get(f"{method}:{reason}", 0) + n
        if self._queue_drops:
            out["queue_full"] = out.get("queue_full", 0) + self._queue_drops
        return out

    def close(self) -> None:
        self._stop.set()
        self._sub.close()
        self._thread.join(timeout=2.0)
        self._pub.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
