"""How the autopilot program waits between datagrams (``autopilot.app.Autopilot.run``).

In lockstep it polls its sockets for ``spin_wait`` wall seconds before it
sleeps in ``select``, but only while the simulator is stepping (a simulator
datagram in the last ``SIM_STEPPING`` s): an autopilot with no simulator, or
whose simulator went quiet, or one in real time, sleeps at once and burns no
core.  The program runs on real loopback sockets here; ``select.select`` is
wrapped to count the polls (timeout 0) against the sleeps.
"""
from __future__ import annotations

import io
import socket

import pytest

import autopilot.app as app
from autopilot.app import SIM_STEPPING, Autopilot
from autopilot.configuration import AutopilotConfig
from uuv_core.geodesy import Origin


@pytest.fixture
def counted_select(monkeypatch):
    counts = {"polls": 0, "sleeps": 0}
    original = app.select.select

    def select(rlist, wlist, xlist, timeout=None):
        counts["polls" if timeout == 0.0 else "sleeps"] += 1
        return original(rlist, wlist, xlist, timeout)

    monkeypatch.setattr(app.select, "select", select)
    return counts


def autopilot(lockstep: bool, spin_wait: float) -> tuple[Autopilot, socket.socket]:
    sim = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sim.bind(("127.0.0.1", 0))
    ap = Autopilot(AutopilotConfig.load(), Origin.load(), sim.getsockname(), [], out=io.StringIO(),
                   lockstep=lockstep, spin_wait=spin_wait)
    return ap, sim


@pytest.fixture
def spins_asked(monkeypatch):
    """The spin each wait of the autopilot's loop asks wait_readable for."""
    asked = []
    original = app.wait_readable

    def wait_readable(fds, timeout, spin=0.0):
        asked.append(spin)
        return original(fds, timeout, spin)

    monkeypatch.setattr(app, "wait_readable", wait_readable)
    return asked


@pytest.mark.parametrize("lockstep,seen,spins", [
    (True, True, True),     # a lockstep simulator stepping: poll before sleeping
    (True, False, False),   # no simulator yet: sleep at once
    (False, True, False),   # real time: the next step is a wall step away
])
def test_the_autopilot_polls_only_while_a_lockstep_simulator_steps(counted_select, spins_asked, lockstep, seen,
                                                                   spins):
    """Which waits poll first: asserted on what the loop asks wait_readable
    for (the decision), not on how many polls a loaded machine fits in 2 ms."""
    ap, sim = autopilot(lockstep, spin_wait=0.002)
    try:
        assert ap.spin_wait == (0.002 if lockstep else 0.0)
        if seen:
            ap.sim_seen = ap.clock()
        ap.run(duration=3 * SIM_STEPPING)
        assert len(spins_asked) >= 3  # each pass of the loop ends in a wait of at most 5 ms when nothing came
        if spins:
            # within SIM_STEPPING of the simulator's datagram the wait polls
            # first; the simulator then falls quiet, and the later waits sleep at once
            assert spins_asked[0] == 0.002 and spins_asked[-1] == 0.0, spins_asked
            assert set(spins_asked) == {0.002, 0.0}
            assert counted_select["polls"] > counted_select["sleeps"]  # the polling waits polled
        else:
            assert set(spins_asked) == {0.0}, spins_asked
            assert counted_select["polls"] == counted_select["sleeps"]  # one look, then sleep
    finally:
        ap.close()
        sim.close()


def test_a_simulator_datagram_marks_it_stepping(counted_select):
    from uuv_core.mavlink.link import mavlink

    ap, sim = autopilot(True, spin_wait=0.002)
    try:
        assert ap.sim_seen is None
        mav = mavlink.MAVLink(None, 1, 25)
        heartbeat = mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_GENERIC, mavlink.MAV_AUTOPILOT_INVALID,
                                                      0, 0, 0, 3)
        sim.sendto(heartbeat.pack(mav), ap.sim_link.conn.port.getsockname())
        before = ap.clock()
        ap.run(duration=0.2)
        assert ap.sim_seen is not None and ap.sim_seen >= before
    finally:
        ap.close()
        sim.close()
