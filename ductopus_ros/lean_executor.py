"""A lean single-threaded rclpy executor for nodes that handle hundreds of messages a second.

rclpy's ``SingleThreadedExecutor`` rebuilds its wait set in Python on every wake-up: it walks
every subscription, timer, service (a node has seven parameter/type services of its own), client,
guard condition and QoS-event waitable, enters each handle's context, allocates a new rcl wait set
and scans it. On this class of machine that is ~0.5 ms of CPU per wake-up, i.e. most of a control
node's time at 200-500 callbacks per second (a py-spy profile put 53 % of attitude_controller's
samples in ``wait_for_ready_callbacks``).

:class:`LeanExecutor` keeps one rcl wait set for the lifetime of the entity set and only clears and
refills it per wait (a few C calls). It dispatches, in the spinning thread:

* subscriptions (take, callback), except the ones a node marked *polled* with :func:`polled`,
  which never wake the executor: the node takes their latest sample when it needs it
  (:meth:`PolledSubscription.latest`), e.g. the controller reading the allocator's achieved
  wrench at each control step instead of waking for every actuator command;
* timers (``call_timer``, callback), services (take request, callback, send response),
  clients (take response, complete the future: its done-callbacks run inline) and the nodes'
  guard conditions;
* waitables - in our nodes the QoS-event handlers of every publisher and subscription
  (incompatible QoS / type warnings) - in a slow lane: a wait set of their own, checked without
  blocking every ``waitable_period_s`` (0.1 s). In the main wait set they were a third of a
  control node's CPU (one Python call and one rmw condition per event per wake-up) for events
  that happen once per mis-configured peer.

Entity changes (``create_*``/``destroy_*`` call ``executor.wake()``) rebuild the wait set.
Callbacks run to completion in the spinning thread, one at a time (so callback groups need no
arbitration); a coroutine callback is run to its end synchronously and must not wait on
something only this executor could deliver. A take that raises ``RuntimeError`` because rclpy
could not convert a message is dropped, counted (``take_failures``) and logged; the spin ends
between callbacks when ``stop`` is set or the context shuts down.
"""
from __future__ import annotations

import inspect
import threading
import time
from contextlib import contextmanager
from typing import Any, Callable, Generic, Iterator, TypeVar

from rclpy.exceptions import InvalidHandle
from rclpy.executors import ShutdownException, SingleThreadedExecutor
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node
from rclpy.subscription import Subscription

M = TypeVar("M")
_POLLED_ATTR = "_ductopus_polled"
#: longest single wait: bounds how late a stop flag set by a signal handler is seen
_MAX_WAIT_NS = 50_000_000
#: how often the waitables' (QoS events') wait set is checked
WAITABLE_PERIOD_NS = 100_000_000


class PolledSubscription(Generic[M]):
    """A subscription whose samples are taken on demand instead of waking the executor.

    Under :class:`LeanExecutor` the subscription is not in the wait set; :meth:`latest` takes
    every queued sample (keep-last QoS: at most ``depth``) and returns the newest one seen so far.
    Under any other executor the callback stores each sample as it is dispatched, so
    :meth:`latest` behaves the same. ``on_sample(msg, info)`` sees every sample taken, with its
    rmw message info (``info["source_timestamp"]``: when the publisher wrote it, ns on the
    system clock - a drained sample's arrival time is not known).
    """

    def __init__(self, node: Node, msg_type: type[M], topic: str, qos: Any,
                 on_sample: Callable[[M, dict], None] | None = None) -> None:
        self._msg: M | None = None
        self._count = 0
        self._on_sample = on_sample
        self._node = node
        self.subscription: Subscription = node.create_subscription(
            msg_type, topic, self._store, qos)
        setattr(self.subscription, _POLLED_ATTR, True)

    def _store(self, msg: M, info: dict | None = None) -> None:
        self._msg = msg
        self._count += 1
        if self._on_sample is not None:
            self._on_sample(msg, info or {})

    def set_waking(self, waking: bool) -> None:
        """Switch between dispatching each sample as it comes (waking) and on-demand takes."""
        if waking == (not _is_polled(self.subscription)):
            return
        setattr(self.subscription, _POLLED_ATTR, not waking)
        executor = self._node.executor
        if executor is not None:
            executor.wake()        # the lean executor rebuilds its wait set

    @property
    def count(self) -> int:
        """Samples received so far (taken by :meth:`latest` or dispatched)."""
        return self._count

    def latest(self) -> M | None:
        """The newest sample received so far (None before the first); drains the queue."""
        sub = self.subscription
        try:
            with sub.handle:
                while True:
                    taken = sub.handle.take_message(sub.msg_type, sub.raw)
                    if taken is None:
                        break
                    self._store(*taken)
        except InvalidHandle:
            pass   # destroyed during shutdown: keep the last sample
        return self._msg


