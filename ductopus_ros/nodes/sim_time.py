"""The sim node's time: the real-time thread and pacing, and lockstep stepping.

:class:`SimPacing` is a mixin of :class:`ductopus_ros.nodes.sim.SimNode` (it uses the node's
simulator, board, NatNet server, lock and counters): the real-time thread sleeps to absolute
monotonic deadlines or until a socket is readable, then advances the physics to the wall clock in
one batch; lockstep advances one control period per answering command (see ``nodes/sim.py``).
"""
from __future__ import annotations

import math
import select
import time
import traceback

#: lockstep, before the first command answered: wall time between re-sends of the same instant
_LOCKSTEP_STARTUP_RETRY_S = 0.05


class SimPacing:
    """Real-time thread and lockstep of the sim node (a mixin: see the module docstring)."""

    # --- time --------------------------------------------------------------------------------
    def _realtime_loop(self) -> None:
        """The real-time thread: batch the physics up to the wall clock, serve the sockets,
        publish what is due, sleep to the next deadline (see the module docstring).

        The board and Motive's command port are read when their socket is readable and on each
        ``pacing_period_s`` tick (the board's watchdog runs in its poll); wake-ups for a truth
        sample or a mocap frame alone do not read them."""
        mono = time.monotonic
        next_tick = mono()
        fds: list[int] = []
        next_fds = -math.inf
        serve = True
        try:
            while not self._stop.is_set():
                t_work = mono()
                with self._lock:
                    t_locked = mono() - t_work
                    if t_locked > self._sect_max.get("lock", 0.0):
                        self._sect_max["lock"] = t_locked
                    self._pace(serve)
                    wake_sim = self._next_output_s()
                    wake = self._wall_start + (wake_sim - self._sim_start) / self.p.real_time_factor
                    period = self.p.pacing_period_s
                    now = mono()
                    if now >= next_fds:       # a TCP board link may change its descriptor
                        fds, next_fds = self._socket_fds(), now + 1.0
                work = now - t_work
                if work > self.work_max_s:
                    self.work_max_s = work
                if work > 0.010:
                    self.work_over_10ms += 1
                if serve:
                    next_tick += period
                    if next_tick <= now:      # late (a busy machine): no burst of catch-up ticks
                        next_tick = now + period
                timeout = min(next_tick, wake) - now
                readable = False
                if timeout > 0.0:
                    if fds:
                        readable = bool(select.select(fds, [], [], timeout)[0])
                    else:
                        self._stop.wait(timeout)
                    if not readable:
                        late = mono() - (now + timeout)
                        self.wake_late.add(late)
                        if late > self.wake_late_max_s:
                            self.wake_late_max_s = late
                        if late > 0.010:
                            self.wake_late_over_10ms += 1
                serve = readable or mono() >= next_tick
        except Exception:  # noqa: BLE001 - reported, and the process exits with status 1
            self.thread_error = traceback.format_exc()
            self.get_logger().fatal(f"real-time thread failed, the simulation stopped:\n"
                                    f"{self.thread_error}")
            import os
            import signal
            os.kill(os.getpid(), signal.SIGTERM)   # node_util's handler: a clean shutdown

    def _socket_fds(self) -> list[int]:
        fds = []
        for part in (self.board, self.natnet):
            fd = part.fileno() if part is not None else None
            if fd is not None and fd >= 0:
                fds.append(fd)
        return fds

    def _next_output_s(self) -> float:
        """Simulated time of the next output (a mocap frame's arrival or a truth sample), at
        least half a physics step ahead (an output already due waits for the next step)."""
        sim = self.sim
        return max(min(sim.mocap.next_arrival_s(), self._next_truth), sim.time() + 0.5 * sim.dt_s)

    def _pace(self, serve: bool = True) -> None:
        """Real-time pacing: advance to wall-elapsed x real_time_factor in one batch, then (with
        ``serve``) take what the board and Motive's command port received; publish what is due."""
        sim = self.sim
        t0 = time.monotonic()
        target = self._sim_start + (time.monotonic() - self._wall_start) * self.p.real_time_factor
        behind = target - sim.time()
        if behind > 0.25 * max(1.0, self.p.real_time_factor):
            # fell behind by more than 0.25 s of simulated time: drop the debt, don't spiral
            self.pacing_resets += 1
            self._wall_start = time.monotonic()
            self._sim_start = sim.time()
            if not self.p.clock.publish:
                # stamps are wall time at start + simulated time: move the origin by the dropped
                # debt so they keep matching the wall clock (mocap_ingest drops samples whose
                # capture stamp is older than health.max_age_s)
                self._origin_s = time.time() - sim.time()
            target = sim.time() + sim.dt_s
        n = int((target - sim.time()) / sim.dt_s + 0.5)
        if n > 0:
            trips = sim.watchdog_trips
            sim.advance(n)
            if sim.watchdog_trips != trips:
                self.get_logger().warning(
                    f"t = {sim.time():.3f} s: no actuator command for "
                    f"{self.p.board.watchdog_timeout_s:.3f} s: watchdog stopped the rotors")
        # Outputs first (mocap frames, truth): what the sockets bring below applies from the
        # next physics step either way, and a long board read (a backlog of frames after a
        # stall: up to 167 ms measured) must not hold up Motive's frames.
        t1 = time.monotonic()
        if n > 0:
            self._after_advance()
        t2 = time.monotonic()
        if serve:
            self._poll_board()
            t3 = time.monotonic()
            if self.natnet is not None:
                self.natnet.poll()
        else:
            t3 = t2
        t4 = time.monotonic()
        for k, v in (("physics", t1 - t0), ("out", t2 - t1), ("board", t3 - t2), ("natnet", t4 - t3)):
            if v > self._sect_max.get(k, 0.0):
                self._sect_max[k] = v

    def _lockstep_step(self) -> None:
        if self.natnet is not None:
            self.natnet.poll()
        trips = self.sim.watchdog_trips
        self.sim.advance(max(1, int(round(self.p.lockstep_period_s / self.sim.dt_s))))
        if self.sim.watchdog_trips != trips:
            self.get_logger().warning(
                f"t = {self.sim.time():.3f} s: no actuator command for "
                f"{self.p.board.watchdog_timeout_s:.3f} s: watchdog stopped the rotors")
        self.lockstep_steps += 1
        self._state_stamp_awaited = None
        self._after_advance()
        self._awaiting_since = time.monotonic()
        self._awaited_stamp = self._state_stamp_awaited

    def _lockstep_watch(self) -> None:
        if self.natnet is not None:
            self.natnet.poll()
        if self.board is not None and self._poll_board():
            # mavlink mode: the actuator target for the last step came over the link
            self._lockstep_answered = True
            self._lockstep_step()
            return
        since = self._awaiting_since
        # Until the first command answers, the state may have gone out before the controller
        # had matched (best effort, nobody to hear it): send the same instant again soon (clock
        # and state, the physics does not advance) rather than stepping without an answer after
        # the full timeout, so the graph's start-up is not stalled by seconds.
        timeout = self.p.lockstep_timeout_s if self._lockstep_answered else min(
            self.p.lockstep_timeout_s, _LOCKSTEP_STARTUP_RETRY_S)
        if since is not None and time.monotonic() - since > timeout:
            if not self._lockstep_answered:
                self._republish_instant()
                self._awaiting_since = time.monotonic()
                return
            self.lockstep_timeouts += 1
            self.get_logger().warning(
                f"lockstep: no command answering t = {self._awaited_stamp} within "
                f"{self.p.lockstep_timeout_s:.2f} s wall: stepping without it "
                f"({self.lockstep_timeouts} so far)", throttle_duration_sec=5.0)
            self._lockstep_step()

