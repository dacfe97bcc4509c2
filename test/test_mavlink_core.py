"""MAVLink link core, maps and board stand-in, without ROS: real MAVLink 2 frames over UDP loopback.

The bridge logic (``MavlinkLink``) and the board stand-in (``BoardStandin``) run in this process on
free ports and talk over real sockets; a third raw socket plays the attacker / the noisy line.
"""
from __future__ import annotations

import math
import os
import random
import socket
import time

import numpy as np
import pytest

os.environ.setdefault("MAVLINK20", "1")  # pymavlink reads it on import: the E402 imports below
from pymavlink.dialects.v20 import common as mav  # noqa: E402

from ductopus_ros.core.mavlink.bridge_params import BridgeParams, LinkParams  # noqa: E402
from ductopus_ros.core.mavlink.framing import sequence_gap, stamp_to_usec  # noqa: E402
from ductopus_ros.core.mavlink.link_state import SLOT_CONFIRMED, SLOT_FAULT  # noqa: E402
from ductopus_ros.core.mavlink.maps import ActuatorMap, MagnetMap, MavlinkMaps, RcMap  # noqa: E402
from ductopus_ros.core.mavlink.mavlink_bridge import MavlinkLink  # noqa: E402
from ductopus_ros.core.mavlink.signing import SigningKeyError, load_signing_key  # noqa: E402
from ductopus_ros.core.sim.board_standin import BoardStandin  # noqa: E402
from ductopus_ros.core.util import params as P  # noqa: E402
from harness import CONFIG  # noqa: E402

KEY = bytes(range(32))


# --- helpers ------------------------------------------------------------------------------------
def make_pair(*, board_kw=None, link_kw=None, key=None):
    board = BoardStandin("udpin:127.0.0.1:0", signing_key=key, **(board_kw or {}))
    kw = dict(connection=f"udpout:127.0.0.1:{board.local_port}", magnet_adopt_wait_s=0.3)
    kw.update(link_kw or {})
    link = MavlinkLink(LinkParams(**kw), signing_key=key)
    return board, link


class Loop:
    """Pump the link and the board (with board telemetry) until a condition holds."""

    def __init__(self, board, link):
        self.board, self.link, self.events = board, link, []
        self.inputs = None

    def step(self):
        now = time.monotonic()
        if self.link is not None:
            self.events += self.link.poll(now)
        if self.board is not None:
            self.inputs = self.board.poll(now)
            self.board.send_telemetry(now, roll=0.1, pitch=-0.2, yaw=0.3, rates_frd=(0.01, 0.02, 0.03),
                                      battery_voltage=15.2, battery_current=4.5,
                                      magnet_duty=self.inputs.magnet_duty, armed=self.inputs.armed,
                                      battery_remaining=0.8)

    def until(self, pred, timeout=3.0, what="condition"):
        deadline = time.monotonic() + timeout
        while True:
            self.step()
            value = pred()
            if value:
                return value
            if time.monotonic() > deadline:
                raise TimeoutError(f"timed out after {timeout} s waiting for {what}")
            time.sleep(0.002)

    def link_up(self):
        return self.until(lambda: self.link.status(time.monotonic()).link_up, what="link up")