def polled(node: Node, msg_type: type[M], topic: str, qos: Any,
           on_sample: Callable[[M, dict], None] | None = None) -> PolledSubscription[M]:
    """Subscribe to ``topic`` without waking the executor per sample (see PolledSubscription)."""
    return PolledSubscription(node, msg_type, topic, qos, on_sample)


def mark_polled(sub: Subscription) -> Subscription:
    """Keep an existing subscription out of the lean executor's wait set: its owner takes its
    samples itself (e.g. a recorder draining every topic on a timer). Other executors still
    dispatch it; call before the executor spins, or wake it afterwards."""
    setattr(sub, _POLLED_ATTR, True)
    return sub


def _is_polled(sub: Subscription) -> bool:
    return bool(getattr(sub, _POLLED_ATTR, False))


@contextmanager
def _holding(items: list) -> Iterator[list]:
    """Enter every handle / waitable (rclpy's use count: not destroyed while held), exit them all
    afterwards; an InvalidHandle from one already destroyed propagates after the others exit."""
    entered = []
    try:
        for item in items:
            item.__enter__()
            entered.append(item)
        yield entered
    finally:
        for item in entered:
            item.__exit__(None, None, None)


def _ready(ws: Any, kind: str, entities: list) -> list:
    """The entities of ``kind`` the last wait found ready, in their order."""
    if not entities:
        return []
    ready = ws.get_ready_entities(kind)
    return [e for e in entities if e.handle.pointer in ready] if ready else []


def _run_to_end(result: Any) -> Any:
    """Finish what a callback returned when it is a coroutine (rclpy allows async callbacks);
    the callback's value either way."""
    if not inspect.iscoroutine(result):
        return result
    try:
        while True:
            result.send(None)
    except StopIteration as done:
        return done.value