def raw_sender(sysid=1, compid=191, key=None):
    """A third socket that speaks MAVLink by itself (attacker / noisy peer)."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)

    class F:
        def __init__(self):
            self.buf = b""

        def write(self, b):
            self.buf += bytes(b)

    f = F()
    m = mav.MAVLink(f, srcSystem=sysid, srcComponent=compid)
    if key is not None:
        m.signing.secret_key = key
        m.signing.sign_outgoing = True
        m.signing.link_id = 7
        m.signing.timestamp = int((time.time() - 1420070400) * 1e5)
    return sock, m, f


def frame(m, f, msg) -> bytes:
    f.buf = b""
    m.send(msg)
    return f.buf


# --- maps -----------------------------------------------------------------------------------------
def test_config_file_equals_dataclass_defaults():
    flat = P.read_parameter_file(CONFIG / "mavlink_bridge.yaml")
    assert P.from_flat(BridgeParams, flat) == BridgeParams()
    assert flat == P.to_flat(BridgeParams())


def test_actuator_map_round_trips_speed_and_vane_and_clips_to_command_range():
    a = ActuatorMap(vane_sign=(1.0, -1.0, 1.0, 1.0), vane_trim=(0.0, 2.0, 0.0, 0.0))
    c = a.controls((700.0, 1400.0), (42.85, 10.0, -85.7, 200.0))
    assert c[0] == pytest.approx(0.5) and c[1] == pytest.approx(1.0)
    assert c[2] == pytest.approx(0.5) and c[3] == pytest.approx(-8.0 / 85.7)
    assert c[4] == pytest.approx(-1.0) and c[5] == 1.0 and c[6:] == [0.0, 0.0]
    np.testing.assert_allclose(a.rotor_speed(c), [700.0, 1400.0], atol=1e-9)
    np.testing.assert_allclose(a.vane_angle(c)[:3], [42.85, 10.0, -85.7], atol=1e-9)
    # thrust-linear ESC curve: half speed is a quarter of the command... inverted: cmd = sqrt(w/wf)
    b = ActuatorMap(rotor_exponent=2.0)
    assert b.controls((350.0, 0.0), (0, 0, 0, 0))[0] == pytest.approx(0.5)
    assert b.rotor_speed([0.5, 0, 0, 0, 0, 0, 0, 0])[0] == pytest.approx(350.0)


def test_actuator_map_reads_nan_and_negative_as_stopped_and_neutral():
    a = ActuatorMap()
    c = a.controls((math.nan, -5.0), (math.inf, math.nan, 0.0, 0.0))
    assert c == [0.0] * 8
    np.testing.assert_array_equal(a.rotor_speed([math.nan, -0.3] + [0.0] * 6), [0.0, 0.0])
    np.testing.assert_array_equal(a.vane_angle([0, 0, math.nan, 0, 0, 0, 0, 0]), [0.0] * 4)


def test_magnet_map_duty_pwm_and_relay_commands():
    m = MagnetMap()
    assert m.pwm_for(0.0) == 1000 and m.pwm_for(0.35) == 1350 and m.pwm_for(1.7) == 2000
    assert m.pwm_for(math.nan) == 1000
    assert m.command(2, 0.5) == (mav.MAV_CMD_DO_SET_SERVO, 11.0, 1500.0)
    assert m.decode_command(mav.MAV_CMD_DO_SET_SERVO, 11.0, 1500.0) == (2, 0.5)
    assert m.decode_command(mav.MAV_CMD_DO_SET_SERVO, 3.0, 1500.0) is None   # a vane channel
    assert m.decode_command(mav.MAV_CMD_DO_SET_SERVO, 11.0, 2600.0) is None  # out of range
    assert math.isnan(m.duty_for_pwm(65535))
    raw = [0] * 16
    raw[8:16] = [1000, 2000, 1500, 1000, 1000, 1000, 1000, 1250]
    np.testing.assert_allclose(m.reported_duty(raw), [0, 1, 0.5, 0, 0, 0, 0, 0.25])
    r = MagnetMap(method="relay")
    assert r.command(4, 0.3) == (mav.MAV_CMD_DO_SET_RELAY, 4.0, 1.0)
    assert r.command(4, 0.0) == (mav.MAV_CMD_DO_SET_RELAY, 4.0, 0.0)
    assert r.decode_command(mav.MAV_CMD_DO_SET_RELAY, 4.0, 1.0) == (4, 1.0)
    with pytest.raises(P.ParameterError, match="distinct"):
        MagnetMap(pwm_off_us=1500, pwm_full_us=1500)


def test_rc_map_axes_buttons_reverse_and_missing_channels():
    rc = RcMap(axis_reverse=(0, 1, 0, 0))
    raw = [1750, 1750, 1000, 1500, 1900, 1100, 65535] + [65535] * 11
    s = rc.joy(6, raw)
    assert s.axes == pytest.approx((0.5, -0.5, -1.0, 0.0))
    assert s.buttons == (1, 0, 0, 0) and s.missing == (7, 8)
    with pytest.raises(P.ParameterError, match="axis_reverse"):
        RcMap(axis_reverse=(0, 0))


def test_sequence_gap_wraps_at_256():
    assert sequence_gap(10, 11) == 0 and sequence_gap(10, 14) == 3 and sequence_gap(254, 1) == 2
    assert stamp_to_usec(12, 345_678_999) == 12_345_678


# --- parameters and keys --------------------------------------------------------------------------
def test_signing_key_file_permissions_and_size_are_checked(tmp_path):
    good = tmp_path / "key"
    good.write_bytes(KEY)
    good.chmod(0o600)
    assert load_signing_key(good) == KEY
    hexkey = tmp_path / "hexkey"
    hexkey.write_text(KEY.hex() + "\n")
    hexkey.chmod(0o400)
    assert load_signing_key(hexkey) == KEY
    good.chmod(0o644)
    with pytest.raises(SigningKeyError, match="chmod 600"):
        load_signing_key(good)
    short = tmp_path / "short"
    short.write_bytes(b"x" * 16)
    short.chmod(0o600)
    with pytest.raises(SigningKeyError, match="16 bytes"):
        load_signing_key(short)
    with pytest.raises(SigningKeyError, match="urandom"):
        load_signing_key(tmp_path / "missing")


def test_link_parameters_refuse_bad_connection_and_signing_without_key():
    with pytest.raises(P.ParameterError, match="connection string"):
        LinkParams(connection="ttyACM0")
    with pytest.raises(P.ParameterError, match="signing_key_file is empty"):
        LinkParams(require_signing=True)
    with pytest.raises(SigningKeyError):
        MavlinkLink(LinkParams(), signing_key=b"short")


# --- link <-> board over UDP loopback --------------------------------------------------------------
def test_magnet_command_is_acked_applied_and_reported_back():
    board, link = make_pair()
    loop = Loop(board, link)
    try:
        loop.link_up()
        link.set_magnets([0, 0, 1.0, 0.6, 0, 0, 0, 0], time.monotonic())
        loop.until(lambda: link.magnet_states()[2:4] == (SLOT_CONFIRMED,) * 2, what="ACKs")
        np.testing.assert_allclose(board.inputs().magnet_duty, [0, 0, 1.0, 0.6, 0, 0, 0, 0])
        loop.until(lambda: np.allclose(
            np.nan_to_num(link.status(time.monotonic()).magnet_duty_reported, nan=-1),
            [0, 0, 1.0, 0.6, 0, 0, 0, 0]), what="SERVO_OUTPUT_RAW")
        s = link.status(time.monotonic())
        assert s.command_failures == 0 and s.command_retries == 0
        assert 0.0 < s.rtt_s < 0.1
        assert s.battery_voltage == pytest.approx(15.2) and s.battery_current == pytest.approx(4.5)
        assert s.battery_remaining == pytest.approx(0.8)
        assert s.attitude[:3] == pytest.approx((0.1, -0.2, 0.3), abs=1e-6)
        assert s.dropped == 0 and s.bad_frames == 0 and s.board_system_id == 1
    finally:
        board.close()
        link.close()


def test_actuator_frame_is_applied_only_armed_and_watchdog_stops_rotors_keeps_magnets():
    board, link = make_pair(board_kw=dict(watchdog_timeout_s=0.2))
    loop = Loop(board, link)
    try:
        loop.link_up()
        link.set_magnets([1.0, 0, 0, 0, 0, 0, 0, 0.5], time.monotonic())
        loop.until(lambda: board.inputs().magnet_duty[7] == 0.5, what="magnets on")
        link.send_actuators((900.0, 850.0), (10.0, -10.0, 5.0, -5.0), 123, time.monotonic())
        loop.until(lambda: board.actuator_frames >= 1, what="actuator frame")
        np.testing.assert_array_equal(board.inputs().rotor_speed_rad_s, [0.0, 0.0])  # disarmed
        link.arm(True, time.monotonic())
        loop.until(lambda: any(e.kind == "command" and "ACCEPTED" in e.text for e in loop.events),
                   what="arm ACK")
        link.send_actuators((900.0, 850.0), (10.0, -10.0, 5.0, -5.0), 456, time.monotonic())
        inp = loop.until(lambda: board.actuator_frames >= 2 and board.inputs(), what="frame 2")
        np.testing.assert_allclose(inp.rotor_speed_rad_s, [900.0, 850.0], rtol=1e-6)
        np.testing.assert_allclose(inp.vane_angle, [10.0, -10.0, 5.0, -5.0], rtol=1e-6)
        assert inp.actuator_time_usec == 456
        # stop sending actuator targets: the board watchdog trips after 0.2 s
        inp = loop.until(lambda: board.inputs().watchdog_tripped and board.inputs(), what="watchdog")
        assert 0.2 < board.tripped_at_s - board.last_target_s < 0.25  # timeout + one loop step
        np.testing.assert_array_equal(inp.rotor_speed_rad_s, [0.0, 0.0])
        assert not inp.armed
        np.testing.assert_allclose(inp.magnet_duty, [1.0, 0, 0, 0, 0, 0, 0, 0.5])
        loop.until(lambda: any(e.kind == "statustext" and "watchdog" in e.text for e in loop.events),
                   what="watchdog STATUSTEXT")
    finally:
        board.close()
        link.close()


def test_unanswered_magnet_command_is_retried_with_confirmation_then_slot_fault():
    """A 'board' that heartbeats but never ACKs: 1 + 5 tries, confirmation 0..5, then FAULT."""
    board_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    board_sock.bind(("127.0.0.1", 0))
    board_sock.setblocking(False)
    link = MavlinkLink(LinkParams(connection=f"udpout:127.0.0.1:{board_sock.getsockname()[1]}",
                                  command_timeout_s=0.02, command_retries=5, magnet_adopt_wait_s=0.0))
    _, m, f = raw_sender(sysid=1, compid=1)
    parser = mav.MAVLink(None)
    parser.robust_parsing = True
    seen = []
    peer = None
    try:
        loop = Loop(None, link)

        def pump():
            nonlocal peer
            while True:
                try:
                    data, peer = board_sock.recvfrom(4096)
                except BlockingIOError:
                    break
                for msg in parser.parse_buffer(data) or []:
                    if msg.get_type() == "COMMAND_LONG":
                        seen.append((msg.param1, msg.param2, msg.confirmation))
            if peer is not None:
                board_sock.sendto(frame(m, f, mav.MAVLink_heartbeat_message(
                    mav.MAV_TYPE_COAXIAL, mav.MAV_AUTOPILOT_GENERIC, 0, 0, 3, 3)), peer)
            return False

        loop.until(lambda: pump() or link.status(time.monotonic()).link_up, what="link up")
        link.set_magnets([0, 1.0, 0, 0, 0, 0, 0, 0], time.monotonic())
        loop.until(lambda: pump() or link.magnet_states()[1] == SLOT_FAULT, what="FAULT")
        slot2 = [(p2, c) for p1, p2, c in seen if p1 == 10.0]
        assert slot2 == [(2000.0, c) for c in range(6)]
        # the board never reported its outputs, so every slot was commanded (one at a time)
        s = link.status(time.monotonic())
        faults = [i for i, st in enumerate(link.magnet_states()) if st == SLOT_FAULT]
        assert s.command_retries == 5 * len(faults) and s.command_failures == len(faults)
        assert any(e.kind == "magnet_fault" and "slot 2" in e.text for e in loop.events)
    finally:
        board_sock.close()
        link.close()


def test_denied_magnet_command_faults_at_once_and_slot_commands_keep_their_order():
    board_maps = MavlinkMaps(magnets=MagnetMap(servo_channels=(9, 10, 11, 12, 13, 14, 15, 7)))
    board, link = make_pair(board_kw=dict(maps=board_maps))
    applied: list[float] = []
    loop = Loop(board, link)
    try:
        loop.link_up()
        link.set_magnets([0, 0, 0, 0, 0, 0, 0, 1.0], time.monotonic())  # slot 8 = ch 16: not on board
        loop.until(lambda: link.magnet_states()[7] == SLOT_FAULT, what="DENIED -> FAULT")
        assert link.status(time.monotonic()).command_retries == 0
        # a burst for slot 1: 0.2, 0.4, 0.6, 0.8, 1.0, 0.0 within one poll; the board must see
        # an increasing-in-request-order subsequence ending with the last value
        orig = board._on_command

        def spy(msg, src, now):
            if msg.command == mav.MAV_CMD_DO_SET_SERVO and msg.param1 == 9.0:
                applied.append(MagnetMap().duty_for_pwm(int(msg.param2)))
            orig(msg, src, now)
        board._on_command = spy
        order = [0.2, 0.4, 0.6, 0.8, 1.0, 0.0]
        for d in order:
            link.set_magnets([d, 0, 0, 0, 0, 0, 0, 1.0], time.monotonic())
            loop.step()
        loop.until(lambda: link.magnet_states()[0] == SLOT_CONFIRMED and applied
                   and applied[-1] == 0.0, what="burst done")
        idx = [order.index(a) for a in applied]
        assert idx == sorted(idx) and applied[-1] == 0.0
        assert board.inputs().magnet_duty[0] == 0.0
    finally:
        board.close()
        link.close()


def test_restarted_link_adopts_board_magnets_without_sending_or_releasing():
    board, link = make_pair()
    loop = Loop(board, link)
    try:
        loop.link_up()
        link.set_magnets([1.0, 0.5, 0, 0, 0, 0, 0, 0], time.monotonic())
        loop.until(lambda: link.magnet_states()[:2] == (SLOT_CONFIRMED,) * 2, what="ACKs")
        n_cmds = board.magnet_commands
        link.close()
        link2 = MavlinkLink(LinkParams(connection=f"udpout:127.0.0.1:{board.local_port}",
                                       magnet_adopt_wait_s=2.0))
        loop.link = link2
        loop.until(lambda: link2.magnet_states() == (SLOT_CONFIRMED,) * 8, what="adopted")
        link2.set_magnets([1.0, 0.5, 0, 0, 0, 0, 0, 0], time.monotonic())  # latched topic again
        for _ in range(20):
            loop.step()
        assert board.magnet_commands == n_cmds  # nothing re-sent, nothing released
        np.testing.assert_allclose(board.inputs().magnet_duty[:2], [1.0, 0.5])
        link2.close()
    finally:
        board.close()


def test_signed_link_works_and_forged_or_unsigned_commands_are_rejected_and_counted():
    board, link = make_pair(board_kw=dict(require_signing=True), key=KEY)
    loop = Loop(board, link)
    try:
        loop.link_up()
        link.set_magnets([0.8, 0, 0, 0, 0, 0, 0, 0], time.monotonic())
        loop.until(lambda: link.magnet_states()[0] == SLOT_CONFIRMED, what="signed ACK")
        assert board.signature_rejected == 0
        for key in (None, bytes(32)):  # unsigned, then signed with the wrong key
            sock, m, f = raw_sender(key=key)
            cmd = mav.MAVLink_command_long_message(1, 1, mav.MAV_CMD_DO_SET_SERVO, 0, 9.0, 1000.0,
                                                   0, 0, 0, 0, 0)
            sock.sendto(frame(m, f, cmd), ("127.0.0.1", board.local_port))
            sock.close()
        loop.until(lambda: board.signature_rejected >= 2, what="forged frames rejected")
        assert board.signature_rejected == 2 and board.inputs().magnet_duty[0] == 0.8
        assert link.status(time.monotonic()).signing
    finally:
        board.close()
        link.close()


def test_link_requiring_signing_rejects_an_unsigned_board():
    board = BoardStandin("udpin:127.0.0.1:0")  # no key: unsigned frames
    link = MavlinkLink(LinkParams(connection=f"udpout:127.0.0.1:{board.local_port}",
                                  require_signing=True, signing_key_file="/unused"),
                       signing_key=KEY)
    loop = Loop(board, link)
    try:
        loop.until(lambda: link.status(time.monotonic()).signature_rejected >= 3, what="rejects")
        s = link.status(time.monotonic())
        assert not s.link_up and s.received == 0
    finally:
        board.close()
        link.close()


def test_random_bytes_and_mavlink1_frames_are_counted_not_fatal():
    board, link = make_pair()
    loop = Loop(board, link)
    rng = random.Random(7)
    try:
        loop.link_up()
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        for _ in range(50):
            junk = bytes(rng.randrange(256) for _ in range(rng.randrange(1, 300)))
            sock.sendto(junk, ("127.0.0.1", board.local_port))
        # a valid MAVLink 1 frame: not spoken here
        f1 = type("F", (), {"buf": b"", "write": lambda self, b: setattr(self, "buf", self.buf + bytes(b))})()
        m1 = mav.MAVLink(f1, 1, 191)
        m1.send(mav.MAVLink_heartbeat_message(18, 8, 0, 0, 4, 3), force_mavlink1=True)
        sock.sendto(f1.buf, ("127.0.0.1", board.local_port))
        # junk also into the link's socket (the board replies to our source port)
        port = link.local_port
        for _ in range(20):
            sock.sendto(bytes(rng.randrange(256) for _ in range(64)), ("127.0.0.1", port))
        sock.close()
        loop.until(lambda: board.bad_frames >= 20 and link.status(time.monotonic()).bad_frames >= 5,
                   what="junk counted")
        link.set_magnets([0, 0, 0, 0, 0.7, 0, 0, 0], time.monotonic())
        loop.until(lambda: board.inputs().magnet_duty[4] == pytest.approx(0.7), what="still works")
        assert link.status(time.monotonic()).link_up
    finally:
        board.close()
        link.close()


def test_sequence_gaps_count_as_dropped_frames():
    board, link = make_pair()
    loop = Loop(board, link)
    try:
        loop.link_up()
        before = link.status(time.monotonic()).dropped
        board.conn.mav.seq = (board.conn.mav.seq + 5) % 256  # 5 frames "lost" on the line
        board.statustext("gap")
        loop.until(lambda: link.status(time.monotonic()).dropped >= before + 5, what="gap")
        assert link.status(time.monotonic()).dropped == before + 5
    finally:
        board.close()
        link.close()


def test_rc_channels_statustext_timesync_and_mocap_cross_the_link():
    board, link = make_pair()
    loop = Loop(board, link)
    try:
        loop.link_up()
        board.send_rc_channels(time.monotonic(), [2000, 1500, 1000, 1250, 1900, 1000, 1000, 2000])
        ev = loop.until(lambda: [e for e in loop.events if e.kind == "rc"], what="RC")[0]
        assert ev.rc.axes == pytest.approx((1.0, 0.0, -1.0, -0.5)) and ev.rc.buttons == (1, 0, 0, 1)
        q = (math.cos(0.25), 0.0, 0.0, math.sin(0.25))
        link.send_mocap(987654321, q, (1.0, -2.0, -0.5), time.monotonic())
        loop.until(lambda: board.inputs().mocap is not None, what="ATT_POS_MOCAP")
        t, qb, pos = board.inputs().mocap
        assert t == 987654321 and qb == pytest.approx(q, abs=1e-7)
        assert pos == pytest.approx((1.0, -2.0, -0.5))
        loop.until(lambda: math.isfinite(link.status(time.monotonic()).rtt_s), what="rtt")
    finally:
        board.close()
        link.close()


def test_tcp_transport_reopens_after_the_board_side_goes_away_and_comes_back():
    server = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    server.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    server.bind(("127.0.0.1", 0))
    server.listen(1)
    port = server.getsockname()[1]
    link = MavlinkLink(LinkParams(connection=f"tcp:127.0.0.1:{port}", reconnect_period_s=0.05))
    loop = Loop(None, link)
    try:
        loop.step()
        conn, _ = server.accept()
        assert link.status(time.monotonic()).transport_open
        conn.close()
        server.close()  # the board side disappears
        loop.until(lambda: not link.status(time.monotonic()).transport_open, what="transport lost")
        for _ in range(5):
            loop.step()  # reopen attempts fail (connection refused) without raising
        assert not link.is_open
        server = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        server.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        server.bind(("127.0.0.1", port))
        server.listen(1)
        loop.until(lambda: link.status(time.monotonic()).transport_open, what="reopened")
        conn, _ = server.accept()
        conn.settimeout(2.0)
        assert conn.recv(1) == b"\xfd"  # our MAVLink 2 heartbeat arrives on the new connection
        assert link.status(time.monotonic()).reconnects == 1
        conn.close()
    finally:
        server.close()
        link.close()


def test_serial_device_that_disappears_is_reopened_when_it_comes_back(tmp_path):
    """A pty stands in for the USB serial port; the device path is a symlink we pull and replace."""
    import pty

    dev = tmp_path / "ttyBOARD"

    def plug():
        master, slave = pty.openpty()
        if dev.is_symlink():
            dev.unlink()
        dev.symlink_to(os.ttyname(slave))
        os.set_blocking(master, False)
        return master, slave

    master, slave = plug()
    link = MavlinkLink(LinkParams(connection=str(dev), baud=115200, reconnect_period_s=0.05))
    loop = Loop(None, link)
    try:
        loop.until(lambda: link.is_open, what="serial open")
        loop.until(lambda: _read_fd(master).startswith(b"\xfd"), what="heartbeat on the wire")
        # unplug: the pty goes away and the device path disappears
        os.close(master)
        os.close(slave)
        dev.unlink()
        loop.until(lambda: not link.is_open, what="serial failure detected")
        for _ in range(5):
            loop.step()  # reopen attempts fail while the device is absent
        assert not link.is_open
        master, slave = plug()
        loop.until(lambda: link.is_open, what="reopened")
        loop.until(lambda: _read_fd(master).startswith(b"\xfd"), what="heartbeat after replug")
        assert link.status(time.monotonic()).reconnects == 1
    finally:
        link.close()
        for fd in (master, slave):
            try:
                os.close(fd)
            except OSError:
                pass


def _read_fd(fd) -> bytes:
    try:
        return os.read(fd, 4096)
    except (BlockingIOError, OSError):
        return b""


def test_udp_link_loss_is_detected_within_the_timeout_and_recovers_when_the_board_returns():
    board, link = make_pair(link_kw=dict(link_timeout_s=0.3, magnet_adopt_wait_s=0.2))
    loop = Loop(board, link)
    port = board.local_port
    try:
        loop.link_up()
        link.set_magnets([0, 0, 0, 1.0, 0, 0, 0, 0], time.monotonic())
        loop.until(lambda: board.inputs().magnet_duty[3] == 1.0, what="magnet on")
        board.close()  # the board goes silent (power cycle)
        loop.board = None
        t_silent = time.monotonic()
        loop.until(lambda: not link.status(time.monotonic()).link_up, what="link lost")
        assert 0.3 <= time.monotonic() - t_silent < 0.45
        assert any(e.kind == "link" and "lost" in e.text for e in loop.events)
        # the board comes back on the same port with its outputs reset; the bridge sees the
        # report (slot 4 off) differ from what the slot manager wants and commands it again
        board = BoardStandin(f"udpin:127.0.0.1:{port}")
        loop.board = board
        loop.link_up()
        loop.until(lambda: board.inputs().magnet_duty[3] == 1.0, what="slot state restored")
        loop.until(lambda: link.magnet_states()[3] == SLOT_CONFIRMED, what="ACK of the re-send")
        assert link.status(time.monotonic()).transport_open
    finally:
        board.close()
        link.close()