class LeanExecutor(SingleThreadedExecutor):
    """Single-threaded executor over a reused wait set (see the module docstring).

    ``spin()`` runs until ``stop`` is set or the context shuts down. The stock executor API
    (add_node, get_nodes, wake, shutdown) is inherited; only the dispatching differs.
    """

    def __init__(self, stop: threading.Event | None = None, *, context: Any = None) -> None:
        super().__init__(context=context)
        self.stop = stop or threading.Event()
        self.take_failures = 0
        self.callbacks = 0            # dispatched callbacks, for diagnostics and benchmarks
        self.wakeups = 0
        self._dirty = True
        self._wake_gc = _rclpy.GuardCondition(self._context.handle)
        self._ws: Any = None
        self._subs: list[Subscription] = []
        self._timers: list[Any] = []
        self._services: list[Any] = []
        self._clients: list[Any] = []
        self._guards: list[Any] = []
        self._waitables: list[Any] = []
        self._handles: list[Any] = []
        self._ws_waitables: Any = None
        self._waitables_due = 0
        self._idle = threading.Event()    # set while no thread is inside spin()
        self._idle.set()

    # --- the entity set -----------------------------------------------------------------------
    def wake(self) -> None:
        """Entities were created or destroyed (rclpy calls this): rebuild before the next wait."""
        self._dirty = True
        if self._is_shutdown:
            return
        try:
            self._wake_gc.trigger_guard_condition()
        except (InvalidHandle, RuntimeError):
            pass

    def add_node(self, node: Node) -> bool:
        added = super().add_node(node)
        self.wake()
        return added

    def remove_node(self, node: Node) -> None:
        super().remove_node(node)
        self.wake()

    def _rebuild(self) -> None:
        self._dirty = False
        nodes = self.get_nodes()
        self._subs = [s for n in nodes for s in n.subscriptions if not _is_polled(s)]
        self._timers = [t for n in nodes for t in n.timers]
        self._services = [s for n in nodes for s in n.services]
        self._clients = [c for n in nodes for c in n.clients]
        self._guards = [g for n in nodes for g in n.guards]
        self._waitables = [w for n in nodes for w in n.waitables]
        # every handle in the wait set is held (entered) while waited on, as rclpy's executor
        # does, so an entity destroyed by another thread meanwhile is freed only afterwards
        self._handles = [e.handle for e in (*self._subs, *self._timers, *self._services,
                                            *self._clients, *self._guards)]
        self._ws = _rclpy.WaitSet(len(self._subs), len(self._guards) + 1, len(self._timers),
                                  len(self._clients), len(self._services), 0,
                                  self._context.handle)
        counts = [0, 0, 0, 0, 0, 0]
        for w in self._waitables:
            e = w.get_num_entities()
            counts = [counts[0] + e.num_subscriptions, counts[1] + e.num_guard_conditions,
                      counts[2] + e.num_timers, counts[3] + e.num_clients,
                      counts[4] + e.num_services, counts[5] + e.num_events]
        self._ws_waitables = _rclpy.WaitSet(*counts, self._context.handle) \
            if self._waitables else None

    # --- spinning -----------------------------------------------------------------------------
    def spin(self) -> None:
        self._idle.clear()
        try:
            self._spin_loop()
        finally:
            self._idle.set()

    def _spin_loop(self) -> None:
        context = self._context
        while context.ok() and not self.stop.is_set() and not self._is_shutdown:
            try:
                self.spin_lean_once(_MAX_WAIT_NS)
            except (InvalidHandle, ShutdownException):
                if not context.ok() or self.stop.is_set():
                    break
                self._dirty = True
            except RuntimeError as exc:
                if not context.ok() or self.stop.is_set():
                    break
                self._count_failure(exc)

    def spin_once(self, timeout_sec: float | None = None) -> None:
        """One wait (``None``: up to 50 ms) and the dispatch of everything then ready."""
        ns = _MAX_WAIT_NS if timeout_sec is None or timeout_sec < 0 else int(timeout_sec * 1e9)
        if self._is_shutdown:
            return
        self._idle.clear()
        try:
            self.spin_lean_once(ns)
        finally:
            self._idle.set()

    def spin_lean_once(self, timeout_ns: int) -> None:
        """Wait up to ``timeout_ns`` and dispatch everything ready."""
        if self._dirty:
            self._rebuild()
        ws = self._ws
        try:
            with _holding(self._handles):
                self._wait(ws, timeout_ns)
                self.wakeups += 1
                if not self._dirty:
                    self._dispatch(ws)
        except InvalidHandle:
            self._dirty = True       # destroyed since the rebuild

    def _wait(self, ws: Any, timeout_ns: int) -> None:
        ws.clear_entities()
        for s in self._subs:
            ws.add_subscription(s.handle)
        for t in self._timers:
            ws.add_timer(t.handle)
        for s in self._services:
            ws.add_service(s.handle)
        for c in self._clients:
            ws.add_client(c.handle)
        for g in self._guards:
            ws.add_guard_condition(g.handle)
        ws.add_guard_condition(self._wake_gc)
        ws.wait(timeout_ns)

    def _dispatch(self, ws: Any) -> None:
        # Data before timers: after a stall both a message and a timer may be ready, and a
        # timer that judges the data's freshness (the controller's stale-state failsafe) must
        # see the message that is already here. A timer the callback restarted is not ready any
        # more (is_timer_ready is asked right before it runs).
        timers_ready = _ready(ws, "timer", self._timers)
        for s in _ready(ws, "subscription", self._subs):
            self._run_subscription(s)
        for t in timers_ready:
            if t.handle.is_timer_ready():
                self._run_timer(t)
        for s in _ready(ws, "service", self._services):
            self._run_service(s)
        for c in _ready(ws, "client", self._clients):
            self._run_client(c)
        for g in _ready(ws, "guard_condition", self._guards):
            self.callbacks += 1
            _run_to_end(g.callback())
        if self._ws_waitables is not None:
            now = time.monotonic_ns()
            if now >= self._waitables_due:
                self._waitables_due = now + WAITABLE_PERIOD_NS
                self._run_waitables()

    def _run_waitables(self) -> None:
        """The slow lane: a non-blocking look at the waitables (QoS events).

        Each waitable is held (entered) while it is in the wait set, as rclpy's executor does:
        a publisher destroyed by another thread meanwhile (a test peer's) frees its event
        handles only afterwards - adding a freed handle crashed the process."""
        ws = self._ws_waitables
        try:
            with _holding(self._waitables) as held:
                ws.clear_entities()
                for w in held:
                    w.add_to_wait_set(ws)
                ws.wait(0)
                for w in [w for w in held if w.is_ready(ws)]:
                    self.callbacks += 1
                    _run_to_end(w.execute(w.take_data()))
        except InvalidHandle:
            self._dirty = True       # destroyed since the rebuild: rebuild and look again

    def _run_subscription(self, sub: Subscription) -> None:
        try:
            with sub.handle:
                taken = sub.handle.take_message(sub.msg_type, sub.raw)
        except RuntimeError as exc:
            self._count_failure(exc)
            return
        if taken is None:
            return
        self.callbacks += 1
        if sub._callback_type is Subscription.CallbackType.MessageOnly:
            _run_to_end(sub.callback(taken[0]))
        else:
            _run_to_end(sub.callback(*taken))

    def _run_timer(self, timer: Any) -> None:
        with timer.handle:
            try:
                timer.handle.call_timer()
            except RuntimeError:      # canceled between wait and call
                return
        self.callbacks += 1
        _run_to_end(timer.callback())

    def _run_service(self, srv: Any) -> None:
        with srv.handle:
            request, header = srv.handle.service_take_request(srv.srv_type.Request)
        if header is None:
            return
        self.callbacks += 1
        response = _run_to_end(srv.callback(request, srv.srv_type.Response()))
        srv.send_response(response, header)

    def _run_client(self, client: Any) -> None:
        with client.handle:
            header, response = client.handle.take_response(client.srv_type.Response)
        if header is None:
            return
        self.callbacks += 1
        try:
            future = client.get_pending_request(header.request_id.sequence_number)
        except KeyError:
            return     # the request was cancelled
        future.set_result(response)   # no executor set: done-callbacks run here, inline

    def _count_failure(self, exc: Exception) -> None:
        self.take_failures += 1
        for node in self.get_nodes():
            node.get_logger().error(f"dropped an input rclpy could not take: {exc}",
                                    throttle_duration_sec=2.0)

    def shutdown(self, timeout_sec: float | None = None) -> bool:
        self.stop.set()
        self.wake()
        done = super().shutdown(timeout_sec)
        # Free our own rcl objects now, while the context is alive: left to the garbage
        # collector they were finalised at interpreter exit, after rclpy's shutdown (a SIGSEGV
        # on Ctrl-C, seen once in a full suite run). Only once no thread waits on them any more
        # (the spin loop sees the stop flag within one wait, <= 50 ms): freeing a wait set
        # under a waiting thread aborts the process.
        if not self._idle.wait(1.0 if timeout_sec is None else max(timeout_sec, 0.2)):
            return done
        for obj in (self._ws, self._ws_waitables, self._wake_gc):
            if obj is not None:
                try:
                    obj.destroy_when_not_in_use()
                except (InvalidHandle, RuntimeError, AttributeError):
                    pass
        self._ws = self._ws_waitables = None
        self._handles, self._subs, self._timers, self._services = [], [], [], []
        self._clients, self._guards, self._waitables = [], [], []
        self._dirty = True
        return done
